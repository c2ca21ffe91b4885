"""Two-stage bootstrap intervals and paired claims of sweep tables (sgm/sweep/stats.py, report)."""

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from sgm.sweep.report import interval_section
from sgm.sweep.stats import Unit, claimed_direction, load_unit, paired_interval, row_interval, verdict


def unit(seed, point, reps, windows=(1, 2, 3), refs=None, metric="fid_ave"):
    return Unit(seed, list(windows), (len(reps), 4, seed, len(windows)), {metric: (point, np.asarray(reps, float))},
                refs or {}, {})


def test_verdicts_read_the_interval_only():
    assert verdict(-3.0, -1.0, "lower") == "reproduced"
    assert verdict(1.0, 3.0, "lower") == "refuted"
    assert verdict(-1.0, 3.0, "lower") == "inconclusive"
    assert verdict(0.01, 0.02, "higher") == "reproduced" and verdict(-0.02, -0.01, "higher") == "refuted"
    assert verdict(float("nan"), 1.0, "lower") == "no data"
    assert claimed_direction("fid_ave", [33.1, 118.6]) == "lower"
    assert claimed_direction("nc_ave", [0.902, 0.891]) == "higher"
    assert claimed_direction("nc_ave", [0.891, None]) == "higher"  # unreported: the metric's better side
    assert claimed_direction("exact_collision", None) == "lower"


def test_row_interval_spans_seeds_and_windows():
    rng = np.random.default_rng(0)
    tight = [unit(s, 10.0 + 0.1 * s, 10.0 + 0.1 * s + 0.05 * rng.standard_normal(200)) for s in range(3)]
    m, lo, hi = row_interval(tight, "fid_ave")
    assert m == pytest.approx(10.1) and lo < m < hi and hi - lo < 0.5
    spread = [unit(s, 10.0 + 5 * s, 10.0 + 5 * s + 0.05 * rng.standard_normal(200)) for s in range(3)]
    m2, lo2, hi2 = row_interval(spread, "fid_ave")
    assert hi2 - lo2 > 10 * (hi - lo)  # seed spread widens the interval
    noisy = [unit(0, 10.0, 10.0 + 3.0 * rng.standard_normal(200))]
    _, lo3, hi3 = row_interval(noisy, "fid_ave")
    assert 8 < hi3 - lo3 < 16  # one seed: the window interval (about +- 1.96 * 3)


def test_paired_differences_cancel_what_rows_share():
    rng = np.random.default_rng(1)
    shared = [rng.standard_normal(200) * 4.0 for _ in range(3)]  # window noise both rows see
    a = [unit(s, 20.0 + s, 20.0 + s + shared[s]) for s in range(3)]
    b = [unit(s, 21.0 + s, 21.0 + s + shared[s] + 0.1 * rng.standard_normal(200)) for s in range(3)]
    d, lo, hi, n = paired_interval(a, b, "fid_ave")
    assert n == 3 and d == pytest.approx(-1.0) and hi < 0  # A lower, although the row intervals overlap
    assert verdict(lo, hi, "lower") == "reproduced" and verdict(lo, hi, "higher") == "refuted"
    _, la, ha = row_interval(a, "fid_ave")
    _, lb, hb = row_interval(b, "fid_ave")
    assert la < hb and lb < ha  # unpaired, the rows would not separate
    # other windows (or other draws) are not paired: that seed is left out
    c = [unit(0, 19.0, 19.0 + shared[0], windows=(4, 5, 6))] + b[1:]
    assert paired_interval(a, c, "fid_ave")[3] == 2
    # against a reference row stored in A's own evaluations
    ref = {"straight_walk": {"fid_ave": (25.0, 25.0 + shared[0])}}
    a0 = [unit(0, 20.0, 20.0 + shared[0], refs=ref)]
    d, lo, hi, n = paired_interval(a0, [], "fid_ave", b_reference="straight_walk")
    assert n == 1 and d == pytest.approx(-5.0) and hi == pytest.approx(-5.0) and lo == pytest.approx(-5.0)


