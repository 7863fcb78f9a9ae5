"""Issue 37's materials path end to end at smoke scale: env materials collected, exported and
imported (estimated flow), ``scripts/estflow_materials.sh`` trains and scores the exact- and the
estimated-flow run, ``scripts/real_path_training.py`` makes the table from their records."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


@pytest.mark.slow
def test_the_materials_estimated_flow_path_trains_scores_and_tabulates(tmp_path):
    from densephys.compose import compose
    from densephys.data.export import export_folder
    from densephys.data.importer import import_folder
    from densephys.data.splits import collect_splits

    data, est, results = tmp_path / "data", tmp_path / "estimated", tmp_path / "results"
    collect_splits(compose("config", ["env=materials", "scale=smoke", f"data_dir={data}", "workers=1"]), progress=False)
    for split in ("train", "test"):
        folder = export_folder(data / "materials-smoke" / split, tmp_path / "folders" / split)
        import_folder(folder, est / "materials-smoke" / split)
    env = dict(os.environ, DENSEPHYS_PYTHON=sys.executable, DENSEPHYS_SCALE="smoke", DENSEPHYS_DATA=str(data),
               DENSEPHYS_ESTIMATED=str(est), DENSEPHYS_RESULTS=str(results), DENSEPHYS_LOGS=str(tmp_path / "logs"),
               OMP_NUM_THREADS="1", WANDB_MODE="disabled")
    out = subprocess.run(["bash", "scripts/estflow_materials.sh", "0", "--", f"run_dir={tmp_path / 'runs'}",
                          "train.num_threads=1", "workers=1", "logger.mode=disabled"],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and "failed" not in out.stdout, out.stdout + out.stderr
    records = results / "smoke" / "runs" / "materials-smoke"
    exact, estimated = records / "densephysnet-e1-s0.json", records / "densephysnet-estflow-e1-s0.json"
    rec = json.loads(estimated.read_text())
    assert rec["folder"] == str(tmp_path / "runs" / "materials-smoke" / "densephysnet-estflow-e1-s0")
    assert rec["metrics"]["config"]["data_dir"] == str(est)
    numbers = rec["metrics"]["products"]["materials"]["value"]["numbers"]
    assert 0 <= numbers["R_p"]["accuracy"] <= 1 and "R_v" in numbers and numbers["sequences"] == {"train": 6, "test": 4}
    assert rec["metrics"]["products"]["materials"]["value"]["oracle"] is None  # imported: no exact motions
    table = subprocess.run([sys.executable, "scripts/real_path_training.py", "--materials-exact", str(exact),
                            "--materials-estimated", str(estimated), "--out", str(tmp_path / "table")],
                           cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert table.returncode == 0, table.stderr
    assert "Target (R_p accuracy within 10 points; 1 seed(s)): " in (tmp_path / "table.md").read_text()
    again = subprocess.run(["bash", "scripts/estflow_materials.sh", "0", "--", f"run_dir={tmp_path / 'runs'}"],
                           cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert again.stdout.count("is finished: not trained again") == 2, again.stdout + again.stderr
