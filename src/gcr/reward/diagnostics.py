"""What a reward model has learned, in numbers and pictures.

- Φ along time for successful, near-miss and random episodes (a good reward rises on successes
  and stays low on failures that end near the goal pose).
- ROC AUC of Φ at the final frame: successful vs failed episodes (the paper's claim: VIP alone is
  fooled by near-misses, GCR is not).
- Spearman rank correlation of Φ with time along successful videos (does Φ measure progress?).
- A 2-D projection (PCA) of the embeddings coloured by time step and by embodiment.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcr.errors import GcrError


def roc_auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """P(score of a random positive > a random negative), ties counting half (Mann–Whitney)."""
    positive, negative = np.asarray(positive, float), np.asarray(negative, float)
    if len(positive) == 0 or len(negative) == 0:
        return float("nan")
    diff = positive[:, None] - negative[None, :]
    return float(((diff > 0).sum() + 0.5 * (diff == 0).sum()) / diff.size)


def spearman(x: np.ndarray) -> float:
    """Rank correlation of a sequence with its index (1 = strictly rising)."""
    x = np.asarray(x, float)
    if len(x) < 3 or np.all(x == x[0]):
        return float("nan")
    ranks = np.argsort(np.argsort(x, kind="stable"), kind="stable").astype(float)
    return float(np.corrcoef(ranks, np.arange(len(x)))[0, 1])


def evaluate(model, episodes: list[dict], tail: int = 1) -> dict:
    """``episodes``: dicts with ``frames`` (T,H,W,3), ``success``, ``kind``, ``embodiment``.

    Final-frame score is the mean Φ of the last ``tail`` frames; for a baseline's model the
    "Φ" curve is its reward along the episode (``score_curve``: r(s_t), or AIRL's f per transition).
    """
    curves = [model.score_curve(ep["frames"]) for ep in episodes]
    final = np.array([c[-tail:].mean() for c in curves])
    ok = np.array([bool(ep["success"]) for ep in episodes])
    kinds = np.array([ep.get("kind", "unknown") for ep in episodes])
    if ok.all() or not ok.any():
        raise GcrError("inspection needs both successful and failed episodes (collect some with --near-miss N)")
    wins = [c for c, s in zip(curves, ok) if s]
    rho = [spearman(c) for c in wins]
    near = kinds == "near_miss"
    return {
        "curves": curves,
        **rise_profile(wins),
        "auc_success_vs_failed": roc_auc(final[ok], final[~ok]),
        "auc_success_vs_near_miss": roc_auc(final[ok], final[near]) if near.any() else float("nan"),
        "spearman_success": float(np.nanmean(rho)) if rho else float("nan"),
        "final_phi": {k: float(final[kinds == k].mean()) for k in sorted(set(kinds)) if (kinds == k).any()},
        "final_phi_success": float(final[ok].mean()),
        "final_phi_failed": float(final[~ok].mean()),
    }


#: Fractions of an episode at which :func:`rise_profile` reads the successes' mean Φ.
PROFILE_AT = (0.0, 0.25, 0.5, 0.75, 1.0)


def rise_profile(curves: list[np.ndarray]) -> dict:
    """How and where Φ rises along successful episodes: the median rise (last frame minus first: what delta
    shaping pays over the episode, ÷ 10), the mean Φ at :data:`PROFILE_AT` of the way, and the median
    fraction of the way at which Φ first passes half its rise. A dense reward rises all along (a linear
    rise passes half at 0.5); one that only detects the goal jumps where the episode succeeds, which pays
    the agent nothing until it gets there."""
    if not curves:
        return {"rise_success": float("nan"), "profile_success": {}, "half_rise_at": float("nan")}
    rises, halves = [], []
    for c in curves:
        c = np.asarray(c, dtype=np.float64)
        rise = c[-1] - c[0]
        rises.append(rise)
        if rise > 0 and len(c) > 1:
            halves.append(int(np.argmax(c >= c[0] + rise / 2)) / (len(c) - 1))
    at = {f: float(np.mean([np.interp(f, np.linspace(0, 1, len(c)), c) for c in curves])) for f in PROFILE_AT}
    return {
        "rise_success": float(np.median(rises)),
        "profile_success": at,
        "half_rise_at": float(np.median(halves)) if halves else float("nan"),
    }


def plot_curves(result: dict, episodes: list[dict], path: Path, model_kind=None) -> None:
    from matplotlib.figure import Figure

    colors = {"expert": "tab:green", "near_miss": "tab:red", "random": "tab:gray", "video": "tab:blue"}
    fig = Figure(figsize=(7, 4), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    seen = set()
    for curve, ep in zip(result["curves"], episodes):
        kind = ep.get("kind", "unknown") if not ep["success"] or ep.get("kind") != "video" else "video"
        label = f"{kind} ({'success' if ep['success'] else 'failed'})"
        ax.plot(
            np.linspace(0, 1, len(curve)),
            curve,
            color=colors.get(kind, "tab:purple"),
            alpha=0.6,
            label=None if label in seen else label,
        )
        seen.add(label)
    ax.set_xlabel("episode progress (fraction of its length)")
    potential = getattr(model_kind, "baseline", None) is None
    ax.set_ylabel("Φ (potential)" if potential else f"{model_kind.baseline.method} reward per step")
    if potential:
        ax.set_ylim(-0.02, 1.02)
    ax.set_title(
        f"{'Φ' if potential else 'reward'} along episodes — AUC success vs failed {result['auc_success_vs_failed']:.3f}"
    )
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def plot_embedding(model, episodes: list[dict], path: Path, max_frames: int = 4000) -> None:
    """PCA of embeddings, coloured by normalised time and by embodiment (the paper's latent figure)."""
    import torch
    from matplotlib.figure import Figure

    embs, times, embodiments = [], [], []
    with torch.no_grad():
        for ep in episodes:
            if hasattr(model, "embed"):
                e = model.embed(ep["frames"]).cpu().numpy()
            else:  # a baseline: its (discriminator's) encoder features
                model.eval()
                e = model.features(model.preprocess(ep["frames"])).cpu().numpy()
            embs.append(e)
            times.append(np.linspace(0, 1, len(e)))
            embodiments += [ep.get("embodiment", "unknown")] * len(e)
    x, t = np.concatenate(embs), np.concatenate(times)
    emb_names = np.array(embodiments)
    if len(x) > max_frames:
        keep = np.random.default_rng(0).choice(len(x), max_frames, replace=False)
        x, t, emb_names = x[keep], t[keep], emb_names[keep]
    x = x - x.mean(0)
    _, _, vt = np.linalg.svd(x, full_matrices=False)
    xy = x @ vt[:2].T
    fig = Figure(figsize=(10, 4), dpi=100)
    ax = fig.add_subplot(1, 2, 1)
    sc = ax.scatter(xy[:, 0], xy[:, 1], c=t, cmap="viridis", s=6)
    fig.colorbar(sc, ax=ax, label="time (fraction of episode)")
    ax.set_title("embeddings by time step")
    ax2 = fig.add_subplot(1, 2, 2)
    for name in sorted(set(emb_names)):
        m = emb_names == name
        ax2.scatter(xy[m, 0], xy[m, 1], s=6, label=name, alpha=0.7)
    ax2.set_title("embeddings by embodiment")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def summary_markdown(result: dict, checkpoint: str, what: str = "Φ") -> str:
    """``what``: the score's name, Φ for GCR / VIP, "reward" for a baseline's per-step reward."""
    rows = [
        ("checkpoint", checkpoint),
        (f"ROC AUC, final {what}: success vs failed", f"{result['auc_success_vs_failed']:.3f}"),
        (f"ROC AUC, final {what}: success vs near-miss", f"{result['auc_success_vs_near_miss']:.3f}"),
        (f"Spearman({what}, time) on successes", f"{result['spearman_success']:.3f}"),
        (f"median rise of {what} on successes (last frame - first)", f"{result['rise_success']:.3f}"),
        (
            f"mean {what} on successes at " + " / ".join(f"{f:.0%}" for f in result["profile_success"]) + " of the way",
            " / ".join(f"{v:.3f}" for v in result["profile_success"].values()),
        ),
        (f"median point where {what} first passes half its rise", f"{result['half_rise_at']:.2f} of the way"),
    ] + [(f"mean final {what}, {k}", f"{v:.3f}") for k, v in result["final_phi"].items()]
    return "\n".join(["| metric | value |", "|---|---|"] + [f"| {a} | {b} |" for a, b in rows]) + "\n"


def episodes_from(paths, camera: str = "front") -> list[dict]:
    """Every episode of the datasets as dicts for :func:`evaluate` (frames loaded into memory)."""
    from gcr.data.hdf5 import Dataset

    out = []
    for path in paths:
        with Dataset(path) as ds:
            for ep in ds:
                if camera not in ep.cameras:
                    raise GcrError(f"{path}: episode {ep.name} has no camera {camera!r} (it has {ep.cameras})")
                out.append(
                    {
                        "frames": ep.frames(camera),
                        "success": ep.success,
                        "kind": ep.kind,
                        "embodiment": ep.embodiment,
                        "name": f"{Path(path).name}:{ep.name}",
                    }
                )
    return out


def inspect_checkpoint(checkpoint, data, out_dir, camera: str = "front") -> dict:
    """Write phi_curves.png, embedding.png and summary.md to ``out_dir``; returns the metrics."""
    from gcr.reward.methods import load_reward_model

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = load_reward_model(checkpoint)
    episodes = episodes_from(data, camera)
    result = evaluate(model, episodes)
    plot_curves(result, episodes, out / "phi_curves.png", model)
    plot_embedding(model, episodes, out / "embedding.png")
    what = "Φ" if getattr(model, "baseline", None) is None else f"{model.baseline.method} reward"
    (out / "summary.md").write_text(summary_markdown(result, str(checkpoint), what))
    result["score_name"] = what
    return result