def _results(tmp_path, name, seed, fid, nc, walk_nc, windows):
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal(50)

    def summ(point, scale):
        return {"value": point, "lo": point - scale, "hi": point + scale,
                "replicates": list(point + scale * noise)}

    res = {"splits": {"test": {
        "windows": len(windows), "window_index": windows,
        "gt": {"motion_fid": {"ave": 2.0}, "non_collision": {"mean": 0.99}, "scene_collision": {"rate": 0.0}},
        "references": {"straight_walk": {"motion_fid": {"ave": 4.0}, "non_collision": {"mean": walk_nc},
                                         "scene_collision": {"rate": 0.3}}},
        "bootstrap": {"replicates": 50, "folds": 10, "seed": seed, "level": 0.95,
                      "fid_ave": summ(fid, 1.0), "nc_ave": summ(nc, 0.005), "exact_collision": summ(0.2, 0.01),
                      "references": {"straight_walk": {"nc_ave": summ(walk_nc, 0.005),
                                                       "exact_collision": summ(0.3, 0.01)}}}}}}
    d = tmp_path / f"{name}-{seed}"
    (d / "eval").mkdir(parents=True)
    (d / "eval" / "results.json").write_text(json.dumps(res))
    return {"params": {"ablation": name, "seed": seed}, "run_dir": str(d), "metrics": {}}


def test_report_prints_intervals_claims_and_the_scene_awareness_check(tmp_path):
    w = list(range(20))
    recs = [_results(tmp_path, "md", s, 30.0 + s, 0.90, 0.85, w) for s in range(3)]
    recs += [_results(tmp_path, "mdpc", s, 20.0 + s, 0.90, 0.85, w) for s in range(3)]
    assert load_unit(recs[0]["run_dir"], "test", 0).metrics["fid_ave"][0] == 30.0
    assert load_unit(recs[0]["run_dir"], "val", 0) is None
    sweep = SimpleNamespace(report={
        "claims": [{"name": "P+C", "a": "mdpc", "b": "md", "metric": "fid_ave", "paper": [27.6, 32.1]},
                   {"name": "P+C", "a": "mdpc", "b": "md", "metric": "nc_ave", "paper": [0.943, 0.902]},
                   {"name": "C", "a": "mdc", "b": "md", "metric": "fid_ave", "paper": [28.7, 32.1]}],
        "scene_aware": ["mdpc"]})
    text = "\n".join(interval_section(recs, ["ablation"], "test", sweep))
    assert "| M+D+P+C (full) | x | x | x | x |" in text and "21.0 [" in text
    assert "GT (real test motions)" in text and "straight walk (scene-agnostic)" in text
    fid_claim = next(ln for ln in text.splitlines() if ln.startswith("| P+C | Motion FID"))
    assert fid_claim.endswith("| 3 | - | reproduced |") and "-10.0 [-10.0, -10.0]" in fid_claim  # no curves
    nc_claim = next(ln for ln in text.splitlines() if ln.startswith("| P+C | non-collision"))
    assert nc_claim.endswith("| 3 | - | inconclusive |")  # the same NC on the same draws: difference 0
    assert "| C | Motion FID ave | 28.7 vs 32.1 | - | - | - | 0 | - | no data |" in text
    aware = [ln for ln in text.splitlines() if ln.startswith("| M+D+P+C (full) | non-collision")]
    assert aware and aware[0].endswith("better than the reference |")  # 0.90 vs 0.85, same windows
    assert interval_section([{"params": {"ablation": "md"}, "run_dir": str(tmp_path / "none")}], ["ablation"],
                            "test", sweep) == []


def test_training_length_counts_the_trials_a_stopping_rule_ended():
    from sgm.sweep.report import length_section

    stop = {"monitor": "val/fid_ave", "best": 9.0, "at_batch": 700}
    recs = [{"params": {"ablation": "mdpc", "seed": 0}, "batches": 700, "stopped_early": stop},
            {"params": {"ablation": "mdpc", "seed": 1}, "batches": 1500, "stopped_early": None},
            {"params": {"ablation": "csgn", "seed": 0}, "batches": 1500},
            {"params": {"ablation": "m", "seed": 0}}]  # an old trial without a batch count: left out
    lines = length_section(recs, ["ablation"])
    rows = [ln for ln in lines if ln.startswith("| CSGN") or ln.startswith("| M+D+P+C")]
    assert rows == ["| CSGN | 1 | 1500 (1500..1500) | 0 of 1 | - |",
                    "| M+D+P+C (full) | 2 | 1100 (700..1500) | 1 of 2 (val/fid_ave) | 9.00 |"]
    assert not any(ln.startswith("| M |") for ln in lines)
    assert length_section([{"params": {"ablation": "m"}}], ["ablation"]) == []


def _history(rec, fids, batches=(100, 200, 300, 400)):
    """Write a trial's result.json with quick-validation Motion FIDs at ``batches``."""
    hist = [{"batch": b, "fid_ave": f, "nc_ave": 0.9} for b, f in zip(batches, fids)]
    (Path(rec["run_dir"]) / "result.json").write_text(json.dumps({"val_history": hist}))


