"""A binary success classifier trained on labelled frames (as SERL and LeRobot ship one).

``gcr goal train`` reads gcr/robomimic HDF5 episodes, labels each frame by the dataset's
per-step success (``step_success[t]`` is the flag after action t, so it labels frame t+1; frame
0 has no label and is skipped), holds out whole episodes (frames of one episode are near
copies, so a frame-level split would overstate accuracy), and trains gcr's small conv encoder
with a linear head on class-balanced batches. It writes ``goal_classifier.safetensors`` + ``.json``
and ``summary.md`` / ``summary.json`` with held-out accuracy, balanced accuracy and the
confusion counts. The ``classifier`` goal plug-in loads the folder::

    gcr goal train --data data/pick_cube.hdf5 --out runs/goal_cube --camera front
    gcr train ... --goal-classifier classifier --goal-option path=runs/goal_cube
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from gcr.errors import GcrError
from gcr.goals.common import PluginBase, options_to_config
from gcr.reward.encoders import SmallConv, encoder_from_spec

__all__ = [
    "GoalTrainConfig",
    "LabelledEpisode",
    "LearnedGoal",
    "LearnedGoalConfig",
    "SuccessNet",
    "load_labelled",
    "load_success_net",
    "metrics",
    "split_episodes",
    "train_success_classifier",
]

CHECKPOINT = "goal_classifier.safetensors"
FORMAT = "gcr-goal-classifier"
VERSION = 1


@dataclass
class GoalTrainConfig:
    camera: str = "front"
    steps: int = 600
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    #: Fraction of the episodes (of each outcome) held out for the reported accuracy.
    val_fraction: float = 0.25
    embed_dim: int = 64
    channels: tuple[int, ...] = (16, 32, 32, 32)
    strides: tuple[int, ...] = (2, 2, 2, 1)
    #: Random-shift augmentation by up to this many pixels (0: off).
    augment_shift: int = 2
    #: Resize every frame to this side first (None: the datasets' own size, which must agree).
    image_size: int | None = None
    threshold: float = 0.5
    seed: int = 0
    threads: int = 1


@dataclass
class LabelledEpisode:
    source: str
    name: str
    frames: np.ndarray  # uint8 (N, H, W, 3)
    labels: np.ndarray  # bool (N,)

    @property
    def has_success(self) -> bool:
        return bool(self.labels.any())


def load_labelled(paths: list[str | Path], camera: str) -> list[LabelledEpisode]:
    """Frames 1..T of each episode with its per-step success (rewards > 0 where a file has no flags)."""
    from gcr.data.hdf5 import Dataset

    out = []
    for path in paths:
        with Dataset(path) as ds:
            for ep in ds:
                flags = ep.step_success
                if flags is None and ep.rewards is not None:
                    flags = ep.rewards > 0  # robomimic: sparse reward is the success flag
                if flags is None:
                    if ep.kind == "video":
                        continue  # a passive video has no per-step labels
                    raise GcrError(
                        f"{path}: episode {ep.name} has neither step_success nor rewards to label its "
                        "frames; collect with `gcr collect` or add per-step success flags"
                    )
                frames = ep.frames(camera)
                n = min(len(flags), len(frames) - 1)
                if n <= 0:
                    continue
                out.append(LabelledEpisode(str(path), ep.name, frames[1 : n + 1], np.asarray(flags[:n], bool)))
    if not out:
        raise GcrError(f"{[str(p) for p in paths]} hold no labelled episodes with camera {camera!r}")
    return out


def split_episodes(
    episodes: list[LabelledEpisode], val_fraction: float, seed: int
) -> tuple[list[LabelledEpisode], list[LabelledEpisode]]:
    """Hold out whole episodes, the same fraction of those with and without a success (at least one each
    when a group has two or more), so both splits see both outcomes."""
    if not 0.0 <= val_fraction < 1.0:
        raise GcrError(f"val_fraction must be in [0, 1), got {val_fraction}")
    rng = np.random.default_rng(seed)
    train, val = [], []
    for group in ([e for e in episodes if e.has_success], [e for e in episodes if not e.has_success]):
        order = rng.permutation(len(group))
        k = int(round(val_fraction * len(group)))
        if val_fraction > 0 and k == 0 and len(group) >= 2:
            k = 1
        val += [group[i] for i in order[:k]]
        train += [group[i] for i in order[k:]]
    return train, val


def metrics(pred: np.ndarray, labels: np.ndarray) -> dict:
    """Accuracy, balanced accuracy (mean of the per-class recalls present) and the confusion counts."""
    pred, labels = np.asarray(pred, bool), np.asarray(labels, bool)
    tp, tn = int((pred & labels).sum()), int((~pred & ~labels).sum())
    fp, fn = int((pred & ~labels).sum()), int((~pred & labels).sum())
    n = len(labels)
    recalls = [r for r in (tp / (tp + fn) if tp + fn else None, tn / (tn + fp) if tn + fp else None) if r is not None]
    return {
        "frames": n,
        "positives": int(labels.sum()),
        "accuracy": (tp + tn) / n if n else None,
        "balanced_accuracy": float(np.mean(recalls)) if recalls else None,
        "majority_baseline": max(labels.mean(), 1 - labels.mean()) if n else None,
        "tp": tp,
        "fp": fp,
        "tn": tn,
        "fn": fn,
    }


class SuccessNet(nn.Module):
    """gcr's small conv encoder and one logit: P(goal reached | frame)."""

    def __init__(self, encoder: SmallConv):
        super().__init__()
        self.encoder = encoder
        self.head = nn.Linear(encoder.embed_dim, 1)

    @property
    def image_size(self) -> int:
        return int(self.encoder.spec()["image_size"])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.encoder(x)).squeeze(-1)

    def prepare(self, frames: np.ndarray | torch.Tensor) -> torch.Tensor:
        """uint8 (B, H, W, 3) → the encoder's float input at ``image_size``."""
        x = self.encoder.preprocess(frames, device=next(self.parameters()).device)
        size = self.image_size
        if x.shape[-2:] != (size, size):
            x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
        return x

    @torch.no_grad()
    def probabilities(self, frames: np.ndarray, chunk: int = 256) -> np.ndarray:
        was = self.training
        self.eval()
        out = [
            torch.sigmoid(self(self.prepare(frames[i : i + chunk]))).cpu().numpy() for i in range(0, len(frames), chunk)
        ]
        self.train(was)
        return np.concatenate(out) if out else np.zeros(0, np.float32)


