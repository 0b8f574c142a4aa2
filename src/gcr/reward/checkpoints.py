"""Load the public VIP / LIV / R3M encoder files (or a torchvision ResNet) that a user already has.

The files are read with ``torch.load(weights_only=True)``: a checkpoint downloaded from the web
must not be able to run code. Each format nests the encoder under its own prefix:

    VIP   {"vip": {"module.convnet.<torchvision ResNet-50 key>"}}, fc Linear(2048 → 1024)
    R3M   {"r3m": {"module.convnet.<torchvision ResNet-18/34/50 key>"}}, fc identity
    LIV   {"liv": {"module.model.visual.<CLIP RN50 key>", text tower ...}}, 1024-d output
    torchvision: the ResNet state dict itself

``module.`` (DataParallel's prefix) is optional: self-trained snapshots lack it. Keys outside the
encoder's namespace (R3M's language head, LIV's text tower) are ignored; inside it, every key
must fit exactly, so a wrong file fails loudly instead of leaving layers at random init.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pickle
import re
from collections.abc import Mapping
from pathlib import Path

import torch

from gcr.errors import GcrError
from gcr.reward.encoders import (
    CLIP,
    ENCODERS,
    IMAGENET,
    RESNET_DEPTHS,
    Bottleneck,
    CLIPResNet50,
    Encoder,
    Preprocess,
    ResNet,
)

__all__ = ["KINDS", "detect_kind", "load_pretrained", "read_checkpoint"]

#: kind → where its encoder lives after an optional ``module.``: (top-level key, key prefixes).
_LAYOUTS: dict[str, tuple[str | None, tuple[str, ...]]] = {
    "vip": ("vip", ("convnet.",)),
    "r3m": ("r3m", ("convnet.",)),
    "liv": ("liv", ("model.visual.", "visual.")),
    "torchvision": (None, ("",)),
}
KINDS = tuple(_LAYOUTS)
_SNAPSHOT_KEYS = ("vip", "liv", "r3m")
_PREVIEW = 10


def load_pretrained(encoder_or_name: Encoder | str | None, path: str | os.PathLike, kind: str | None = None) -> Encoder:
    """The encoder in ``path``, in eval mode, with the preprocessing its weights were trained with.

    ``encoder_or_name``: None builds the architecture the file describes; a name
    (``"resnet50"``, ``"clip_rn50"`` ...) does the same but fails if the file holds another
    one; an :class:`Encoder` is loaded in place (its ``preprocess`` is replaced). ``kind`` is
    ``"vip"``, ``"liv"``, ``"r3m"`` or ``"torchvision"``; None detects it from the file.
    """
    if kind is not None and kind not in KINDS:
        raise GcrError(f"unknown checkpoint kind {kind!r}; choose from {list(KINDS)} or None to detect it")
    path = Path(path).expanduser()
    obj = read_checkpoint(path)
    kind = kind or detect_kind(obj, path)
    state, prefix = _encoder_state(obj, kind, path)
    if isinstance(encoder_or_name, Encoder):
        encoder = encoder_or_name
    elif encoder_or_name is None or isinstance(encoder_or_name, str):
        encoder = _build(kind, state, encoder_or_name, path, prefix)
    else:
        raise GcrError(
            f"load_pretrained takes an Encoder, an encoder name or None, got {type(encoder_or_name).__name__}"
        )
    _load_exact(encoder, state, path, prefix)
    encoder.preprocess = _preprocess_for(kind, encoder)
    return encoder.eval()


def read_checkpoint(path: str | os.PathLike) -> object:
    """``torch.load(weights_only=True)`` with every failure turned into a GcrError naming the file."""
    path = Path(path)
    if not path.exists():
        raise GcrError(f"checkpoint {path} does not exist; check the path (VIP/LIV/R3M downloads are named model.pt)")
    if path.is_dir():
        raise GcrError(
            f"checkpoint {path} is a directory; pass the checkpoint file inside it (e.g. {path / 'model.pt'})"
        )
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        found = re.search(r"GLOBAL ([\w.]+)", str(e))
        if found:
            raise GcrError(
                f"{path} holds Python objects besides tensors ({found.group(1)}), which gcr does not unpickle "
                "(that could run code). If you trust the file, re-save just the weights in a separate session: "
                "d = torch.load(p, weights_only=False); "
                "torch.save({k: d[k] for k in ('vip', 'liv', 'r3m') if k in d}, 'weights.pt')"
            ) from None
        raise _corrupt(path, e) from None
    except Exception as e:  # torch.load raises all sorts (EOFError, OSError, KeyError, RuntimeError ...)
        raise _corrupt(path, e) from None


def _corrupt(path: Path, e: Exception) -> GcrError:
    detail = (str(e).strip().splitlines() or [""])[0][:160]
    return GcrError(
        f"{path} is not a readable PyTorch checkpoint ({type(e).__name__}: {detail or 'no detail'}); "
        "it may be truncated or not a torch file at all: download or copy it again"
    )


def _strip_module(keys) -> list[str]:
    return [k[len("module.") :] if k.startswith("module.") else k for k in keys]


def _preview(keys, n: int = _PREVIEW) -> str:
    keys = [str(k) for k in keys]
    more = f" … and {len(keys) - n} more" if len(keys) > n else ""
    return ", ".join(keys[:n]) + more


def detect_kind(obj: object, path: str | os.PathLike = "checkpoint") -> str:
    """'vip' / 'liv' / 'r3m' from the snapshot's top-level key, else 'torchvision' for a ResNet state dict."""
    if not isinstance(obj, Mapping):
        raise GcrError(
            f"{path} holds a {type(obj).__name__}, not a dict of weights; expected a VIP/LIV/R3M snapshot "
            "(a dict with key 'vip', 'liv' or 'r3m') or a torchvision ResNet state dict"
        )
    found = [k for k in _SNAPSHOT_KEYS if k in obj]
    if len(found) > 1:
        raise GcrError(f"{path} has several encoder keys {found}; pass kind= one of them")
    if found:
        return found[0]
    keys = set(_strip_module(obj))
    if "conv1.weight" in keys and not any(k.startswith("attnpool.") for k in keys):
        return "torchvision"
    raise GcrError(
        f"{path}: cannot tell what this checkpoint is; found top-level keys [{_preview(list(obj))}], "
        "expected 'vip', 'liv' or 'r3m' (a VIP/LIV/R3M snapshot) or a torchvision ResNet state dict "
        "(keys like 'conv1.weight'); pass kind= if you know the format"
    )


