"""The probe's 30-way decoders at several regularisation strengths, on one trained run.

    .venv/bin/python scripts/probe_c_sweep.py runs/slide_collide-cpu/densephysnet-e7-s0 [--C 1e-3 1e-2 0.1 1 10] [--cv 5] [--trees]

Extracts the run's representations (the probe's protocol: fit on the first ``probe.train_sequences``
train-split sequences, scored on the test split, last step) once, then prints D_err of the
friction and mass decoders for every ``C`` (``probe.C``, the inverse L2 strength of the
logistic regressions), beside the ridge read-out of the last step, that of the features averaged over
all steps (the probe's memory check) and predict-the-middle. ``--cv K`` also prints the D_err of
each ``C`` by K-fold cross-validation on the train split and the test D_err of the ``C`` it picks
(a choice made without the test split); ``--trees`` the mean |bin error| of boosted trees on the
same features (is there more than a linear read-out finds?); ``--steps-mean`` the D_err of every
``C`` on the features averaged over all steps too; ``--by-kind`` the ridge read-out at every step,
its test error split by the kind of interaction just seen, and of the features averaged over the
steps after each kind (where does the property enter R_p?); ``--halves`` R_p's D_err fit on half / all the train features and scored on
each half of the test split (the probe's own noise); ``--memory-mean`` (a ``warp_mean``
DensePhysNet) D_err per C on the memory's running mean of R_p after the last step (``A_T``, read
in the last frame's bounding box, as R_p is), on ``[R_p, A_T]``, and on the same mean warped by
the true flow in place of the predicted one; ``--motion-length`` how precisely R_v and R_p code how far
the object moved in the interaction before each frame (a ridge regression from the features at step
t >= 1 to the exact length of interaction t-1's centroid motion, in pixels of the view, its test MAE
overall, after slides and after collisions: one friction bin moves a fast slide by ~0.2 px). The run's metrics are
not touched. The extracted features are cached in ``<run>/probe_features.npz``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from densephys.analysis.probes import PropertyDecoder, d_err_middle, ridge_bin_error, ridge_bin_errors
from densephys.data.sequences import load_sequences
from densephys.data.splits import dataset_path
from densephys.training.folders import load_trained_model
from densephys.training.validation import extract_representations

KEEP = ("R_p", "R_v", "mass_bin", "friction_bin")


def features(run: Path, cfg, threads: int) -> tuple[dict, dict]:
    cache = run / "probe_features.npz"
    if cache.exists():
        z = np.load(cache)
        split = {s: {k[len(s) + 1:]: z[k] for k in z.files if k.startswith(s + "/")} for s in ("train", "test")}
        return split["train"], split["test"]
    torch.set_num_threads(threads)
    model = load_trained_model(run)
    n_fit = cfg.probe.train_sequences
    out = {}
    for split, n in (("train", n_fit), ("test", cfg.probe.test_sequences)):
        data = load_sequences(dataset_path(cfg, split), n)
        reps = extract_representations(model, data, batch_size=int(cfg.train.eval_batch_size), pool=int(cfg.probe.pool),
                                       progress=True, desc=f"{split} split")
        out[split] = {k: np.asarray(v) for k, v in reps.items() if k in KEEP}
    np.savez(cache, **{f"{s}/{k}": v for s, d in out.items() for k, v in d.items()})
    return out["train"], out["test"]


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="a finished run folder (with checkpoint.pt and metrics.json)")
    ap.add_argument("--C", type=float, nargs="+", default=[1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0, 100.0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--cv", type=int, default=0, help="K-fold cross-validation of C on the train split (0: off)")
    ap.add_argument("--trees", action="store_true", help="also boosted trees on the last step and the steps averaged")
    ap.add_argument("--steps-mean", action="store_true", help="also D_err per C on the features averaged over all steps")
    ap.add_argument("--by-kind", action="store_true",
                    help="also the ridge read-out per step, split by the kind of interaction just seen")
    ap.add_argument("--halves", action="store_true",
                    help="also R_p's D_err (C=1) fit on the first half / all of the train features, on each half of the "
                         "test split, with its SE over the test objects (how much the probe itself moves a number)")
    ap.add_argument("--memory-mean", action="store_true",
                    help="also D_err per C on the memory's running mean of R_p after the last step (memory=warp_mean)")
    ap.add_argument("--motion-length", action="store_true",
                    help="also how precisely R_v and R_p code the length of the last interaction's motion (px)")
    args = ap.parse_args(argv)
    for name in ("checkpoint.pt", "metrics.json"):
        if not (args.run / name).exists():
            raise SystemExit(f"{args.run} has no {name}: give a finished run folder")
    if any(c <= 0 for c in args.C):
        raise SystemExit(f"--C must be positive, got {args.C}")
    if args.cv == 1 or args.cv < 0:
        raise SystemExit(f"--cv must be 0 (off) or at least 2 folds, got {args.cv}")
    cfg = OmegaConf.create(json.loads((args.run / "metrics.json").read_text())["config"])
    if cfg.probe.train_split != "train":
        raise SystemExit(f"{args.run} was probed with probe.train_split={cfg.probe.train_split!r}; this sweep "
                         "follows the train-split protocol only (probe.train_split=train)")
    train, test = features(args.run, cfg, args.threads)
    print(f"{args.run}: fit on {len(train['R_p'])} train-split sequences, scored on {len(test['R_p'])} test-split "
          "sequences, last step; D_err per C")
    table: dict = {}
    print("| representation | property | " + " | ".join(f"C={c:g}" for c in args.C) + " | ridge | ridge, steps averaged | middle |")
    print("|---|---|" + "---|" * (len(args.C) + 3))
    for rep in ("R_p", "R_v"):
        if rep not in train:
            continue
        xtr, xte = train[rep][:, -1], test[rep][:, -1]
        for prop in ("friction", "mass"):
            ytr, yte = train[f"{prop}_bin"], test[f"{prop}_bin"]
            errs = [PropertyDecoder(C=c, max_iter=int(cfg.probe.max_iter)).fit(xtr, ytr).score_d_err(xte, yte) for c in args.C]
            table[(rep, prop)] = dict(zip(args.C, errs))
            print(f"| {rep} | {prop} | " + " | ".join(f"{e:.2f}" for e in errs)
                  + f" | {ridge_bin_error(xtr, ytr, xte, yte):.2f}"
                  + f" | {ridge_bin_error(train[rep].mean(1), ytr, test[rep].mean(1), yte):.2f} | {d_err_middle(yte):.2f} |",
                  flush=True)
            if args.steps_mean:
                mtr, mte = train[rep].mean(1), test[rep].mean(1)
                merrs = [PropertyDecoder(C=c, max_iter=int(cfg.probe.max_iter)).fit(mtr, ytr).score_d_err(mte, yte)
                         for c in args.C]
                table[(rep, prop, "steps_mean")] = dict(zip(args.C, merrs))
                print(f"|   | {prop}, steps averaged | " + " | ".join(f"{e:.2f}" for e in merrs) + " | | | |", flush=True)
            if args.cv:
                cv = [cross_validated_d_err(xtr, ytr, c, args.cv, int(cfg.probe.max_iter)) for c in args.C]
                best = int(np.argmin(cv))
                print(f"|   | {prop}, {args.cv}-fold CV on train | " + " | ".join(f"{e:.2f}" for e in cv)
                      + f" | picks C={args.C[best]:g}: test D_err {errs[best]:.2f} | | |", flush=True)
            if args.trees:
                t_last = trees_bin_error(xtr, ytr, xte, yte)
                t_mean = trees_bin_error(train[rep].mean(1), ytr, test[rep].mean(1), yte)
                print(f"|   | {prop}, boosted trees | last step {t_last:.2f}, steps averaged {t_mean:.2f} |", flush=True)
    if args.by_kind:
        by_kind(train, test, interaction_types(cfg, len(train["R_p"]), len(test["R_p"])))
    if args.halves:
        table.update(halves_table(train, test, int(cfg.probe.max_iter)))
    if args.memory_mean:
        table.update(memory_mean_table(args.run, cfg, train, test, args.C, args.threads))
    if args.motion_length:
        table.update(motion_length_table(cfg, train, test))
    return table


def motion_lengths(cfg, split: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``([n, T] length of each interaction's centroid motion of object 0 in pixels of the view, [n, T] its
    interaction type)`` of the first ``n`` sequences of ``split``."""
    from tensordict import TensorDict

    from densephys import keys
    from densephys.data.splits import task_config

    td = TensorDict.load_memmap(dataset_path(cfg, split))[:n]
    p0 = td.get(keys.OBJECT_POSE)[:, :, 0, :2].numpy()
    p1 = td.get((keys.NEXT, keys.OBJECT_POSE))[:, :, 0, :2].numpy()
    task = task_config(cfg, split)
    pixel = 2 * task.view_half / task.resolution  # metres per pixel of the view
    return np.linalg.norm(p1 - p0, axis=-1) / pixel, td.get(keys.ACTION_TYPE).numpy()


