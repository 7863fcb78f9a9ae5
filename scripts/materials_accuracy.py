"""Material classification accuracy (linear SVM on pixel features, plastic / wood / metal) of any
trained materials run folder, exact flow or estimated (``data_dir=data/estimated``), as the
materials experiment scores its own runs (``densephys.experiments.materials.material_numbers``,
on the datasets of the run's own config; run from the repository root, where its ``data_dir`` is):

    .venv/bin/python scripts/materials_accuracy.py runs/materials-cpu/densephysnet-estflow-e14-s0 [...]

Prints R_p (and, for env materials, R_v) accuracy on the experiment's ``test_pixels`` test pixels
and on every silhouette pixel of its test sequences, and keeps the numbers in the run's record,
``<results>/<scale>/runs/<run_name>.json`` (the experiment's records: it reuses them, and
``scripts/real_path_training.py --materials-exact / --materials-estimated`` tabulates them).
Numbers already in the record for today's settings are not computed again.

``--data-dir DIR --out FILE.json`` scores the runs on the datasets under another data_dir instead (e.g.
imported noisy sequences, ``data/kinect``: the SVM fit on that train split, scored on its test split) and
writes their numbers to FILE.json (a list, one entry per run), keeping nothing in the runs' records.

``--set key=value`` changes an experiment key (``conf/experiment/materials.yaml``), e.g.
``--set test_sequences=200``; ``--results`` the records' root (default: the experiment's, ``results``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", type=Path, help="trained materials run folders")
    ap.add_argument("--set", dest="sets", nargs="*", default=[], metavar="KEY=VALUE",
                    help="experiment keys (conf/experiment/materials.yaml)")
    ap.add_argument("--results", default=None, help="the run records' root (experiment.results_dir)")
    ap.add_argument("--threads", type=int, default=1, help="torch / BLAS threads (default 1)")
    ap.add_argument("--data-dir", default=None, help="score on the datasets under this data_dir instead")
    ap.add_argument("--out", type=Path, default=None, help="with --data-dir: the JSON file of the numbers")
    a = ap.parse_args(argv)
    if (a.data_dir is None) != (a.out is None):
        ap.error("--data-dir and --out go together")
    from densephys.compose import compose
    from densephys.config import experiment_config_from
    from densephys.experiments import ExperimentError
    from densephys.experiments.materials import materials_of_folder
    from densephys.experiments.records import record_path, records_dir

    over = [f"experiment.{s}" for s in a.sets] + ([f"experiment.results_dir={a.results}"] if a.results else [])
    exp = compose("evaluate", ["experiment=materials", *over]).experiment
    experiment_config_from(exp)
    if a.data_dir is not None:
        return _score_on(a, exp)
    for folder in a.folders:
        t0 = time.perf_counter()
        try:
            r = materials_of_folder(folder, exp, threads=a.threads)
        except (FileNotFoundError, ExperimentError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        n = r.metrics["products"]["materials"]["value"]["numbers"]
        print(f"{folder} (data {r.cfg.data_dir}): {_accuracies(n)}; majority class {n['majority'] * 100:.1f}%; record "
              f"{record_path(records_dir(exp, str(r.cfg.scale.name)), r.cfg)} ({time.perf_counter() - t0:.0f} s)")
    return 0


def _accuracies(n: dict) -> str:
    return ", ".join(f"{rep} {n[rep]['accuracy'] * 100:.1f}% ({n[rep]['accuracy_all_pixels'] * 100:.1f}% on "
                     f"{n[rep]['all_test_pixels']} px)" for rep in ("R_p", "R_v") if rep in n)


def _score_on(a, exp) -> int:
    """``--data-dir``: every folder scored on that data, the numbers written to ``--out``."""
    import json

    from densephys.experiments import ExperimentError
    from densephys.experiments.materials import materials_on_data

    rows = []
    for folder in a.folders:
        t0 = time.perf_counter()
        try:
            row = materials_on_data(folder, exp, a.data_dir, threads=a.threads)
        except (FileNotFoundError, ExperimentError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        rows.append(row)
        n = row["numbers"]
        print(f"{folder} on {a.data_dir}: {_accuracies(n)}; majority class {n['majority'] * 100:.1f}% "
              f"({time.perf_counter() - t0:.0f} s)")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(rows, indent=1))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
