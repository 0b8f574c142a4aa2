"""Verdicts on the paper's claims: each rule against a hand-made set of runs, and the report's section."""

import csv

from gcr.experiments.claims import CLAIMS, judge, verdicts


def _cells(*values, metric="mean_return"):
    return [{metric: float(v)} for v in values]


def _claim(key):
    return next(c for c in CLAIMS if c.key == key)


T1 = _claim("table1-pick_cube-1")
ROW = ("pick_cube", 1)


def test_above_claims_are_shown_contradicted_or_not_shown_by_the_ranges():
    def verdict(gcr, sparse, **more):
        rows = {ROW: {"gcr": _cells(*gcr), "sparse": _cells(*sparse), **{k: _cells(*v) for k, v in more.items()}}}
        return judge(T1, "table1_pick_cube_crop", rows)

    r = verdict([30, 34, 28, 32], [0, 2, 1, 1])  # 31 ± 2.2 against 1 ± 0.7
    assert r["verdict"] == "shown" and r["a_seeds"] == 4 and r["a_mean"] == 31.0 and "paper" not in r["why"]
    assert verdict([0, 2], [30, 34])["verdict"] == "contradicted"
    r = verdict([10, 20, 30], [5, 15, 25])
    assert r["verdict"] == "not shown at this budget" and "(3 seeds, the paper 4)" in r["why"]
    # The oracle control says whether anything could have helped at this budget.
    assert "did not beat sparse either" in verdict([10, 20], [5, 15], oracle=[8, 18])["why"]
    assert "the budget allowed a gain" in verdict([10, 20], [5, 15], oracle=[60, 70])["why"]
    assert verdict([10], [0, 0])["verdict"] == "pending"
    assert judge(T1, "table1_pick_cube_crop", {ROW: {"gcr": _cells(1, 2)}})["verdict"] == "not run"


def test_a_claim_of_no_difference_needs_rewards_that_learned():
    five = _claim("table1-pick_cube-5")
    row = ("pick_cube", 5)
    assert judge(five, "g", {row: {"gcr": _cells(50, 52), "sparse": _cells(47, 51)}})["verdict"] == "shown"
    r = judge(five, "g", {row: {"gcr": _cells(50, 52), "sparse": _cells(10, 12)}})
    assert r["verdict"] == "contradicted" and "gcr is clearly higher" in r["why"]
    ic, m = _claim("fig5-gcr-ic"), "cumulative_return"
    row = ("pick_cube", 0)
    floor = {"gcr-ic": _cells(0, 0, metric=m), "gcr": _cells(0, 6, metric=m), "sparse": _cells(0, 0, metric=m)}
    r = judge(ic, "fig5_pick_cube", {row: floor})
    assert r["verdict"] == "not shown at this budget" and "neither learned" in r["why"]
    learned = {**floor, "gcr-ic": _cells(40, 50, metric=m), "gcr": _cells(44, 52, metric=m)}
    assert judge(ic, "fig5_pick_cube", {row: learned})["verdict"] == "shown"


def test_the_omega1_ablation_stands_only_where_the_cross_embodiment_gain_is_shown():
    m, row = "cumulative_return", ("lift", 1)

    def grid(panda, both, omega0):
        return {
            "cross_embodiment_lift_crop": {
                row: {
                    "gcr": _cells(*panda, metric=m),
                    "gcr (panda_iiwa)": _cells(*both, metric=m),
                    "gcr (panda_iiwa_omega1_0)": _cells(*omega0, metric=m),
                }
            }
        }

    def crop(rows):
        return {r["claim"]: r["verdict"] for r in verdicts(rows) if r["grid"] == "cross_embodiment_lift_crop"}

    v = crop(grid([5, 7], [40, 44], [6, 8]))
    assert v == {"fig6-crop-cross": "shown", "fig6-crop-omega1": "shown"}
    v = crop(grid([50, 60], [40, 44], [6, 8]))  # no gain from the iiwa videos: nothing for ω1 = 0 to remove
    assert v == {"fig6-crop-cross": "contradicted", "fig6-crop-omega1": "not shown at this budget"}


def test_the_report_opens_with_the_verdicts_and_writes_them_as_csv(tmp_path, fake_cell):
    from gcr.experiments.comparison import write_report

    res = tmp_path / "results"
    for seed, (g, s, o) in enumerate([(30, 0, 40), (34, 2, 44)]):
        fake_cell(res, "gcr", seed, [0, g], grid="table1_pick_cube_crop")
        fake_cell(res, "sparse", seed, [0, s], grid="table1_pick_cube_crop")
        fake_cell(res, "oracle", seed, [0, o], grid="table1_pick_cube_crop")
    md = write_report(res).read_text()
    head = md.split("## Verdicts on the paper's claims")[1].split("\n## ")[0]
    assert "| table1_pick_cube_crop | mean return | gcr: 16.0 ± 1.0 (n=2) | sparse: 0.5 ± 0.5 (n=2) | **shown**" in head
    assert "| table1_lift_crop |" in head and "**not run**" in head
    with open(res / "report" / "claims.csv") as f:
        rows = {(r["claim"], r["grid"]): r for r in csv.DictReader(f)}
    assert rows[("table1-pick_cube-1", "table1_pick_cube_crop")]["verdict"] == "shown"
    assert len(rows) == sum(len(c.grids) for c in CLAIMS)
