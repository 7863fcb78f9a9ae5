"""scripts/real_path_training.py: the estimated-vs-exact comparison's paired gap and its target."""

import importlib.util
import json
from pathlib import Path

import pytest

spec = importlib.util.spec_from_file_location("real_path_training", Path(__file__).parents[1] / "scripts" / "real_path_training.py")
rpt = importlib.util.module_from_spec(spec)
spec.loader.exec_module(rpt)


def _row(seed, f, m, epe=2.0):
    return {"run": f"r{seed}", "seed": seed, "epe": epe, "friction_d_err": f, "mass_d_err": m,
            "friction_ridge": f - 2, "mass_ridge": m - 2}


def test_the_paired_gap_is_estimated_minus_exact_per_seed_and_judges_the_one_bin_target():
    exact = [_row(0, 8.0, 7.0), _row(1, 9.0, 8.0)]
    est = [_row(0, 8.5, 9.0), _row(1, 9.5, 9.0)]
    c = rpt.compare(exact, est)
    assert c["gap"]["friction_d_err"]["mean"] == pytest.approx(0.5)
    assert c["gap"]["friction_d_err"]["se"] == pytest.approx(0.0)
    assert c["gap"]["mass_d_err"]["mean"] == pytest.approx(1.5)
    assert c["gap"]["mass_d_err"]["se"] == pytest.approx(0.5)
    assert c["target_within_1_bin"] == {"friction": True, "mass": False}


def test_runs_of_different_seeds_or_counts_are_refused():
    with pytest.raises(SystemExit, match="pair by seed"):
        rpt.compare([_row(0, 8, 8)], [_row(1, 8, 8)])
    with pytest.raises(SystemExit, match="--exact has 2 runs and --estimated 1"):
        rpt.compare([_row(0, 8, 8), _row(1, 8, 8)], [_row(0, 8, 8)])


def _mat(seed, rp, rv=None, data_dir="data", settings=None):
    row = {"run": f"m{data_dir}{seed}", "seed": seed, "data_dir": data_dir, "epe": 2.0, "majority": 38.0,
           "settings": settings or {"test_pixels": 100}, "R_p": rp, "R_p_all": rp - 1,
           "sequences": {"train": 100, "test": 100}, "pixels": {"train_pixels": 1000, "test_pixels": 100,
                                                                "all_test_pixels": 1700}}
    return row if rv is None else dict(row, R_v=rv)


def test_the_materials_gap_is_in_points_and_judges_the_ten_point_target():
    exact = [_mat(0, 40.0, 35.0), _mat(1, 50.0, 36.0)]
    est = [_mat(0, 35.0, 30.0, "data/estimated"), _mat(1, 41.0, 36.0, "data/estimated")]
    c = rpt.compare_materials(exact, est)
    assert c["gap"]["R_p"]["mean"] == pytest.approx(-7.0) and c["gap"]["R_p"]["se"] == pytest.approx(2.0)
    assert c["gap"]["R_v"]["mean"] == pytest.approx(-2.5) and c["target_within_10_points"]
    est[1]["R_p"] = 20.0
    assert not rpt.compare_materials(exact, est)["target_within_10_points"]  # -17.5 points
    # a gap of exactly 10 points is within them, though 100 * 0.57 - 100 * 0.67 is -10.000000000000009
    edge = rpt.compare_materials([_mat(0, 100 * 0.67)], [_mat(0, 100 * 0.57, data_dir="data/estimated")])
    assert edge["gap"]["R_p"]["mean"] != -10.0 and edge["target_within_10_points"]
    del est[1]["R_v"]  # a materials_slide run has no R_v: the column is left out, not half-filled
    assert "R_v" not in rpt.compare_materials(exact, est)["gap"]


def test_materials_runs_of_other_settings_or_of_the_same_data_are_refused():
    with pytest.raises(SystemExit, match="other settings"):
        rpt.compare_materials([_mat(0, 40)], [_mat(0, 40, data_dir="e", settings={"test_pixels": 50})])
    with pytest.raises(SystemExit, match="both trained on data_dir=data"):
        rpt.compare_materials([_mat(0, 40)], [_mat(0, 40)])
    with pytest.raises(SystemExit, match="--materials-exact has 1 runs and --materials-estimated 0"):
        rpt.compare_materials([_mat(0, 40)], [])


