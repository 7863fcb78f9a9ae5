"""How much do a dataset's motions say about mass and friction? A probe on ground truth.

``python -m densephys.oracle env=slide_collide [scale=cpu] [data_dir=data]`` reads the collected
train and test splits of an env (collect them first, e.g. with the main job) and prints what
:mod:`densephys.analysis.motion` computes from them (its docstring says how):

- the friction and mass bins of object 0 decoded from *exact* motion features instead of a
  learned representation, by the paper's linear classifier (D_err) and by boosted trees, on the
  basic and the rich feature sets, and on the basic set with the slides of every speed pooled
  (speed-blind: what the motions say to a reader that does not know the push speed)
  (:func:`densephys.analysis.motion.oracle_probe`);
- what the properties are worth to a predictor of the motions
  (:func:`densephys.analysis.motion.property_value`): the error of each step's predicted centroid
  displacement from the action and the object's start pose and footprint, without and with the
  true friction and mass. The gap is what a flow loss can gain by inferring them;
- the fraction of sequences the collector re-drew because an object left the workspace
  (:func:`densephys.analysis.motion.redrawn_fraction`), a check that the kept data is not censored;
- on a dataset with material labels (``env=materials``), the material of each sequence
  classified from the same features: a reference for the materials experiment's pixel SVM.
"""

from __future__ import annotations

import sys

from densephys.analysis.motion import oracle_probe, property_value, redrawn_fraction

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    from densephys.data import load_dataset
    from densephys.data.splits import dataset_path

    args = list(sys.argv[1:] if argv is None else argv)
    from densephys.compose import compose
    from densephys.overrides import check_overrides, describe

    if (code := check_overrides(args, __doc__)) is not None:
        return code
    from hydra.errors import HydraException

    try:
        cfg = compose("config", args)
    except HydraException as e:  # a typo in an override: one line naming it, no traceback
        print(f"error: {describe(e)}", file=sys.stderr)
        return 2
    paths = {s: dataset_path(cfg, s) for s in ("train", "test")}
    for s, p in paths.items():
        if not (p / "densephys_dataset.json").exists():
            print(f"error: no {s} dataset at {p}; collect it first (python -m densephys.collect "
                  f"{' '.join(args)})", file=sys.stderr)
            return 2
    train_td, test_td = load_dataset(paths["train"]), load_dataset(paths["test"])
    for features in ("centroid", "rich", "speed_blind"):
        res = oracle_probe(train_td, test_td, num_train=cfg.probe.train_sequences, features=features)
        print(f"oracle on exact {features} motion features, {cfg.env.name}-{cfg.scale.name} "
              f"(fit on {res['num_train']} train-split sequences, scored on {res['num_test']} test-split ones):")
        for prop in ("friction", "mass"):
            r = res[prop]
            print(f"  {prop}: linear 30-way D_err {r['linear_d_err']:.2f}; boosted trees mean |bin error| "
                  f"{r['trees_abs_bin_error']:.2f}")
    print(f"  (random D_err {res['random']:.2f}, predict-the-middle {res['middle']:.2f})")
    for known in (False, True):
        value = property_value(train_td, test_td, num_train=cfg.probe.train_sequences, known_shapes=known)
        where = (f"{value['num_train']} train sequences, 4-fold cross-validated, the shape known" if known else
                 f"fit on {value['num_train']} train sequences' steps, scored on the test split's novel shapes")
        print(f"what the properties are worth to a motion predictor (boosted trees; {where}; mean error of each "
              f"step's predicted centroid displacement, without -> with the true friction and mass):")
        for kind, r in value.items():
            if isinstance(r, dict):
                print(f"  {kind}: {r['without_mm']:.1f} -> {r['with_mm']:.1f} mm of {r['mean_displacement_mm']:.1f} "
                      f"mm moved ({r['steps']} steps)")
    fr = {s: redrawn_fraction(td) for s, td in (("train", train_td), ("test", test_td))}
    if None in fr.values():
        print("  re-drawn sequences: not recorded in this dataset")
    else:
        print(f"  re-drawn sequences (an object left the workspace): train {100 * fr['train']:.1f}%, "
              f"test {100 * fr['test']:.1f}%")
    if "material" in res:
        r = res["material"]
        print(f"  material: linear SVM accuracy {100 * r['linear_svm_accuracy']:.1f}%, boosted trees "
              f"{100 * r['trees_accuracy']:.1f}% (majority class {100 * r['chance']:.1f}%)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
