"""A committed table re-makes from the committed run records, to the digit."""

import json
import shutil
from pathlib import Path

from densephys.experiments.runner import run_experiment

ROOT = Path(__file__).resolve().parents[2]


def test_the_ablation_table_re_makes_from_results_cpu_runs(tmp_path, monkeypatch):
    shutil.copytree(ROOT / "results" / "cpu" / "runs", tmp_path / "cpu" / "runs")
    monkeypatch.chdir(tmp_path)  # no run folder here: every run comes from its record
    result = run_experiment(["experiment=ablation", "experiment.train_missing=false",
                             f"experiment.results_dir={tmp_path}", f"run_dir={tmp_path / 'runs'}", "logger.mode=disabled"])
    committed = json.loads((ROOT / "results" / "cpu" / "ablation.json").read_text())
    assert result["missing"] == []
    assert result["tables"] == committed["tables"] and result["targets"] == committed["targets"]