def _shift(x: torch.Tensor, pad: int, gen: torch.Generator) -> torch.Tensor:
    """DrQ-style random shift: replicate-pad by ``pad`` and crop back at a random offset per frame."""
    if pad <= 0:
        return x
    n, _, h, w = x.shape
    padded = F.pad(x, (pad, pad, pad, pad), mode="replicate")
    ox = torch.randint(0, 2 * pad + 1, (n,), generator=gen)
    oy = torch.randint(0, 2 * pad + 1, (n,), generator=gen)
    return torch.stack([padded[i, :, oy[i] : oy[i] + h, ox[i] : ox[i] + w] for i in range(n)])


def _stack(episodes: list[LabelledEpisode]) -> tuple[np.ndarray, np.ndarray]:
    if not episodes:
        return np.zeros((0, 1, 1, 3), np.uint8), np.zeros(0, bool)
    return np.concatenate([e.frames for e in episodes]), np.concatenate([e.labels for e in episodes])


def train_success_classifier(
    data: list[str | Path], out: str | Path, cfg: GoalTrainConfig | None = None, progress: bool = False
) -> dict:
    """Train, evaluate on held-out episodes and write the checkpoint + summary to ``out``; returns the summary."""
    from gcr.checkpoint_io import write_safetensors_and_json

    cfg = cfg or GoalTrainConfig()
    if cfg.steps < 1 or cfg.batch_size < 2:
        raise GcrError(f"steps must be >= 1 and batch_size >= 2, got {cfg.steps} and {cfg.batch_size}")
    t0 = time.time()
    torch.set_num_threads(max(1, cfg.threads))
    torch.manual_seed(cfg.seed)
    episodes = load_labelled(data, cfg.camera)
    sizes = {e.frames.shape[1:3] for e in episodes}
    if cfg.image_size is None and len(sizes) > 1:
        raise GcrError(
            f"the datasets' {cfg.camera!r} frames have different sizes {sorted(sizes)}; pass "
            "--image-size N to resize them all to N×N"
        )
    h, w = next(iter(sizes))
    size = cfg.image_size or max(h, w)
    train_eps, val_eps = split_episodes(episodes, cfg.val_fraction, cfg.seed)
    x_train, y_train = _stack(train_eps)
    if not len(y_train):
        raise GcrError(
            f"no training episodes left after holding out val_fraction={cfg.val_fraction} of "
            f"{len(episodes)}; lower --val-fraction or add episodes"
        )
    if y_train.all() or not y_train.any():
        raise GcrError(
            f"the training frames are all {'successes' if y_train.any() else 'failures'}: a success "
            "classifier needs both; add failed episodes (`gcr collect --near-miss N`) or successes"
        )
    net = SuccessNet(SmallConv(cfg.embed_dim, size, tuple(cfg.channels), tuple(cfg.strides)))
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    pos, neg = np.flatnonzero(y_train), np.flatnonzero(~y_train)
    half = cfg.batch_size // 2
    losses = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, desc="goal classifier", unit="step")
    net.train()
    for _step in range(cfg.steps):
        # Class-balanced batches: success frames are a small minority of most episodes.
        idx = np.concatenate([rng.choice(pos, half), rng.choice(neg, cfg.batch_size - half)])
        x = _shift(net.prepare(x_train[idx]), cfg.augment_shift, gen)  # frames stay uint8 until batched
        y = torch.from_numpy(y_train[idx].astype(np.float32))
        loss = F.binary_cross_entropy_with_logits(net(x), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(loss.item())
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{loss.item():.3f}")
    if bar is not None:
        bar.close()
    x_val, y_val = _stack(val_eps)
    summary = {
        "format": FORMAT,
        "version": VERSION,
        "camera": cfg.camera,
        "image_size": size,
        "threshold": cfg.threshold,
        "data": [str(p) for p in data],
        "config": asdict(cfg),
        "episodes": {
            "train": len(train_eps),
            "val": len(val_eps),
            "val_names": [f"{Path(e.source).name}:{e.name}" for e in val_eps],
        },
        "train": metrics(net.probabilities(x_train) >= cfg.threshold, y_train),
        "val": metrics(net.probabilities(x_val) >= cfg.threshold, y_val) if len(y_val) else None,
        "final_loss": float(np.mean(losses[-20:])),
        "seconds": round(time.time() - t0, 1),
    }
    out = Path(out)
    meta = {
        **{k: summary[k] for k in ("format", "version", "camera", "image_size", "threshold")},
        "encoder": net.encoder.spec(),
        "summary": "summary.json",
    }
    write_safetensors_and_json(
        out / CHECKPOINT, {k: v.detach().contiguous() for k, v in net.state_dict().items()}, meta
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "summary.md").write_text(summary_markdown(summary))
    return summary


def summary_markdown(s: dict) -> str:
    def row(name, m):
        if m is None:
            return f"| {name} | – | – | – | – | – | – |"
        return (
            f"| {name} | {m['frames']} ({m['positives']} success) | {m['accuracy']:.3f} | "
            f"{m['balanced_accuracy']:.3f} | {m['majority_baseline']:.3f} | {m['tp']} / {m['fn']} | "
            f"{m['tn']} / {m['fp']} |"
        )

    lines = [
        "# Goal (success) classifier",
        "",
        f"Camera `{s['camera']}` at {s['image_size']}×{s['image_size']} px, {s['config']['steps']} steps "
        f"({s['seconds']} s), threshold {s['threshold']}; data: {', '.join(s['data'])}.",
        f"Held out: {s['episodes']['val']} of {s['episodes']['train'] + s['episodes']['val']} episodes "
        f"({', '.join(s['episodes']['val_names']) or 'none'}); whole episodes, so no frame of a held-out "
        "episode was seen in training.",
        "",
        "| split | frames | accuracy | balanced acc. | majority baseline | TP / FN | TN / FP |",
        "|---|---|---|---|---|---|---|",
        row("train", s["train"]),
        row("held-out", s["val"]),
        "",
    ]
    if s["val"] is None:
        lines.append(
            "No held-out episodes (val_fraction 0 or too few episodes): the accuracy above is on training frames only."
        )
    return "\n".join(lines) + "\n"


def load_success_net(path: str | Path, device: str = "cpu") -> tuple[SuccessNet, dict]:
    """The network and metadata ``gcr goal train`` wrote to ``path`` (its folder or the .safetensors)."""
    from safetensors.torch import load_file

    path = Path(path).expanduser()
    file = path / CHECKPOINT if path.is_dir() else path
    meta_file = file.with_suffix(".json")
    if not file.is_file() or not meta_file.is_file():
        raise GcrError(
            f"{path}: no goal classifier checkpoint (expected {CHECKPOINT} and "
            f"{Path(CHECKPOINT).with_suffix('.json')}); train one with `gcr goal train --out DIR`"
        )
    try:
        meta = json.loads(meta_file.read_text())
    except ValueError as e:
        raise GcrError(f"{meta_file}: not valid JSON ({e}); re-run `gcr goal train`") from None
    if meta.get("format") != FORMAT:
        raise GcrError(
            f"{file}: not a goal classifier checkpoint (format {meta.get('format')!r}); a reward model "
            "checkpoint goes to --reward, not --goal-classifier classifier"
        )
    if meta.get("version", 0) > VERSION:
        raise GcrError(f"{file}: written by a newer gcr (version {meta['version']} > {VERSION}); upgrade gcr")
    net = SuccessNet(encoder_from_spec(meta["encoder"]))
    try:
        net.load_state_dict(load_file(str(file)))
    except (RuntimeError, OSError) as e:
        raise GcrError(
            f"{file}: weights do not match the architecture in its .json ({e}); re-run `gcr goal train`"
        ) from None
    return net.to(device).eval(), meta


@dataclass
class LearnedGoalConfig:
    #: Folder written by ``gcr goal train`` (or its goal_classifier.safetensors).
    path: str | None = None
    #: Success when P(success) >= threshold (None: the checkpoint's, 0.5 by default).
    threshold: float | None = None
    #: Camera to classify (None: the one the classifier was trained on).
    camera: str | None = None
    device: str = "cpu"


class LearnedGoal(PluginBase):
    """The ``classifier`` goal plug-in: a :class:`SuccessNet` checkpoint and a probability threshold."""

    name = "classifier"

    def setup(self, task: str, **options: Any) -> None:
        cfg = options_to_config(LearnedGoalConfig, options, self.name)
        if not cfg.path:
            raise GcrError(
                "the classifier goal classifier needs --goal-option path=DIR (a folder written by "
                "`gcr goal train --out DIR`)"
            )
        self.net, self.meta = load_success_net(cfg.path, cfg.device)
        cfg.threshold = float(self.meta.get("threshold", 0.5) if cfg.threshold is None else cfg.threshold)
        if not 0.0 <= cfg.threshold <= 1.0:
            raise GcrError(f"classifier option threshold={cfg.threshold} must be a probability in [0, 1]")
        cfg.camera = cfg.camera or self.meta["camera"]
        self.cameras = (cfg.camera,)
        self.cfg, self.task = cfg, task

    def describe(self) -> dict:
        info = super().describe()
        info["trained"] = {k: self.meta.get(k) for k in ("camera", "image_size")}
        return info

    def classify(self, steps) -> list[bool]:
        labels = [False] * len(steps)
        frames = [(i, self.frame(s, self.cfg.camera)) for i, s in enumerate(steps)]
        frames = [(i, f) for i, f in frames if f is not None]
        by_shape: dict[tuple, list[tuple[int, np.ndarray]]] = {}
        for i, f in frames:
            by_shape.setdefault(f.shape, []).append((i, f))
        for group in by_shape.values():
            try:
                probs = self.net.probabilities(np.stack([f for _, f in group]))
            except Exception as e:  # noqa: BLE001 - one bad batch must not stop the role
                self.failed(f"the classifier on {len(group)} frame(s)", e)
                continue
            for (i, _), p in zip(group, probs):
                labels[i] = bool(p >= self.cfg.threshold)
        return self.finish(labels, steps)
