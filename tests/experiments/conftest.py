"""Shared by the experiment tests: a finished cell's compact results, written by hand."""

import json
from pathlib import Path

import pytest


def write_fake_cell(
    results: Path, reward: str, seed: int, returns: list[float], grid: str = "g", machines: list | None = None
) -> None:
    rdir = results / grid / f"pick_cube-{reward}-rlpd-d1-s{seed}"
    rdir.mkdir(parents=True)
    rows = ["episode,env_steps,return,success,eval"] + [
        f"{i},{100 * (i + 1)},{r},{int(r > 0)},0" for i, r in enumerate(returns)
    ]
    (rdir / "episodes.csv").write_text("\n".join(rows) + "\n")
    cell = {
        "grid": grid,
        "task": "pick_cube",
        "reward": reward,
        "agent": "rlpd",
        "demos": 1,
        "variant": "",
        "seed": seed,
        "env_steps": 100 * len(returns),
    }
    (rdir / "cell.json").write_text(
        json.dumps(
            {
                "name": f"{grid}/{rdir.name}",
                "status": "finished",
                "cell": cell,
                "env_steps_target": cell["env_steps"],
                **({"machines": machines} if machines is not None else {}),
            }
        )
    )


@pytest.fixture
def fake_cell():
    """``fake_cell(results, reward, seed, returns, grid="g", machines=None)``: a finished cell whose training
    episodes have these returns (100 env steps each; success where the return is above 0)."""
    return write_fake_cell