def motion_length_table(cfg, train: dict, test: dict) -> dict:
    """Test MAE (px) of a ridge regression (penalty by leave-one-out) from each representation at step
    t >= 1 to the length of interaction t-1's motion, fit on every such step of the train features."""
    from sklearn.linear_model import RidgeCV

    from densephys.actions import COLLIDE, SLIDE

    (ltr, _), (lte, kte) = (motion_lengths(cfg, s, len(d["R_p"])) for s, d in (("train", train), ("test", test)))
    ytr, yte, kind = ltr[:, :-1].reshape(-1), lte[:, :-1].reshape(-1), kte[:, :-1].reshape(-1)
    print(f"\nHow far the object moved before each frame, read linearly from the features at that step: test MAE (px); "
          f"the motions are {yte.mean():.2f} px long on average (sd {yte.std():.2f})")
    print("| representation | MAE | after slides | after collisions |\n|---|---|---|---|")
    out = {}
    for rep in ("R_v", "R_p"):
        if rep not in train:
            continue
        xtr = train[rep][:, 1:].reshape(len(ytr), -1)
        xte = test[rep][:, 1:].reshape(len(yte), -1)
        err = np.abs(RidgeCV(alphas=np.logspace(-2, 4, 13)).fit(xtr, ytr).predict(xte) - yte)
        out[(rep, "motion_length")] = {"mae": float(err.mean()), **{  # nan where no test step follows that kind
            name: float(err[kind == k].mean()) if (kind == k).any() else float("nan")
            for name, k in (("slide", SLIDE), ("collide", COLLIDE))}}
        r = out[(rep, "motion_length")]
        print(f"| {rep} | {r['mae']:.3f} | {r['slide']:.3f} | {r['collide']:.3f} |", flush=True)
    return out