def test_curves_say_whether_a_claims_sign_held_and_mark_the_others_budget_limited(tmp_path):
    from sgm.sweep.curves import claim_verdict, plot_curves, row_curves, sign_held

    w = list(range(20))
    recs = [_results(tmp_path, "md", s, 30.0 + s, 0.90, 0.85, w) for s in range(2)]
    recs += [_results(tmp_path, "mdpc", s, 20.0 + s, 0.90, 0.85, w) for s in range(2)]
    recs += [_results(tmp_path, "m", s, 35.0 + s, 0.90, 0.85, w) for s in range(2)]
    for r in recs[:2]:  # md: above mdpc at every validation
        _history(r, [60, 45, 38, 31])
    for r, off in zip(recs[2:4], (0, 2)):  # mdpc: below md throughout (seeds 2 apart: a band)
        _history(r, [55 + off, 40 + off, 30 + off, 21 + off])
    for r in recs[4:]:  # m: crosses md at the last validation but one
        _history(r, [70, 50, 36, 36.5])
    curves = row_curves(recs, ["ablation"])
    x, mean, lo, hi, n = curves["mdpc"]["fid_ave"]
    assert x.tolist() == [100, 200, 300, 400] and n == 2 and mean.tolist() == [56, 41, 31, 22]
    assert lo.tolist() == [55, 40, 30, 21] and hi.tolist() == [57, 42, 32, 23]
    assert sign_held(curves, "mdpc", "md", "fid_ave", -10.0) is True
    assert sign_held(curves, "m", "md", "fid_ave", 5.0) is False  # m - md: +5.5, -2.0, +5.5 over the last three
    assert sign_held(curves, "mdpc", "md", "exact_collision", -1.0) is None  # not in the histories
    assert sign_held(curves, "mdpc", "md", "fid_ave", -10.0, last=5) is None  # only 4 validations
    assert claim_verdict("refuted", False) == "budget-limited" and claim_verdict("inconclusive", False) == "inconclusive"
    assert claim_verdict("reproduced", None) == "reproduced"

    sweep = SimpleNamespace(report={"claims": [{"name": "P+C", "a": "mdpc", "b": "md", "metric": "fid_ave",
                                                "paper": [27.6, 32.1]},
                                               {"name": "M", "a": "m", "b": "md", "metric": "fid_ave",
                                                "paper": [30.0, 32.1]}]})
    text = "\n".join(interval_section(recs, ["ablation"], "test", sweep, curves=curves))
    pc, m = (next(ln for ln in text.splitlines() if ln.startswith(f"| {c} | Motion FID")) for c in ("P+C", "M"))
    assert pc.endswith("| 2 | yes | reproduced |")
    assert m.endswith("| 2 | no | budget-limited |"), m  # refuted at the end, not before
    png = plot_curves(curves, tmp_path / "curves.png", {"mdpc": "full"})
    assert png.is_file() and png.stat().st_size > 5000
    assert plot_curves({}, tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()


def test_report_include_reads_shared_rows_from_another_study_with_the_same_protocol(tmp_path):
    import optuna
    import yaml

    from sgm.sweep.report import included_records
    from sgm.sweep.spec import SweepError, load_sweep

    def spec(name, rows, train, **extra):
        d = {"name": name, "base": ["data.root=/x"], "grid": {"ablation": rows, "seed": [0, 1]},
             "objective": {"metric": "test/fid_ave", "direction": "minimize"}, "protocol": "cpu",
             "protocols": {"cpu": {"train": train, "eval": {"max_windows": 8}}},
             "storage": f"sqlite:///{tmp_path / name}.db", "dir": str(tmp_path / name), **extra}
        p = tmp_path / f"{name}.yaml"
        p.write_text(yaml.safe_dump(d))
        return p

    t1 = spec("t1", ["csgn", "md"], ["max_batches=5"])
    study = optuna.create_study(study_name="t1", storage=f"sqlite:///{tmp_path / 't1'}.db")
    dist = {"ablation": optuna.distributions.CategoricalDistribution(["csgn", "md"]),
            "seed": optuna.distributions.CategoricalDistribution([0, 1, 2])}
    for ab, seed in (("csgn", 0), ("md", 0), ("md", 2)):
        study.add_trial(optuna.trial.create_trial(params={"ablation": ab, "seed": seed}, distributions=dist, value=1.0,
                                                  user_attrs={"run_dir": f"/r/{ab}{seed}", "metrics": {}}))
    t2 = spec("t2", ["hp_gan"], ["max_batches=5"], report={"include": [{"sweep": str(t1), "rows": ["md"]}]})
    recs, notes = included_records(load_sweep(t2))
    assert [(r["params"]["ablation"], r["params"]["seed"]) for r in recs] == [("md", 0)]  # seed 2: not in t2's grid
    assert "rows md from the study of" in notes[0]
    other = spec("t3", ["hp_gan"], ["max_batches=9"], report={"include": [{"sweep": str(t1), "rows": ["md"]}]})
    with pytest.raises(SweepError, match="trains or evaluates differently"):
        included_records(load_sweep(other))


def test_report_quality_table_averages_seeds_scales_units_and_adds_reference_rows():
    from sgm.sweep.report import group_rows, quality_markdown

    def rec(name, seed, below, bone_m, walk_below):
        m = {"test/below_floor": below, "test/bone_spread": bone_m, "test/jitter": 1.0 + seed,
             "test/gt_below_floor": 0.0, "test/walk_below_floor": walk_below}
        return {"number": seed, "params": {"ablation": name, "seed": seed}, "metrics": m}

    recs = [rec("two_stage", 0, 0.4, 0.002, 0.1), rec("two_stage", 1, 0.6, 0.004, 0.3), rec("md", 0, 0.1, 0.0, 0.2)]
    rows = group_rows(recs, ["ablation"], "test")
    lines = quality_markdown(recs, rows, "test", {"md": "CSGN + M"})
    two = next(ln for ln in lines if ln.startswith("| Two-Stage GAN |")).split(" | ")
    head = next(ln for ln in lines if ln.startswith("| Method |")).split(" | ")
    col = {h.strip("| "): i for i, h in enumerate(head)}
    assert two[col["below floor ↓"]] == "0.500 ± 0.141" and two[col["bone spread (mm)"]] == "3.0 ± 1.4"
    assert two[col["jitter (m/s²)"]] == "1.50 ± 0.71" and two[col["skating ↓"]] == "-"
    assert any(ln.startswith("| CSGN + M | ") for ln in lines)
    walk = next(ln for ln in lines if ln.startswith("| straight walk")).split(" | ")
    assert walk[col["below floor ↓"]] == "0.200"  # the mean over every trial's own reference row
    assert not any(ln.startswith("| random yaw") for ln in lines)  # no data, no row
    bare = [{"number": 0, "params": {"ablation": "md", "seed": 0}, "metrics": {"test/fid_ave": 3.0}}]
    assert quality_markdown(bare, group_rows(bare, ["ablation"], "test"), "test") == []


def test_seed_groups_table_pairs_two_configurations_by_seed(tmp_path):
    """benchmarks/seed_groups_table.py (the tuned-vs-defaults comparison on test): group means
    with the per-seed points, and the paired difference that cancels the windows both share."""
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import seed_groups_table

    w = list(range(20))
    tuned = [_results(tmp_path, "tuned", s, 20.0 + s, 0.95, 0.85, w)["run_dir"] for s in range(3)]
    defaults = [_results(tmp_path, "defaults", s, 30.0 + s, 0.90, 0.85, w)["run_dir"] for s in range(3)]
    text = seed_groups_table.main([f"tuned={','.join(tuned)}", f"defaults={','.join(defaults)}", "--base", "defaults"])
    lines = text.splitlines()
    tuned_row = next(ln for ln in lines if ln.startswith("| tuned |"))
    assert "| 3 | 21.000 [" in tuned_row and "(20, 21, 22)" in tuned_row
    diff = next(ln for ln in lines if ln.startswith("| tuned - defaults |"))
    # the same noise per seed in both groups: the difference is exactly -10 in every draw
    assert "-10.000 [-10.000, -10.000]" in diff and "+0.050 [+0.050, +0.050]" in diff and diff.endswith("| 3 |")
    # one seed evaluated on other windows does not pair: two seeds left
    other = _results(tmp_path / "o", "defaults", 0, 30.0, 0.90, 0.85, list(range(1, 21)))["run_dir"]
    text = seed_groups_table.main([f"tuned={','.join(tuned)}", f"defaults={','.join([other] + defaults[1:])}",
                                   "--base", "defaults"])
    assert next(ln for ln in text.splitlines() if ln.startswith("| tuned - defaults |")).endswith("| 2 |")
    assert "one seed" not in text and "one seed" in seed_groups_table.main([f"tuned={tuned[0]}"])
    with pytest.raises(SystemExit, match="nowhere/eval/results.json"):
        seed_groups_table.main([f"tuned={tmp_path / 'nowhere'}"])
