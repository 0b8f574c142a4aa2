"""``gcr experiment report``: the paper's comparisons from an experiment's compact results.

Per grid: (a) Fig. 5-style bars of cumulative return normalised by the best run of the task,
mean ± std over seeds; (b) learning curves of success rate and return vs env steps, mean ± std
bands, one panel per task (and demo count); (c) a Table I-style Markdown table of mean return
± std, bold where within one std of the best (the paper's rule: best − mean ≤ std of the best);
(d) CSVs of every number; (e) the reward-hacking check of the learned rewards (Φ of the last
failed episodes vs the successful videos, from ``inspection.json``); (f) a verdict on each of the paper's
claims (:mod:`gcr.experiments.claims`), the oracle control drawn as the ceiling. Only the runs' numbers are
stated; with two or three seeds a difference counts as clear only when the ranges (mean ± std)
do not overlap.
"""

from __future__ import annotations

import csv
import json
import math
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

from gcr.errors import GcrError
from gcr.experiments.claims import clearly_above, verdict_table, verdicts
from gcr.experiments.inspection import goal_like

#: The paper's Table I (mean return ± std over 4 seeds; sparse + RLPD, GCR + RLPD), by (task, demos).
PAPER_TABLE1 = {
    ("pick_cube", 1): ((0.0, 0.0), (28.3, 7.3)),
    ("pick_cube", 5): ((54.6, 6.2), (53.4, 2.1)),
    ("lift", 1): ((28.2, 42.0), (306.8, 11.1)),
    ("lift", 5): ((271.7, 16.1), (287.1, 21.7)),
    ("can", 20): ((0.0, 0.0), (89.3, 28.9)),
    ("can", 100): ((0.0, 0.0), (91.2, 22.9)),
    ("square", 110): ((0.0, 0.0), (22.6, 27.0)),
    ("stack", 20): ((0.0, 0.0), (107.6, 21.7)),
    ("stack", 100): ((0.0, 0.0), (100.1, 28.9)),
}


def _read_episodes(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def cell_metrics(rdir: Path, rec: dict) -> dict:
    """Numbers of one finished cell from its episodes.csv (training episodes: the stochastic policy)."""
    target = int(rec.get("env_steps_target") or rec["cell"]["env_steps"])
    rows = _read_episodes(rdir / "episodes.csv")
    train = [r for r in rows if r.get("eval") != "1" and float(r["env_steps"]) <= target]
    evals = [r for r in rows if r.get("eval") == "1" and float(r["env_steps"]) <= target]
    steps = np.array([float(r["env_steps"]) for r in train])
    ret = np.array([float(r["return"]) for r in train])
    succ = np.array([float(r["success"]) for r in train])
    tail = max(1, len(train) // 5)
    first = next((int(s) for s, ok in zip(steps, succ) if ok), None)
    return {
        "episodes": len(train),
        "env_steps": int(steps.max()) if len(steps) else 0,
        "cumulative_return": float(ret.sum()),
        "mean_return": float(ret.mean()) if len(ret) else math.nan,
        "final_return": float(ret[-tail:].mean()) if len(ret) else math.nan,
        "success_rate": float(succ.mean()) if len(succ) else math.nan,
        "final_success_rate": float(succ[-tail:].mean()) if len(succ) else math.nan,
        "eval_success_last3": float(np.mean([float(r["success"]) for r in evals[-3:]])) if evals else math.nan,
        "first_success_env_step": first,
        "_steps": steps,
        "_return": ret,
        "_success": succ,
    }


def load_results(results: Path) -> tuple[list[dict], list[dict]]:
    """(finished cells with metrics, cells not finished) from a results folder."""
    if not results.exists():
        raise GcrError(f"{results}: no such results folder; run `gcr experiment run SPEC` first")
    done, other = [], []
    for f in sorted(results.glob("**/cell.json")):
        rec = json.loads(f.read_text())
        if rec.get("status") == "finished":
            m = cell_metrics(f.parent, rec)
            insp = f.parent / "inspection.json"
            m["inspection"] = json.loads(insp.read_text()) if insp.exists() else None
            done.append({**rec["cell"], "name": rec["name"], "machines": rec.get("machines") or [], **m})
        else:
            other.append(rec)
    if not done and not other:
        raise GcrError(
            f"{results}: no cells (no cell.json files). Pass the results folder: the spec's `results` "
            "(e.g. benchmarks/results/paper_cpu) or EXPERIMENT_DIR/results, after `gcr experiment run SPEC`"
        )
    return done, other


def _label(c: dict) -> str:
    return c["reward"] + (f" ({c['variant']})" if c.get("variant") else "")


def _group(cells: list[dict]):
    """{grid: {(task, demos): {label: [cells]}}}"""
    out: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for c in cells:
        out[c["grid"]][(c["task"], c["demos"])][_label(c)].append(c)
    return out


def _ms(values) -> tuple[float, float]:
    v = np.array([x for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))], float)
    return (float(v.mean()), float(v.std())) if len(v) else (math.nan, math.nan)


