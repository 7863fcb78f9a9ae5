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

from densephys.io import write_json


def main(folders: list[str]) -> None:
    for f in map(Path, folders):
        metrics_path = f / "metrics.json"
        if not metrics_path.exists():
            print(f"skipped {f}: not finished")
            continue
        m = json.loads(metrics_path.read_text())
        out = Path("results") / m["scale"] / "runs" / f"{m['run_name']}.json"
        if out.exists():
            old = json.loads(out.read_text()).get("metrics", {})
            if old.get("products") and old.get("config") == m.get("config"):
                m["products"] = {**old["products"], **(m.get("products") or {})}
        write_json(out, {"folder": str(f), "metrics": m}, indent=1)
        print(out)


if __name__ == "__main__":
    main(sys.argv[1:])