def halves_table(train: dict, test: dict, max_iter: int) -> dict:
    """R_p's last-step D_err at C = 1 with decoders fit on the first half and on all of the train
    features, scored on the first half, the second half and all of the test split, with the standard
    error of the mean over the test objects: the per-epoch curve probe is the first cell (fit on
    ``probe.curve_train_sequences``, scored on the first ``train.val_sequences`` test sequences)
    when those are half the final probe's, and the final probe the last."""
    n_tr, n_te = len(train["R_p"]), len(test["R_p"])
    xtr, xte = train["R_p"][:, -1], test["R_p"][:, -1]
    parts = {"first half": slice(0, n_te // 2), "second half": slice(n_te // 2, n_te), "all": slice(0, n_te)}
    out = {}
    print(f"| R_p, C=1 | fit on | " + " | ".join(f"test {k}" for k in parts) + " |\n|---|---|---|---|---|")
    for prop in ("friction", "mass"):
        ytr, yte = train[f"{prop}_bin"], test[f"{prop}_bin"]
        for n_fit in (n_tr // 2, n_tr):
            probs = PropertyDecoder(C=1.0, max_iter=max_iter).fit(xtr[:n_fit], ytr[:n_fit]).predict_proba(xte)
            per = (probs * np.abs(np.arange(probs.shape[1])[None] - yte[:, None])).sum(1)  # D_err per object
            cells = {k: (float(per[sl].mean()), float(per[sl].std(ddof=1) / np.sqrt(len(per[sl])))) for k, sl in parts.items()}
            out[("R_p", prop, "halves", n_fit)] = cells
            print(f"| {prop} | {n_fit} train sequences | "
                  + " | ".join(f"{m:.2f} ± {se:.2f}" for m, se in cells.values()) + " |", flush=True)
    return out


def memory_mean_features(model, data, pool: int, batch_size: int) -> dict[str, np.ndarray]:
    """``{"A_T", "A_T_true_flow": [N, D]}``: bounding-box features (slot 0, last frame) of the
    running mean of R_p over all of a sequence's steps, as a ``memory="warp_mean"`` DensePhysNet
    keeps it (``A_T``, see :meth:`DensePhysNet.running_mean`), and of the same mean of the model's
    R_p warped from step to step by the true flow (average-pooled to the feature grid) in place of
    the model's predicted one (a diagnostic: what would a memory that follows the objects exactly
    keep?)."""
    import torch.nn.functional as F

    from densephys import keys
    from densephys.analysis.probes import bbox_features
    from densephys.data.sequences import iterate_batches
    from densephys.models.densephysnet import forward_splat

    if getattr(getattr(model, "config", None), "memory", None) != "warp_mean" or data.steps < 2:
        raise SystemExit("--memory-mean needs a DensePhysNet with model.memory=warp_mean and sequences of >= 2 steps")
    was_training = model.training
    model.eval()
    out: dict[str, list[np.ndarray]] = {"A_T": [], "A_T_true_flow": []}
    try:
        with torch.no_grad():
            for idx in iterate_batches(len(data), batch_size, shuffle=False):
                td = data.model_input(idx, torch.device("cpu"))
                with model.set_recurrent_mode(True):
                    td = model(td)
                r_p = td.get(keys.R_P).float()
                # the state the last step read: the one the step before it wrote
                memory = td.get((keys.NEXT, keys.MODEL_STATE))[:, -2, :model.memory_channels].float()
                means = {"A_T": model.running_mean(memory, r_p[:, -1])[0]}
                d = data.flow.shape[-1] // r_p.shape[-1]
                flow = F.avg_pool2d(data.flow[idx].flatten(0, 1).float(), d).unflatten(0, r_p.shape[:2]) / d
                mean = r_p[:, 0]
                for t in range(1, r_p.shape[1]):
                    mean = forward_splat(mean, flow[:, t - 1])
                    mean = mean + (r_p[:, t] - mean) / (t + 1)
                means["A_T_true_flow"] = mean
                for name, m in means.items():
                    out[name].append(bbox_features(m, data.segmentation[idx][:, -1], slot=0, pool=pool, on_empty="full"))
    finally:
        model.train(was_training)
    return {name: np.concatenate(chunks) for name, chunks in out.items()}


def memory_mean_table(run: Path, cfg, train: dict, test: dict, cs: list[float], threads: int) -> dict:
    """D_err per C of ``A_T`` and of ``[R_p, A_T]`` (last step); ``A_T`` cached in ``<run>/memory_mean_features.npz``."""
    cache = run / "memory_mean_features.npz"
    names = ("A_T", "A_T_true_flow")
    z = dict(np.load(cache)) if cache.exists() else {}
    if not all(f"{split}/{name}" in z for split in ("train", "test") for name in names):
        torch.set_num_threads(threads)
        model = load_trained_model(run)
        for split, n in (("train", len(train["R_p"])), ("test", len(test["R_p"]))):
            feats = memory_mean_features(model, load_sequences(dataset_path(cfg, split), n), int(cfg.probe.pool),
                                         int(cfg.train.eval_batch_size))
            z.update({f"{split}/{name}": feats[name] for name in names})
        np.savez(cache, **z)
    reps = {"A_T": (z["train/A_T"], z["test/A_T"]),
            "[R_p, A_T]": (np.concatenate([train["R_p"][:, -1], z["train/A_T"]], 1),
                           np.concatenate([test["R_p"][:, -1], z["test/A_T"]], 1)),
            "A_T, warped by the true flow": (z["train/A_T_true_flow"], z["test/A_T_true_flow"])}
    table = {}
    print("\nThe memory's running mean of R_p after the last step (A_T), last frame's bounding box; D_err per C")
    print("| features | property | " + " | ".join(f"C={c:g}" for c in cs) + " | ridge |")
    print("|---|---|" + "---|" * (len(cs) + 1))
    for name, (xtr, xte) in reps.items():
        for prop in ("friction", "mass"):
            ytr, yte = train[f"{prop}_bin"], test[f"{prop}_bin"]
            errs = [PropertyDecoder(C=c, max_iter=int(cfg.probe.max_iter)).fit(xtr, ytr).score_d_err(xte, yte) for c in cs]
            table[(name, prop)] = dict(zip(cs, errs))
            print(f"| {name} | {prop} | " + " | ".join(f"{e:.2f}" for e in errs)
                  + f" | {ridge_bin_error(xtr, ytr, xte, yte):.2f} |", flush=True)
    return table


def interaction_types(cfg, n_train: int, n_test: int) -> dict[str, np.ndarray]:
    """``{split: [N, T]}`` interaction type of each step (densephys.actions: 0 slide, 1 collide, 2 slow push)."""
    from tensordict import TensorDict

    from densephys import keys

    return {split: TensorDict.load_memmap(dataset_path(cfg, split)).get(keys.ACTION_TYPE)[:n].numpy()
            for split, n in (("train", n_train), ("test", n_test))}


def by_kind(train: dict, test: dict, types: dict[str, np.ndarray]) -> dict:
    """Ridge read-out of R_p at each step (fit on all train sequences at that step), its test error
    split by the kind of interaction the step follows; then of R_p averaged over the steps that
    follow each kind. Prints the figures and returns ``{prop: {"per_step": [T], "after": {kind:
    [T - 1]} (nan where no test sequence had that kind there), "mean_after": {kind: float}}}``."""
    from densephys.actions import INTERACTIONS

    steps = train["R_p"].shape[1]
    kinds = [int(k) for k in np.unique(types["test"][:, :-1])]
    out: dict = {}
    for prop in ("friction", "mass"):
        ytr, yte = train[f"{prop}_bin"], test[f"{prop}_bin"]
        res = out[prop] = {"per_step": [], "after": {INTERACTIONS[k]: [] for k in kinds}, "mean_after": {}}
        print(f"\nR_p {prop}, ridge |bin error| per step (predict-the-middle {d_err_middle(yte):.2f} D_err), "
              "and split by the interaction the step follows")
        for t in range(steps):
            err = ridge_bin_errors(train["R_p"][:, t], ytr, test["R_p"][:, t], yte)
            res["per_step"].append(float(err.mean()))
            split = []
            for k in kinds if t > 0 else []:
                sel = types["test"][:, t - 1] == k
                res["after"][INTERACTIONS[k]].append(float(err[sel].mean()) if sel.any() else float("nan"))
                split.append(f"after {INTERACTIONS[k]} {res['after'][INTERACTIONS[k]][-1]:.2f}")
            print(f"  step {t}: {err.mean():.2f}" + (f" ({', '.join(split)})" if split else ""))
        for k in kinds:
            def mean_after(d, tp):
                w = (tp[:, :-1] == k).astype(np.float32)[..., None]
                return (d["R_p"][:, 1:] * w).sum(1) / np.maximum(w.sum(1), 1.0)
            e = ridge_bin_error(mean_after(train, types["train"]), ytr, mean_after(test, types["test"]), yte)
            res["mean_after"][INTERACTIONS[k]] = e
            print(f"  averaged over the steps after a {INTERACTIONS[k]}: {e:.2f}")
    return out


def cross_validated_d_err(x: np.ndarray, y: np.ndarray, C: float, folds: int, max_iter: int) -> float:
    """Mean D_err over ``folds`` shuffled folds of the train split (seed 0)."""
    from sklearn.model_selection import KFold

    return float(np.mean([PropertyDecoder(C=C, max_iter=max_iter).fit(x[a], y[a]).score_d_err(x[b], y[b])
                          for a, b in KFold(folds, shuffle=True, random_state=0).split(x)]))


def trees_bin_error(xtr: np.ndarray, ytr: np.ndarray, xte: np.ndarray, yte: np.ndarray) -> float:
    """Mean |bin error| of boosted regression trees (as the exact-motion oracle's), rounded and clipped."""
    from sklearn.ensemble import HistGradientBoostingRegressor

    g = HistGradientBoostingRegressor(max_iter=200, learning_rate=0.05, random_state=0).fit(xtr, ytr)
    return float(np.abs(np.clip(np.round(g.predict(xte)), 0, 29) - yte).mean())


if __name__ == "__main__":
    main()