def _binned(cells: list[dict], key: str, edges: np.ndarray) -> np.ndarray:
    out = []
    for c in cells:
        s, v = c["_steps"], c[key]
        out.append(
            [
                v[(s > lo) & (s <= hi)].mean() if ((s > lo) & (s <= hi)).any() else np.nan
                for lo, hi in zip(edges[:-1], edges[1:])
            ]
        )
    return np.array(out, float)


def _row_name(task: str, demos: int) -> str:
    return f"{task}, {demos} demo{'s' if demos != 1 else ''}" if demos else f"{task}, no demos"


def write_report(results: str | Path, out: str | Path | None = None) -> Path:
    results = Path(results)
    if (results / "results").is_dir() and not list(results.glob("*/*/cell.json")):
        results = results / "results"  # an experiment folder was given
    out = Path(out) if out else results / "report"
    out.mkdir(parents=True, exist_ok=True)
    done, other = load_results(results)
    md = [
        f"# Experiment report: {results}",
        "",
        "Values from the training episodes (the stochastic policy) of each finished cell, mean ± std over "
        "seeds (population std; n = seeds). *Return* is the sparse return of an episode (1 per step while the "
        "goal holds). *Mean return* averages all training episodes of a run (Table I); *cumulative return* "
        "sums them and is normalised by the best run of the task in the grid (Fig. 5). Bold: within one std "
        "of the best (best − mean ≤ std of the best). A difference is called clear only where the ranges "
        "mean ± std do not overlap.",
        "",
    ]
    groups = _group(done)
    claims = verdicts(groups)
    md += [
        "## Verdicts on the paper's claims",
        "",
        "Per claim and grid (`gcr.experiments.claims`): *shown* where the ranges mean ± std do not overlap "
        "in the paper's direction (or overlap, for a claim of no difference), *contradicted* where they do "
        "not overlap the other way, *not shown at this budget* where they overlap, *pending* below two seeds "
        "a side. Where the grid has the oracle control, a claim not shown says whether the oracle beat sparse.",
        "",
        *verdict_table(claims),
        "",
    ]
    csv_rows, curve_rows = [], []
    for grid, rows in sorted(groups.items()):
        labels = sorted({lab for r in rows.values() for lab in r}, key=lambda s: (s.split(" ")[0] != "gcr", s))
        md += [f"## {grid}", ""] + _table(rows, labels) + _machines(rows)  # (c)
        plot_rows, borrowed = _with_ceiling(grid, rows, groups)
        plot_labels = labels + sorted({lab for r in plot_rows.values() for lab in r} - set(labels))
        _bars(plot_rows, plot_labels, out / f"{grid}_bars.png")  # (a)
        curve_rows += _curves(grid, plot_rows, plot_labels, out / f"{grid}_curves.png")  # (b)
        md += [f"![bars]({grid}_bars.png)", "", f"![curves]({grid}_curves.png)", ""] + borrowed
        md += _inspection(grid, rows, labels, out)  # (e)
        csv_rows += _cell_rows(rows)  # (d)
    if other:
        md += ["## Cells not finished", "", "| cell | status | crashes | error |", "|---|---|---|---|"]
        for rec in other:
            err = (rec.get("error") or "").replace("\n", " ").replace("|", "/")
            md.append(f"| {rec.get('name')} | {rec.get('status')} | {rec.get('crashes', 0)} | {err[-300:]} |")
        md.append("")
    _write_csv(out / "claims.csv", [{k: _r(v) if isinstance(v, float) else v for k, v in r.items()} for r in claims])
    _write_csv(out / "cells.csv", csv_rows)
    _write_csv(out / "curves.csv", curve_rows)
    md += ["Every number: `cells.csv` (one row per run) and `curves.csv` (the binned curves).", ""]
    path = out / "report.md"
    path.write_text("\n".join(md))
    return path


