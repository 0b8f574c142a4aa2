"""The paper's RL claims, each with a verdict from the finished cells: shown, not shown at this budget,
contradicted, or pending (one seed on a side, or none).

A claim names the grids whose cells answer it (one verdict per grid: the first and the second
recipe answer separately), a row (task, demos) and two labels ``a`` and ``b``:

* ``above``: the paper finds ``a`` above ``b``. Shown when the ranges mean ± std do not overlap
  with ``a`` higher; contradicted when they do not overlap with ``b`` higher; otherwise not shown
  at this budget.
* ``level``: the paper finds no difference. Shown when the ranges overlap; contradicted when they
  do not.

The oracle control (``--reward oracle``, the ceiling a learned Φ can reach with this agent and
budget) qualifies an ``above`` claim that is not shown: when the grid holds an oracle row, the
verdict says whether the oracle itself beat sparse there. If it did not, nothing could have
helped at that budget; if it did, the budget allowed a gain the learned reward did not make.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

#: The paper's seeds per cell; a verdict on fewer says so.
PAPER_SEEDS = 4
#: Seeds on each side before a verdict (a range needs two).
MIN_SEEDS = 2


@dataclasses.dataclass(frozen=True)
class Claim:
    key: str
    #: The paper's finding, in short.
    paper: str
    grids: tuple[str, ...]
    task: str
    demos: int
    a: str
    b: str
    relation: str = "above"  # or "level"
    #: Table I compares mean return; Fig. 5 and 6 the cumulative return (the area under the curve).
    metric: str = "mean_return"
    #: A claim about a gain (ω1 = 0 removes the cross-embodiment gain) stands only where that gain is shown.
    requires: str | None = None


def _fig5(key: str, paper: str, a: str, b: str, relation: str = "above") -> Claim:
    return Claim(
        key, paper, ("fig5_pick_cube_crop", "fig5_pick_cube"), "pick_cube", 0, a, b, relation, "cumulative_return"
    )


CLAIMS: tuple[Claim, ...] = (
    Claim(
        "table1-pick_cube-1",
        "Table I: with 1 demo, GCR + RLPD above sparse + RLPD on pick cube (28.3 ± 7.3 against 0.0 ± 0.0)",
        ("table1_pick_cube_crop", "table1_pick_cube"),
        "pick_cube",
        1,
        "gcr",
        "sparse",
    ),
    Claim(
        "table1-pick_cube-5",
        "Table I: with 5 demos, GCR + RLPD level with sparse + RLPD on pick cube (53.4 ± 2.1 against 54.6 ± 6.2)",
        ("table1_pick_cube",),
        "pick_cube",
        5,
        "gcr",
        "sparse",
        "level",
    ),
    Claim(
        "table1-lift-1",
        "Table I: with 1 demo, GCR + RLPD above sparse + RLPD on lift (306.8 ± 11.1 against 28.2 ± 42.0)",
        ("table1_lift_crop", "table1_lift"),
        "lift",
        1,
        "gcr",
        "sparse",
    ),
    Claim(
        "table1-lift_fixed-1",
        "Table I's lift row on lift_fixed (the hand's rotation held, a CPU-scale departure; the paper turns it "
        "freely): with 1 demo, GCR + RLPD above sparse + RLPD (the paper, on lift: 306.8 ± 11.1 against 28.2 ± 42.0)",
        ("table1_lift_fixed_crop",),
        "lift_fixed",
        1,
        "gcr",
        "sparse",
    ),
    _fig5("fig5-sparse", "Fig. 5: model-free, GCR above sparse on pick cube (4 of 4 seeds converge)", "gcr", "sparse"),
    *(
        _fig5(f"fig5-{b}", f"Fig. 5: model-free, GCR above {b} on pick cube (the goal-contrastive term)", "gcr", b)
        for b in ("vip-frozen", "vip-online")
    ),
    *(
        _fig5(f"fig5-{b}", f"Fig. 5: model-free, GCR above the IRL baseline {b} on pick cube", "gcr", b)
        for b in ("r2r", "gail", "vice", "airl")
    ),
    _fig5("fig5-gcr-ic", "Fig. 5: GCR (IC) performs like GCR (SC)", "gcr-ic", "gcr", "level"),
    _fig5("fig5-gcr-abs", "Fig. 5: absolute rewards like delta rewards on the simple tasks", "gcr-abs", "gcr", "level"),
    *(
        Claim(
            f"fig6-{suffix}-cross",
            "Fig. 6: cross-embodiment videos (panda + iiwa) above the panda videos alone on lift",
            (grid,),
            "lift",
            1,
            "gcr (panda_iiwa)",
            panda,
            metric="cumulative_return",
        )
        for grid, suffix, panda in (
            ("cross_embodiment_lift_crop", "crop", "gcr"),
            ("cross_embodiment_lift", "first", "gcr (panda)"),
        )
    ),
    *(
        Claim(
            f"fig6-{suffix}-omega1",
            "Fig. 6: ω1 = 0 negates the cross-embodiment gain (panda + iiwa above panda + iiwa with ω1 = 0)",
            (grid,),
            "lift",
            1,
            "gcr (panda_iiwa)",
            "gcr (panda_iiwa_omega1_0)",
            metric="cumulative_return",
            requires=f"fig6-{suffix}-cross",
        )
        for grid, suffix in (("cross_embodiment_lift_crop", "crop"), ("cross_embodiment_lift", "first"))
    ),
)

VERDICTS = ("shown", "not shown at this budget", "contradicted", "pending", "not run")


def _stats(cells: list[dict], metric: str) -> tuple[float, float, int]:
    v = np.array([c[metric] for c in cells if c.get(metric) is not None and not math.isnan(c[metric])], float)
    return (float(v.mean()), float(v.std()), len(v)) if len(v) else (math.nan, math.nan, 0)


def clearly_above(x: tuple, y: tuple) -> bool:
    """``x`` above ``y``, (mean, std, ...) each, with the ranges mean ± std apart: the report's one rule for a
    clear difference."""
    return x[0] - x[1] > y[0] + y[1]


def judge(claim: Claim, grid: str, rows: dict, earlier: dict[str, str] | None = None) -> dict:
    """The verdict of ``claim`` from one grid's cells (``rows``: {(task, demos): {label: [cells]}}); ``earlier``:
    the verdicts so far by claim key (for ``requires``)."""
    by = rows.get((claim.task, claim.demos), {})
    a, b = _stats(by.get(claim.a, []), claim.metric), _stats(by.get(claim.b, []), claim.metric)
    out = {"claim": claim.key, "paper": claim.paper, "grid": grid, "metric": claim.metric, "a": claim.a, "b": claim.b}
    out |= {"a_mean": a[0], "a_std": a[1], "a_seeds": a[2], "b_mean": b[0], "b_std": b[1], "b_seeds": b[2]}
    if not a[2] or not b[2]:
        return out | {"verdict": "not run", "why": f"no finished cell of {claim.a if not a[2] else claim.b} yet"}
    if min(a[2], b[2]) < MIN_SEEDS:
        return out | {"verdict": "pending", "why": f"{a[2]} and {b[2]} seeds so far; a verdict needs {MIN_SEEDS}"}
    few = f" ({min(a[2], b[2])} seeds, the paper {PAPER_SEEDS})" if min(a[2], b[2]) < PAPER_SEEDS else ""
    apart = clearly_above(a, b) or clearly_above(b, a)
    if claim.relation == "level":
        if not apart and not _learned(by, claim, a, b):
            why = "level only at the floor: neither learned" + few
            return out | {"verdict": "not shown at this budget", "why": why}
        if not apart:
            return out | {"verdict": "shown", "why": "the ranges overlap" + few}
        higher = claim.a if a[0] > b[0] else claim.b
        return out | {"verdict": "contradicted", "why": f"{higher} is clearly higher" + few}
    if clearly_above(a, b) and claim.requires and (earlier or {}).get(claim.requires) != "shown":
        why = f"the ranges do not overlap, but the gain it is about ({claim.requires}) is not shown" + few
        return out | {"verdict": "not shown at this budget", "why": why}
    if clearly_above(a, b):
        return out | {"verdict": "shown", "why": "the ranges do not overlap" + few}
    if clearly_above(b, a):
        return out | {"verdict": "contradicted", "why": f"{claim.b} is clearly higher" + few}
    return out | {"verdict": "not shown at this budget", "why": "the ranges overlap" + few + _ceiling(by, claim.metric)}


def _learned(by: dict, claim: Claim, a: tuple, b: tuple) -> bool:
    """Whether a claim of no difference compares rewards that learned: one side above 0 and, where the row has
    sparse and neither side is it, one side clearly above sparse."""
    if max(a[0], b[0]) <= 0:
        return False
    if "sparse" in (claim.a, claim.b) or not by.get("sparse"):
        return True
    s = _stats(by["sparse"], claim.metric)
    return clearly_above(a, s) or clearly_above(b, s)


def _ceiling(by: dict, metric: str) -> str:
    """What the oracle control says about the budget, where the grid has it."""
    o, s = _stats(by.get("oracle", []), metric), _stats(by.get("sparse", []), metric)
    if not o[2] or not s[2]:
        return ""
    if clearly_above(o, s):
        return "; the oracle control beat sparse here, so the budget allowed a gain the learned reward did not make"
    return "; the oracle control did not beat sparse either: at this budget no reward is shown to help"


def verdicts(groups: dict) -> list[dict]:
    """Every claim's verdict in every grid it names (``groups``: {grid: rows}; grids not run say so)."""
    out: list[dict] = []
    for c in CLAIMS:
        for g in c.grids:
            earlier = {r["claim"]: r["verdict"] for r in out if r["grid"] == g}
            out.append(judge(c, g, groups.get(g, {}), earlier))
    return out


def verdict_table(rows: list[dict]) -> list[str]:
    """Markdown: one line per claim and grid, with the numbers behind the verdict."""

    def num(r, side):
        n = r[f"{side}_seeds"]
        return f"{r[f'{side}_mean']:.1f} ± {r[f'{side}_std']:.1f} (n={n})" if n else "–"

    md = [
        "| claim (the paper's finding) | grid | metric | a | b | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {r['paper']} | {r['grid']} | {r['metric'].replace('_', ' ')} | {r['a']}: {num(r, 'a')} | "
            f"{r['b']}: {num(r, 'b')} | **{r['verdict']}**: {r['why']} |"
        )
    return md
