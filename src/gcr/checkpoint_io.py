"""Checkpoints as a safetensors file of tensors plus a JSON file of everything else (no pickle)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch


def write_safetensors_and_json(path: str | os.PathLike, tensors: dict[str, torch.Tensor], meta: dict,
                               **json_kwargs: Any) -> Path:
    """Write ``path`` (.safetensors) and the same name with .json, each atomically (tmp + rename).

    A crash mid-write leaves the previous checkpoint intact rather than half a new one.
    """
    from safetensors.torch import save_file

    path = Path(path).with_suffix(".safetensors")
    path.parent.mkdir(parents=True, exist_ok=True)
    for p, data in ((path, None), (path.with_suffix(".json"), json.dumps(meta, indent=2, **json_kwargs))):
        tmp = p.with_name(p.name + ".tmp")
        if data is None:
            save_file(tensors, str(tmp))
        else:
            tmp.write_text(data)
        os.replace(tmp, p)
    return path
