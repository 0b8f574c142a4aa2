"""The README's picture of the two placements: the paper's five roles, one box each, and who talks to whom.

python benchmarks/placement_diagram.py     # writes benchmarks/results/placements.png
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

OUT = Path(__file__).parent / "results" / "placements.png"
BOX_W, BOX_H = 2.3, 0.9
ROLES = {  # role: (x, y) of the box centre
    "actor": (1.5, 2.5),
    "learner": (5.4, 4.1),
    "goal classifier": (5.4, 0.8),
    "reward predictor": (9.1, 4.1),
    "reward learner": (9.1, 2.0),
}
EDGES = (  # (from, to, label, bend)
    ("actor", "learner", "transitions", 0.15),
    ("learner", "actor", "policy weights", 0.15),
    ("actor", "goal classifier", "next frame", 0.25),
    ("goal classifier", "actor", "reward (success)", 0.25),
    ("actor", "reward learner", "failed episodes' last frames", 0.0),
    ("learner", "reward predictor", "frames", 0.2),
    ("reward predictor", "learner", "Φ, version", 0.2),
    ("reward learner", "reward predictor", "checkpoints", 0.0),
)


def _panel(ax, title: str, groups: list[tuple[str, list[str], str]]) -> None:
    ax.set_xlim(0, 10.7)
    ax.set_ylim(0, 5.2)
    ax.axis("off")
    ax.set_title(title, fontsize=11, loc="left")
    for label, members, color in groups:
        xs = [ROLES[m][0] for m in members]
        ys = [ROLES[m][1] for m in members]
        x0, x1 = min(xs) - BOX_W / 2 - 0.25, max(xs) + BOX_W / 2 + 0.25
        y0, y1 = min(ys) - BOX_H / 2 - 0.3, max(ys) + BOX_H / 2 + 0.45
        ax.add_patch(
            FancyBboxPatch((x0, y0), x1 - x0, y1 - y0, boxstyle="round,pad=0.05", fill=False, ls="--", ec=color, lw=1.4)
        )
        ax.text(x0 + 0.1, y1 - 0.25, label, fontsize=8.5, color=color, va="center")
    for name, (x, y) in ROLES.items():
        ax.add_patch(
            FancyBboxPatch(
                (x - BOX_W / 2, y - BOX_H / 2), BOX_W, BOX_H, boxstyle="round,pad=0.05", fc="#eef3fb", ec="#345"
            )
        )
        ax.text(x, y, name, ha="center", va="center", fontsize=10)
    for a, b, label, bend in EDGES:
        (xa, ya), (xb, yb) = ROLES[a], ROLES[b]
        arrow = FancyArrowPatch(
            (xa, ya),
            (xb, yb),
            connectionstyle=f"arc3,rad={bend}",
            arrowstyle="-|>",
            mutation_scale=11,
            lw=1.0,
            color="#555",
            shrinkA=30,
            shrinkB=30,
        )
        ax.add_patch(arrow)
        mx, my = (xa + xb) / 2, (ya + yb) / 2
        dx, dy = yb - ya, xa - xb  # perpendicular, toward the arc's bulge
        norm = max(1e-9, (dx * dx + dy * dy) ** 0.5)
        off = 0.55 * bend / 0.2 if bend else 0.18
        ax.text(mx + dx / norm * off, my + dy / norm * off, label, fontsize=7.5, ha="center", va="center", color="#333")


def main() -> None:
    fig = Figure(figsize=(12, 9), dpi=110)
    top, bottom = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2)
    _panel(
        top,
        "in-process (the default for a simulator on one host): one process; the actor steps in one thread while "
        "a worker does the rest\non the buffer as it was at the last sync, every 10 env steps: deterministic",
        [("one process", list(ROLES), "#2a7")],
    )
    _panel(
        bottom,
        "processes (a robot, or several hosts): five processes over ZeroMQ (CURVE off loopback), supervised "
        "and restarted",
        [
            ("robot PC", ["actor"], "#c52"),
            ("GPU server", ["learner", "reward predictor", "reward learner", "goal classifier"], "#27c"),
        ],
    )
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT)
    print(OUT)


if __name__ == "__main__":
    main()
