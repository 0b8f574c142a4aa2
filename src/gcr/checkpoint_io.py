"""Writing state so that a crash (kill -9 included) leaves the old version or the new one, never half.

Everything that writes checkpoints or state files goes through here: :func:`atomic_path` (a file
via tmp + rename), :class:`CheckpointDir` (numbered folders + a ``LATEST`` pointer),
:func:`write_safetensors_and_json` (tensors plus a JSON file, no pickle) and the flat key scheme
for optimizer state that safetensors can hold.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcr.errors import GcrError

if TYPE_CHECKING:  # torch is imported where tensors are written: atomic files need no torch
    import torch


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed over ``path`` when the block ends, deleted if it raises.

    The temporary name starts with a dot (globs of the real names do not see it), is unique per
    process and thread (two writers never share one) and keeps the suffix, which writers such as
    ``np.savez`` insist on.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{threading.get_ident()}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_safetensors_and_json(
    path: str | os.PathLike, tensors: dict[str, torch.Tensor], meta: dict, **json_kwargs: Any
) -> Path:
    """Write ``path`` (.safetensors) and the same name with .json, each atomically (tmp + rename).

    A crash mid-write leaves the previous checkpoint intact rather than half a new one.
    """
    from safetensors.torch import save_file

    path = Path(path).with_suffix(".safetensors")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp))
    write_text_atomic(path.with_suffix(".json"), json.dumps(meta, indent=2, **json_kwargs))
    return path


class CheckpointDir:
    """Numbered checkpoint folders ``ckpt-NNNNNN`` under ``root`` and a ``LATEST`` file naming the current one.

    A folder is filled under a temporary name and renamed whole, then ``LATEST`` is rewritten
    atomically, then older folders go: a kill at any point leaves ``LATEST`` naming a complete
    folder. ``required``: the files a folder must hold to count (an older layout without them
    is treated as no checkpoint).
    """

    POINTER = "LATEST"

    def __init__(self, root: str | os.PathLike, required: tuple[str, ...] = ()):
        self.root, self.required = Path(root), required

    def latest(self) -> Path | None:
        pointer = self.root / self.POINTER
        if not pointer.exists():
            return None
        path = self.root / pointer.read_text().strip()
        return path if all((path / f).exists() for f in self.required) else None

    @staticmethod
    def index(folder: Path) -> int:
        return int(folder.name.split("-")[1])

    def write(self, index: int, fill: Callable[[Path], None]) -> Path:
        """Call ``fill(folder)`` on a fresh temporary folder, then make it checkpoint ``index``; return its path."""
        name = f"ckpt-{index:06d}"
        tmp = self.root / (name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        fill(tmp)
        final = self.root / name
        os.replace(tmp, final)
        write_text_atomic(self.root / self.POINTER, name)
        for old in self.root.glob("ckpt-*"):
            if old.name != name:
                shutil.rmtree(old, ignore_errors=True)
        return final


# --- optimizer state ---------------------------------------------------------------------------------


def optimizer_tensors(opt: torch.optim.Optimizer, prefix: str = "") -> tuple[dict[str, torch.Tensor], dict]:
    """An optimizer's state as flat tensors ``{prefix}{param}.{name}`` + JSON (param groups, scalars).

    Tensor state (Adam's moments and its ``step``, a tensor in current torch) goes to the tensors,
    anything else (a Python number) to ``meta["scalars"]``: safetensors holds tensors only, and
    nothing here needs pickle.
    """
    import torch

    sd = opt.state_dict()
    tensors, scalars = {}, {}
    for idx, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{prefix}{idx}.{k}"] = v.detach().contiguous().cpu().clone()
            else:
                scalars[f"{idx}.{k}"] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def load_optimizer(
    opt: torch.optim.Optimizer,
    tensors: dict[str, torch.Tensor],
    meta: dict,
    prefix: str = "",
    device: torch.device | str | None = None,
) -> None:
    """Restore what :func:`optimizer_tensors` wrote; keys in ``tensors`` without ``prefix`` are ignored.

    ``meta["param_groups"]`` None keeps the optimizer's own groups. Tensors move to ``device``,
    except ``step``, which torch's Adam keeps on the CPU unless fused or capturable.
    """
    state: dict[int, dict] = {}
    for key, v in tensors.items():
        if not key.startswith(prefix):
            continue
        idx, name = key[len(prefix) :].split(".", 1)
        state.setdefault(int(idx), {})[name] = v.to(device) if device is not None and name != "step" else v
    for key, v in (meta.get("scalars") or {}).items():
        idx, name = key.split(".", 1)
        state.setdefault(int(idx), {})[name] = v
    opt.load_state_dict({"state": state, "param_groups": meta.get("param_groups") or opt.state_dict()["param_groups"]})


def write_json(path: Path, data: Any) -> None:
    """Atomically (:func:`atomic_path`): a reader never sees half a state file."""
    write_text_atomic(path, json.dumps(data, indent=1, default=_default))


def read_json(path: Path, default: Any = None) -> Any:
    if not path.exists():
        return default
    try:
        return json.loads(path.read_text())
    except ValueError as e:
        raise GcrError(f"{path}: unreadable state file ({e}); the run folder is damaged") from None


def _default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON: {type(o).__name__}")
