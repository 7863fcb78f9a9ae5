"""The paper's evaluation suite: ``python -m densephys.evaluate experiment=<name> [overrides]``.

Experiments (``conf/experiment/<name>.yaml`` plus a module of :mod:`densephys.experiments`):

- ``decoding`` (paper 4.2, Table 1 and the D_err-per-step figure): DensePhysNet, the forward,
  inverse and Push-Net-style baselines, all trained by :mod:`densephys.train` on the same
  single-object slide + collide data; 30-way linear decoders of friction and mass on features
  of each model's representation at the last step (R_v of DensePhysNet is the no-interaction
  baseline), and after each step 0..T-1.
- ``ablation`` (Table 2): DensePhysNet trained and probed per interaction set.
- ``materials`` (4.1, Fig. 4): a linear SVM on per-pixel features inside OpenCV silhouettes
  (background subtraction of the depth), plastic / wood / metal; t-SNE figures.
- ``planning`` (4.3): slide an unknown object to a target with one planned slide after 0, 3 and 7
  exploration steps; each trained model's planner (:mod:`densephys.policies.planners`) beside
  simulated true-physics and prior-mean references; common and uncommon objects.
- ``objects`` (4.4): DensePhysNet trained on 2-object scenes, D_err per object with 2, 3, 4.
- ``novel_task`` (4.4): decoded friction and mass choose the mass and speed of a cube launched at
  the object, in SAPIEN; scored with the true properties.
- ``exploration`` (beyond the paper): random against information-seeking interactions, read by a
  Bayesian ideal observer and by R_p's decoders (D_err per step), and the novel task after them.

One command runs a whole experiment: every ``(run, seed)`` of the experiment is a run of the
main job in its own run folder (the default ``run_name``: ``<env>-<scale>/<model>-e<epochs>-s<seed>``),
so finished runs are reused (also those of the main job and of other experiments), interrupted
ones resume from their checkpoints, and the datasets of an env are collected once. Rerunning a
finished experiment only redoes the tables.

Overrides: those whose key starts with ``experiment`` configure the experiment
(``experiment.seeds=[0]``, ``experiment.results_dir=out``, ``experiment.train_missing=false``: tabulate
the finished runs only, training nothing; ``experiment.jobs=2``: train the missing runs two at a
time, each in its own process with half the cores, logging to ``<run folder>/train.log``); every
other one (``scale=paper``, ``train.epochs=5``, ``workers=1``, ``logger.mode=disabled``,
``data_dir=...``, ``run_dir=...``) is passed to every run, after the experiment's own
``run_overrides`` for that scale. ``env=``, ``model=`` and ``train.seed=`` are set by the experiment.

Outputs in ``<results_dir>/<scale>/``: ``<experiment>.md`` (tables in the paper's layout, our
mean +- standard deviation over seeds beside the paper's numbers, and a check of the issue's
targets), ``<experiment>.json`` (every per-seed number), PNG figures; the same tables and
figures in an offline wandb run in ``<run_dir>/experiments/<experiment>-<scale>/``.
The runner is :func:`densephys.experiments.runner.run_experiment`.
"""

from __future__ import annotations

import sys

from densephys.experiments import ExperimentError
from densephys.experiments.runner import run_experiment, split_overrides
from densephys.experiments.tables import mean_std

__all__ = ["ExperimentError", "split_overrides", "run_experiment", "main", "mean_std"]


def main(argv: list[str] | None = None) -> int:
    """``python -m densephys.evaluate experiment=<name> [overrides]``."""
    args = list(sys.argv[1:] if argv is None else argv)
    from densephys.overrides import check_overrides, describe

    if (code := check_overrides(args, __doc__)) is not None:
        return code
    try:
        run_experiment(args)
    except Exception as e:  # noqa: BLE001 - a one-line reason for config errors; a traceback otherwise
        from hydra.errors import HydraException

        from densephys.data import DatasetDamagedError, DatasetMismatchError
        from densephys.training.folders import ConfigError

        if isinstance(e, (ConfigError, HydraException, ExperimentError, DatasetMismatchError, DatasetDamagedError)):
            print(f"error: {describe(e)}", file=sys.stderr)
            return 2
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