def _encoder_state(obj: object, kind: str, path: Path) -> tuple[dict[str, torch.Tensor], str]:
    """The encoder's tensors with their prefix removed, and the prefix (for messages)."""
    top, prefixes = _LAYOUTS[kind]
    if not isinstance(obj, Mapping):
        raise GcrError(f"{path} holds a {type(obj).__name__}, not a dict of weights as a {kind} checkpoint does")
    if top is not None:
        if top not in obj:
            raise GcrError(
                f"{path} is not a {kind} snapshot: found top-level keys [{_preview(list(obj))}], "
                f"expected {top!r}; pass kind=None to detect the format"
            )
        obj = obj[top]
        if not isinstance(obj, Mapping):
            raise GcrError(f"{path}: {top!r} holds a {type(obj).__name__}, expected a state dict of tensors")
    stripped = dict(zip(_strip_module(obj), obj.values()))
    for prefix in prefixes:
        state = {k[len(prefix) :]: v for k, v in stripped.items() if k.startswith(prefix)}
        if state:
            break
    else:
        where = f"under {top!r}" if top else "at the top level"
        raise GcrError(
            f"{path}: no encoder weights {where}: expected keys starting with "
            f"{' or '.join(repr('module.' + p) for p in prefixes)}, found [{_preview(list(obj))}]"
        )
    bad = [k for k, v in state.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise GcrError(f"{path}: {len(bad)} entries are not tensors ({_preview(bad)}); expected a state dict")
    return state, ("module." if any(str(k).startswith("module.") for k in obj) else "") + prefix


def _blocks(state: Mapping[str, torch.Tensor]) -> tuple[int, ...]:
    """Blocks per stage, counted from ``layerN.<i>.`` keys."""
    counts = []
    for n in range(1, 5):
        idx = {int(m.group(1)) for k in state if (m := re.match(rf"layer{n}\.(\d+)\.", k))}
        counts.append(max(idx) + 1 if idx else 0)
    return tuple(counts)


def _need(state: Mapping[str, torch.Tensor], key: str, path: Path, prefix: str) -> torch.Tensor:
    if key not in state:
        raise GcrError(
            f"{path}: key {prefix + key!r} is missing, so the architecture cannot be read from the file; "
            "the file is incomplete or of another kind (pass kind=)"
        )
    return state[key]


def _build(kind: str, state: dict[str, torch.Tensor], name: str | None, path: Path, prefix: str) -> Encoder:
    if name is not None and name not in ENCODERS and not re.fullmatch(r"resnet\d+", name):
        raise GcrError(f"unknown encoder {name!r}; choose from {sorted(ENCODERS)} (or resnet34) or None")
    blocks = _blocks(state)
    if kind == "liv":
        width = 2 * _need(state, "conv1.weight", path, prefix).shape[0]
        pos = _need(state, "attnpool.positional_embedding", path, prefix)
        out = _need(state, "attnpool.c_proj.weight", path, prefix).shape[0]
        grid = math.isqrt(pos.shape[0] - 1)
        if grid * grid + 1 != pos.shape[0]:
            raise GcrError(f"{path}: attnpool.positional_embedding has {pos.shape[0]} rows, not side² + 1")
        arch, why = "clip_rn50", "a CLIP ResNet image tower"
        if name is not None and name != arch:
            raise GcrError(f"{path} holds {why}, but encoder {name!r} was asked for; pass {arch!r} or None")
        # CLIP's rule: heads = width·32 / 64; the input side is the feature map's side × 32.
        return CLIPResNet50(width=width, layers=blocks, output_dim=out, input_resolution=grid * 32)
    _need(state, "conv1.weight", path, prefix)
    bottleneck = "layer1.0.conv3.weight" in state
    depth = next((d for d, (b, n) in RESNET_DEPTHS.items() if n == blocks and (b is Bottleneck) == bottleneck), None)
    if depth is None:
        raise GcrError(
            f"{path}: a ResNet with {'bottleneck' if bottleneck else 'basic'} blocks {blocks} per stage "
            f"is not supported; supported: {sorted(RESNET_DEPTHS)} (torchvision's layouts)"
        )
    arch = f"resnet{depth}"
    if name is not None and name != arch:
        why = "layer1.0.conv3.weight present" if bottleneck else "no layer1.0.conv3.weight"
        raise GcrError(
            f"{path} holds a ResNet-{depth} ({why}, blocks {blocks}), but encoder {name!r} was asked "
            f"for; pass {arch!r} or None"
        )
    fc = state["fc.weight"].shape[0] if "fc.weight" in state else None
    return ResNet(depth, fc_out=fc)


def _load_exact(encoder: Encoder, state: dict[str, torch.Tensor], path: Path, prefix: str) -> None:
    """Every key present and of the right shape; BatchNorm's step counters alone may be absent."""
    own = encoder.state_dict()
    missing = [k for k in own if k not in state and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing [{_preview(missing)}]")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected [{_preview(unexpected)}]")
        raise GcrError(
            f"{path}: the weights do not fit encoder {encoder.name!r}: {'; '.join(parts)} "
            f"(names after removing {prefix!r}); the file is incomplete or made for another architecture: "
            "pass None as the encoder to build the one the file describes"
        )
    wrong = [
        (k, tuple(state[k].shape), tuple(v.shape)) for k, v in own.items() if k in state and state[k].shape != v.shape
    ]
    if wrong:
        shown = "; ".join(f"{k}: file {a} vs model {b}" for k, a, b in wrong[:_PREVIEW])
        more = f" … and {len(wrong) - _PREVIEW} more" if len(wrong) > _PREVIEW else ""
        raise GcrError(
            f"{path}: {len(wrong)} tensors have the wrong shape for encoder {encoder.name!r}: {shown}{more}; "
            "pass None as the encoder to build the shapes the file describes"
        )
    # copy_ casts, so fp16 weights (CLIP's GPU checkpoints) land in the fp32 model.
    encoder.load_state_dict(state, strict=False)


def _preprocess_for(kind: str, encoder: Encoder) -> Preprocess:
    if kind == "liv":
        res = getattr(encoder, "input_resolution", CLIP.crop)
        return dataclasses.replace(CLIP, resize=res, crop=res)
    return IMAGENET
