"""Keep finished runs' metrics (with their per-epoch probe curves) as run records in git:
``results/<scale>/runs/<run_name>.json``, the format of the evaluation suite's records.

    .venv/bin/python scripts/record_runs.py runs/slide_collide-cpu/densephysnet-*-e7-s*

A folder without ``metrics.json`` (a run still training) is skipped. Numbers an experiment kept in
an existing record of the same config (its ``products``, e.g. ``scripts/materials_accuracy.py``'s)
stay in it.
"""

import json
import sys
from pathlib import Path

from omegaconf import OmegaConf

from densephys.experiments import RunResult
from densephys.experiments.records import write_record


def main(folders: list[str]) -> None:
    for f in map(Path, folders):
        metrics_path = f / "metrics.json"
        if not metrics_path.exists():
            print(f"skipped {f}: not finished")
            continue
        m = json.loads(metrics_path.read_text())
        cfg = OmegaConf.create(m["config"])
        run = RunResult(env=m["env"], model=m["model"]["name"], seed=int(cfg.train.seed), folder=f, metrics=m, cfg=cfg,
                        seconds=0.0, reused=True)
        print(write_record(Path("results") / m["scale"] / "runs", run))  # the suite's own writer


if __name__ == "__main__":
    main(sys.argv[1:])