def _record(path, seed, data_dir, rp, products=True):
    numbers = {"R_p": {"accuracy": rp, "accuracy_all_pixels": rp, "train_pixels": 1000, "test_pixels": 100,
                       "all_test_pixels": 1700},
               "R_v": {"accuracy": 0.36, "accuracy_all_pixels": 0.36}, "majority": 0.38,
               "sequences": {"train": 100, "test": 100}}
    m = {"run_name": path.stem, "config": {"train": {"seed": seed}, "data_dir": data_dir}, "val": {"epe": 2.5},
         "products": {"materials": {"key": {"experiment": "materials", "settings": {"test_pixels": 100}},
                                    "value": {"numbers": numbers}}} if products else {}}
    path.write_text(json.dumps({"folder": f"runs/{path.stem}", "metrics": m}))
    return path


def test_materials_records_make_the_table_rows_and_a_record_without_numbers_says_what_to_run(tmp_path):
    ex = [_record(tmp_path / f"e{s}.json", s, "data", 0.40 + s / 10) for s in (0, 1)]
    es = [_record(tmp_path / f"x{s}.json", s, "data/estimated", 0.38 + s / 10) for s in (0, 1)]
    assert rpt.main(["--materials-exact", *map(str, ex), "--materials-estimated", *map(str, es),
                     "--out", str(tmp_path / "t")]) == 0
    md = (tmp_path / "t.md").read_text()
    assert "| estimated | 1 | 2.50 | 48.0% | 48.0% | 36.0% |" in md
    assert "R_p -2.0 ± 0.0" in md and "Target (R_p accuracy within 10 points; 2 seed(s)): met." in md
    bare = _record(tmp_path / "bare.json", 0, "data", 0.4, products=False)
    with pytest.raises(SystemExit, match="scripts/materials_accuracy.py runs/bare"):
        rpt._material_row(bare)
    with pytest.raises(SystemExit, match="give the run's record"):
        rpt._material_row(tmp_path)


def test_materials_scores_on_other_data_sit_beside_the_runs_own_accuracy(tmp_path):
    ex = [_record(tmp_path / f"e{s}.json", s, "data", 0.40 + s / 10) for s in (0, 1)]
    es = [_record(tmp_path / f"x{s}.json", s, "data/estimated", 0.38 + s / 10) for s in (0, 1)]
    numbers = lambda rp: {"R_p": {"accuracy": rp, "accuracy_all_pixels": rp + 0.01}, "R_v": {"accuracy": 0.3},  # noqa: E731
                          "majority": 0.38}
    scores = tmp_path / "kinect.json"  # what materials_accuracy.py --data-dir --out writes: run e0 at 35%, e1 at 46%
    scores.write_text(json.dumps([{"folder": "runs/e0", "data_dir": "data/kinect", "numbers": numbers(0.35)},
                                  {"folder": "runs/e1", "data_dir": "data/kinect", "numbers": numbers(0.46)},
                                  {"folder": "runs/x0", "data_dir": "data/kinect", "numbers": numbers(0.28)},
                                  {"folder": "runs/other", "data_dir": "data/kinect", "numbers": numbers(0.5)}]))
    assert rpt.main(["--materials-exact", *map(str, ex), "--materials-estimated", *map(str, es),
                     "--materials-scores", str(scores), "--out", str(tmp_path / "t")]) == 0
    md = (tmp_path / "t.md").read_text()
    assert "| `runs/e0` | `data/kinect` | 35.0% | 36.0% | 30.0% | 40.0% | -5.0 |" in md
    assert "| `runs/e1` | `data/kinect` | 46.0% | 47.0% | 30.0% | 50.0% | -4.0 |" in md
    assert "| `runs/other` | `data/kinect` | 50.0% | 51.0% | 30.0% | - | - |" in md  # no own-data row to pair
    assert "(R_p, 2 run(s), ± SE): -4.5 ± 0.5 points." in md  # the exact-flow runs' mean gap
    assert "| `runs/x0` | `data/kinect` | 28.0% | 29.0% | 30.0% | 38.0% | -10.0 |" in md  # estimated: not in the mean
    assert len(json.loads((tmp_path / "t.json").read_text())["materials_scores"]) == 4
    (tmp_path / "bad.json").write_text(json.dumps({"folder": "x"}))
    with pytest.raises(SystemExit, match="expected the list that `scripts/materials_accuracy.py"):
        rpt._material_score_rows(tmp_path / "bad.json")