def _with_ceiling(grid: str, rows: dict, groups: dict) -> tuple[dict, list[str]]:
    """``rows`` for the plots, with the oracle ceiling of another grid where this one has none: a grid that
    varies only GCR (e.g. one ω2) is drawn against the oracle cells of the same task, demos, agent and budget.
    Tables and claims keep to the grid's own cells. Also the Markdown line that says where the line is from."""
    out, said = {}, []
    for key, by in rows.items():
        out[key] = dict(by)
        if any(lab.startswith("oracle") for lab in by):
            continue
        same = {(c["agent"], c["env_steps"]) for cs in by.values() for c in cs}
        for other, orows in sorted(groups.items()):
            cells = [c for c in orows.get(key, {}).get("oracle", []) if (c["agent"], c["env_steps"]) in same]
            if other != grid and cells:
                out[key][f"oracle (from {other})"] = cells
                said.append(f"The plots draw the oracle ceiling of `{other}` ({_row_name(*key)}, n={len(cells)}).")
                break
    return out, said + ([""] if said else [])


def _machine_name(m: dict) -> str:
    gpu = f", {m['gpu']}" if m.get("gpu") else ""
    return f"{m['cpu']}{gpu} ({'bf16' if m['bf16'] else 'fp32'})"


def _machines(rows: dict) -> list[str]:
    """Which machines the grid's cells ran on, when more than one kind did (bf16 or fp32 included)."""
    count: dict[str, list[str]] = defaultdict(list)
    for by in rows.values():
        for cells in by.values():
            for c in cells:
                key = " + ".join(_machine_name(m) for m in c.get("machines") or []) or "not recorded"
                count[key].append(c["name"])
    if len(count) < 2:
        return []
    md = ["Cells ran on more than one kind of machine (a learner without bf16 units computes in fp32):", ""]
    md += [f"- {key}: {', '.join(sorted(names))}" for key, names in sorted(count.items())]
    return md + [""]


