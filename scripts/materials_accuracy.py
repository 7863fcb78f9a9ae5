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
    a = ap.parse_args(argv)
    from densephys.compose import compose
    from densephys.config import experiment_config_from
    from densephys.experiments import ExperimentError
    from densephys.experiments.materials import materials_of_folder
    from densephys.experiments.records import record_path, records_dir

    over = [f"experiment.{s}" for s in a.sets] + ([f"experiment.results_dir={a.results}"] if a.results else [])
    exp = compose("evaluate", ["experiment=materials", *over]).experiment
    experiment_config_from(exp)
    for folder in a.folders:
        t0 = time.perf_counter()
        try:
            r = materials_of_folder(folder, exp, threads=a.threads)
        except (FileNotFoundError, ExperimentError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        n = r.metrics["products"]["materials"]["value"]["numbers"]
        accs = ", ".join(f"{rep} {n[rep]['accuracy'] * 100:.1f}% ({n[rep]['accuracy_all_pixels'] * 100:.1f}% on "
                         f"{n[rep]['all_test_pixels']} px)" for rep in ("R_p", "R_v") if rep in n)
        print(f"{folder} (data {r.cfg.data_dir}): {accs}; majority class {n['majority'] * 100:.1f}%; record "
              f"{record_path(records_dir(exp, str(r.cfg.scale.name)), r.cfg)} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
