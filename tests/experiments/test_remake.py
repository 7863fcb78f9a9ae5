"""A committed table re-makes from the committed run records, to the digit."""

import json
import shutil
from pathlib import Path

from densephys.experiments.runner import run_experiment

ROOT = Path(__file__).resolve().parents[2]
# The committed ablation table is of the previous cpu default (until 2026-12-23: the warp_mean memory
# without the push input): its slide + collide records are kept in results/cpu/before-2026-12-23 (the
# decoding experiment's records of the new default replaced them) and it re-makes with that model.
# Drop both once the ablation is re-run on today's default.
ABLATION_MODEL = ["model.memory=warp_mean", "model.push_input=false", "model.flow_head=bilinear", "model.evidence_by_kind=false"]
PREVIOUS_RECORDS = ROOT / "results" / "cpu" / "before-2026-12-23" / "runs"


def test_the_ablation_table_re_makes_from_results_cpu_runs(tmp_path, monkeypatch):
    shutil.copytree(ROOT / "results" / "cpu" / "runs", tmp_path / "cpu" / "runs")
    shutil.copytree(PREVIOUS_RECORDS, tmp_path / "cpu" / "runs", dirs_exist_ok=True)
    monkeypatch.chdir(tmp_path)  # no run folder here: every run comes from its record
    result = run_experiment(["experiment=ablation", "experiment.train_missing=false",
                             f"experiment.results_dir={tmp_path}", f"run_dir={tmp_path / 'runs'}", "logger.mode=disabled", *ABLATION_MODEL])
    committed = json.loads((ROOT / "results" / "cpu" / "ablation.json").read_text())
    assert result["missing"] == []
    assert result["tables"] == committed["tables"] and result["targets"] == committed["targets"]


def test_the_decoding_figure_floor_is_the_ideal_observers_random_curve(tmp_path):
    from densephys.experiments.decoding import ideal_observer_floor

    assert ideal_observer_floor(tmp_path) is None  # no exploration run: no floor
    rows = {"random": {"d_err_mean": [[9.5, 10.0], [6.0, 9.0], [4.0, 6.5]]}, "information": {"d_err_mean": [[0, 0]] * 3}}
    (tmp_path / "exploration.json").write_text(json.dumps({"trials": 20, "rows": rows}))
    # after 1 and 2 interactions (the decoding figure's steps 0 and 1), not the prior
    assert ideal_observer_floor(tmp_path) == {"friction": [6.0, 4.0], "mass": [9.0, 6.5], "objects": 20}
    # experiment=exploration's results nest the same table under "tables"
    (tmp_path / "exploration.json").write_text(json.dumps({"tables": {"trials": 20, "rows": rows}}))
    assert ideal_observer_floor(tmp_path) == {"friction": [6.0, 4.0], "mass": [9.0, 6.5], "objects": 20}


def test_the_decoding_table_re_makes_from_results_cpu_runs(tmp_path, monkeypatch):
    shutil.copytree(ROOT / "results" / "cpu" / "runs", tmp_path / "cpu" / "runs")
    shutil.copy(ROOT / "results" / "cpu" / "exploration.json", tmp_path / "cpu" / "exploration.json")
    monkeypatch.chdir(tmp_path)  # no run folder here: every run comes from its record
    result = run_experiment(["experiment=decoding", "experiment.train_missing=false",
                             f"experiment.results_dir={tmp_path}", f"run_dir={tmp_path / 'runs'}", "logger.mode=disabled"])
    committed = json.loads((ROOT / "results" / "cpu" / "decoding.json").read_text())
    assert result["missing"] == []
    assert result["tables"] == committed["tables"] and result["targets"] == committed["targets"]