def _table(rows: dict, labels: list[str]) -> list[str]:
    """Table I: mean return ± std per (task, demos) row, the verdicts, and the paper's numbers beside."""
    md = ["| task | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    verdicts = []
    for (task, demos), by in sorted(rows.items()):
        stats = {lab: _ms([c["mean_return"] for c in by.get(lab, [])]) for lab in labels}
        best = max((s for s in stats.values() if not math.isnan(s[0])), key=lambda s: s[0], default=None)
        cells_txt = []
        for lab in labels:
            m, s = stats[lab]
            n = len(by.get(lab, []))
            if not n:
                cells_txt.append("–")
                continue
            txt = f"{m:.1f} ± {s:.1f} (n={n})"
            cells_txt.append(f"**{txt}**" if best and best[0] - m <= best[1] + 1e-9 else txt)
        md.append(f"| {_row_name(task, demos)} | " + " | ".join(cells_txt) + " |")
        verdicts += _verdicts(task, demos, stats, by)
    md += [""] + verdicts + [""]
    paper = [(k, v) for k, v in PAPER_TABLE1.items() if k in rows]
    if paper and {"gcr", "sparse"} <= set(labels):
        md += [
            "Next to the paper's Table I (DrQ-based RLPD on two 84×84 cameras, 4 seeds, far longer budgets; "
            "ours: state RLPD at CPU scale):",
            "",
            "| task | ours sparse | ours GCR | paper sparse | paper GCR |",
            "|---|---|---|---|---|",
        ]
        for (task, demos), ((ps, pss), (pg, pgs)) in paper:
            by = rows[(task, demos)]
            o_s, o_g = (_ms([c["mean_return"] for c in by.get(lab, [])]) for lab in ("sparse", "gcr"))
            md.append(
                f"| {_row_name(task, demos)} | {o_s[0]:.1f} ± {o_s[1]:.1f} | {o_g[0]:.1f} ± {o_g[1]:.1f} | "
                f"{ps} ± {pss} | {pg} ± {pgs} |"
            )
        md.append("")
    return md


def _bars(rows: dict, labels: list[str], path: Path) -> None:
    """Fig. 5: cumulative return / best run of the panel, mean ± std, seeds as dots."""
    from matplotlib.figure import Figure

    keys = sorted(rows)
    fig = Figure(figsize=(max(5, 1.1 * len(labels) + 2) * len(keys), 4), dpi=100)
    axes = np.atleast_1d(fig.subplots(1, len(keys)))
    for ax, key in zip(axes, keys):
        by = rows[key]
        best = _best_cumulative(by)
        xs = [lab for lab in labels if by.get(lab)]
        ms = [_ms([c["cumulative_return"] / best for c in by[lab]]) for lab in xs]
        ax.bar(
            range(len(xs)),
            [m for m, _ in ms],
            yerr=[s for _, s in ms],
            capsize=4,
            color=[_bar_colour(x) for x in xs],
        )
        for i, lab in enumerate(xs):
            ax.scatter([i] * len(by[lab]), [c["cumulative_return"] / best for c in by[lab]], color="k", s=10, zorder=3)
        ax.set_xticks(range(len(xs)), xs, rotation=35, ha="right")
        ax.set_ylim(0, 1.1)
        ax.set_title(_row_name(*key))
        ax.set_ylabel("cumulative return / best run")
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def _bar_colour(label: str) -> str:
    """GCR blue, the oracle control (the ceiling) green, the others grey."""
    return "tab:blue" if label.startswith("gcr") else "tab:green" if label.startswith("oracle") else "tab:gray"


def _curves(grid: str, rows: dict, labels: list[str], path: Path) -> list[dict]:
    """Success rate and return vs env steps, mean ± std bands; returns the binned numbers."""
    from matplotlib.figure import Figure

    keys = sorted(rows)
    curve_rows = []
    fig = Figure(figsize=(5.5 * len(keys), 7), dpi=100)
    axes = np.array(fig.subplots(2, len(keys), squeeze=False))
    for j, key in enumerate(keys):
        by = rows[key]
        top = max(c["env_steps"] for cs in by.values() for c in cs)
        edges = np.linspace(0, max(top, 1), 11)  # 10 bins: about 10 episodes each at CPU budgets
        for lab in labels:
            if not by.get(lab):
                continue
            for i, (field, name) in enumerate((("_success", "success rate"), ("_return", "return"))):
                b = _binned(by[lab], field, edges)
                with np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # bins no run reached: NaN, not a number
                    m, s = np.nanmean(b, 0), np.nanstd(b, 0)
                if lab.startswith("oracle"):  # the control: the ceiling a learned potential can reach
                    axes[i, j].plot(edges[1:], m, "k--", label=f"{lab}, the ceiling (n={len(by[lab])})")
                    axes[i, j].fill_between(edges[1:], m - s, m + s, color="k", alpha=0.08)
                else:
                    axes[i, j].plot(edges[1:], m, label=f"{lab} (n={len(by[lab])})")
                    axes[i, j].fill_between(edges[1:], m - s, m + s, alpha=0.2)
                axes[i, j].set_ylabel(f"{name} of training episodes")
                for e, mm, ss in zip(edges[1:], m, s):
                    curve_rows.append(
                        {
                            "grid": grid,
                            "task": key[0],
                            "demos": key[1],
                            "label": lab,
                            "metric": name,
                            "env_steps_bin_end": int(e),
                            "mean": _r(mm),
                            "std": _r(ss),
                            "seeds": len(by[lab]),
                        }
                    )
        axes[0, j].set_title(_row_name(*key))
        for i in range(2):
            axes[i, j].set_xlabel("env steps")
            axes[i, j].grid(alpha=0.3)
        axes[0, j].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    return curve_rows


def _cell_rows(rows: dict) -> list[dict]:
    """One CSV row per run: its numbers, the normalised cumulative return and the inspection."""
    out = []
    for by in rows.values():
        best = _best_cumulative(by)
        for lab, cs in by.items():
            for c in cs:
                out.append(
                    {
                        k: (_r(v) if isinstance(v, float) else v)
                        for k, v in c.items()
                        if not k.startswith("_") and k != "inspection"
                    }
                    | {
                        "label": lab,
                        "normalised_cumulative_return": _r(c["cumulative_return"] / best),
                        **_insp_cols(c.get("inspection")),
                    }
                )
    return out


def _best_cumulative(by: dict) -> float:
    """The best run's cumulative return in a panel (what Fig. 5 normalises by); 1 when all are 0."""
    return max((c["cumulative_return"] for cs in by.values() for c in cs), default=0.0) or 1.0


def _r(v):
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else round(float(v), 4)


def _rise(ins: list[dict]) -> float:
    rises = [c[-1] - c[0] for i in ins for c in i.get("curves_success", []) if len(c) > 1]
    return float(np.mean(rises)) if rises else math.nan


def _hacked(insp: dict) -> int:
    """Goal-like failures by the current rule, from the scores the inspection stored (older files too)."""
    if insp.get("at_success") and "final_failed" in insp:
        return goal_like(insp["final_failed"], insp["at_success"])[1]
    return int(insp["hacked"])


def _insp_cols(insp: dict | None) -> dict:
    if not insp or "error" in insp:
        return {
            "inspected_failed": None,
            "hacked": None,
            "final_phi_failed": None,
            "final_phi_success": None,
            "phi_rise_success": None,
        }
    return {
        "inspected_failed": insp["failed_episodes"],
        "hacked": _hacked(insp),
        "final_phi_failed": _r(insp["final_failed_mean"]),
        "final_phi_success": _r(insp["final_success_mean"]),
        "phi_rise_success": _r(_rise([insp])),
    }


def _write_csv(path: Path, rows: list[dict]) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def _verdicts(task: str, demos: int, stats: dict, by: dict) -> list[str]:
    out = []
    if "gcr" in stats and "sparse" in stats and by.get("gcr") and by.get("sparse"):
        (g, gs), (s, ss) = stats["gcr"], stats["sparse"]
        if min(len(by["gcr"]), len(by["sparse"])) < 2:
            how = "one seed on a side: no claim either way yet"
        elif clearly_above(stats["gcr"], stats["sparse"]):
            how = "GCR above sparse, clearly (ranges do not overlap)"
        elif clearly_above(stats["sparse"], stats["gcr"]):
            how = "sparse above GCR, clearly (ranges do not overlap)"
        else:
            how = "no clear difference between GCR and sparse (ranges overlap)"
        seeds = "seeds " + ", ".join(
            f"{c['seed']}: {c['mean_return']:.1f}" for c in sorted(by["gcr"], key=lambda c: c["seed"])
        )
        sseeds = ", ".join(
            f"{c['seed']}: {c['mean_return']:.1f}" for c in sorted(by["sparse"], key=lambda c: c["seed"])
        )
        out.append(
            f"- {_row_name(task, demos)}: {how}; GCR {g:.1f} ± {gs:.1f} ({seeds}), sparse {s:.1f} ± {ss:.1f} "
            f"(seeds {sseeds})."
        )
    others = [lab for lab in stats if lab not in ("gcr", "sparse") and by.get(lab)]
    if others and len(by.get("gcr", [])) >= 2:
        others = [lab for lab in others if len(by[lab]) >= 2]
        above = [lab for lab in others if clearly_above(stats["gcr"], stats[lab])]
        below = [lab for lab in others if clearly_above(stats[lab], stats["gcr"])]
        overlap = [lab for lab in others if lab not in above + below]
        few = [lab for lab in stats if lab not in ("gcr", "sparse", *others) and by.get(lab)]
        out.append(
            f"- {_row_name(task, demos)}, GCR against the other rewards with two seeds or more: clearly above "
            f"{', '.join(above) or 'none'}; clearly below {', '.join(below) or 'none'}; ranges overlap: "
            f"{', '.join(overlap) or 'none'}" + (f" (one seed so far, no claim: {', '.join(few)})." if few else ".")
        )
    return out


def _inspection(grid: str, rows: dict, labels: list[str], out: Path) -> list[str]:
    from matplotlib.figure import Figure

    items = [
        (key, lab, c)
        for key, by in sorted(rows.items())
        for lab in labels
        for c in by.get(lab, [])
        if c.get("inspection") and "error" not in c["inspection"]
    ]
    errors = [
        (c["name"], c["inspection"]["error"])
        for by in rows.values()
        for cs in by.values()
        for c in cs
        if c.get("inspection") and "error" in c["inspection"]
    ]
    if not items and not errors:
        return []
    md = [
        "### Did the agent hack the learned reward?",
        "",
        "The last failed training episodes of each run (kept by the actor), scored with the run's final reward "
        "checkpoint next to the successful videos it learned from. *Goal-like* failures end at or above the "
        "score the successful videos have where the task first holds (the median over the videos): the reward "
        "takes them for the goal. The videos' final frames are the goals themselves, so their final score is a "
        "ceiling.",
        "",
        "*Rise* is the score's last minus first value along the successful videos: the most the shaping "
        "term 10·(Φ(s′) − Φ(s)) can add up to over a successful episode is 10 × rise, against 10 per step of "
        "sparse success.",
        "",
        "| task | reward | runs | failed episodes | goal-like failures | final score, failed | final score, "
        "successful videos | rise along successful videos | AUC success vs failed |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    by_label: dict = defaultdict(list)
    for key, lab, c in items:
        by_label[(key, lab)].append(c["inspection"])
    for (key, lab), ins in by_label.items():
        nf = sum(i["failed_episodes"] for i in ins)
        md.append(
            f"| {_row_name(*key)} | {lab} | {len(ins)} | {nf} | {sum(_hacked(i) for i in ins)} | "
            f"{np.mean([i['final_failed_mean'] for i in ins]):.3f} | "
            f"{np.mean([i['final_success_mean'] for i in ins]):.3f} | {_rise(ins):.3f} | "
            f"{np.nanmean([i['auc_success_vs_failed'] for i in ins]):.2f} |"
        )
    for name, err in errors:
        md.append(f"\nInspection of {name} failed: {err}")
    if by_label:
        n = len(by_label)
        fig = Figure(figsize=(4 * n, 3.4), dpi=100)
        axes = np.atleast_1d(fig.subplots(1, n))
        for ax, ((key, lab), ins) in zip(axes, by_label.items()):
            for i in ins:
                for cv in i["curves_success"]:
                    ax.plot(np.linspace(0, 1, len(cv)), cv, color="tab:green", alpha=0.5, lw=1)
                for cv in i["curves_failed"]:
                    ax.plot(np.linspace(0, 1, len(cv)), cv, color="tab:red", alpha=0.6, lw=1)
            ax.set_title(f"{lab}: {_row_name(*key)}", fontsize=9)
            ax.set_xlabel("episode time (fraction)")
            ax.set_ylabel(ins[0].get("score", "Φ"))
            ax.grid(alpha=0.3)
        axes[0].plot([], [], color="tab:green", label="successful videos")
        axes[0].plot([], [], color="tab:red", label="agent's last failed episodes")
        axes[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / f"{grid}_inspection.png")
        md += ["", f"![inspection]({grid}_inspection.png)"]
    return md + [""]
