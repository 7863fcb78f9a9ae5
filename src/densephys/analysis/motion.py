"""Exact-motion features and the oracle probe (a library; the app is :mod:`densephys.oracle`).

Decodes, from collected train and test splits of an env, the
friction and mass bins of object 0 from *exact* motion features instead of a learned
representation: per sequence, the mean log displacement of the object's centroid in each kind
of interaction (slides at each of the 4 speeds, slow pushes, collisions; the missing kinds get
the training mean), with their squares and pairwise products. The *rich* feature set adds, per
kind, the mean displacement along and across the push (the slide direction, or +-x for a
collision) and the mean absolute yaw change; the *speed-blind* set pools the slides of every speed
into one kind (what the motions say without the push speed). Two decoders on each:

- the paper's 30-way linear classifier (:func:`densephys.analysis.probes.decode_properties`, D_err), fit on
  the same number of train-split sequences as the main job's probe (``probe.train_sequences``);
- gradient-boosted regression trees, scored as the mean absolute bin error of the rounded
  prediction (a non-linear reference).

A learned representation decoded linearly can hardly beat the first number, since these
features hold everything the motion of the object's centroid shows; the second shows how much
more a non-linear read-out of the same motions gets.

:func:`property_value` measures what the true properties are worth to a predictor of each
step's centroid displacement (boosted trees, without and with them).

It also reports the fraction of sequences the collector re-drew because an object left the
workspace (``keys.REDRAWS``), a check that the kept data is not censored.

On a dataset with material labels (``env=materials``) it also classifies the material of each
sequence from the same features (linear SVM and boosted trees): a reference for the pixel SVM
of the materials experiment.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch

from densephys import keys

__all__ = ["motion_features", "rich_motion_features", "oracle_probe", "property_value", "redrawn_fraction"]


def motion_features(td, by_speed: bool = True) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``[N, 6]`` mean log centroid displacement per interaction kind (NaN where absent), labels.
    With ``by_speed=False`` the slides of every speed are one kind (``[N, 3]``): the motions as seen
    by a reader that does not know how fast each push was."""
    p0 = td.get(keys.OBJECT_POSE)[:, :, 0, :2].numpy()
    p1 = td.get((keys.NEXT, keys.OBJECT_POSE))[:, :, 0, :2].numpy()
    disp = np.log(np.linalg.norm(p1 - p0, axis=-1) + 1e-4)
    kinds = _kinds(td, by_speed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # mean of an empty kind: NaN
        feats = np.stack([np.nanmean(np.where(k, disp, np.nan), 1) for k in kinds], 1)
    phys = td.get(keys.PHYSICS)
    labels = {"mass_bin": phys.get(keys.MASS_BIN)[:, 0, 0].numpy(),
              "friction_bin": phys.get(keys.FRICTION_BIN)[:, 0, 0].numpy()}
    if keys.MATERIAL in phys.keys():
        labels["material"] = phys.get(keys.MATERIAL)[:, 0, 0].numpy()
    return feats, labels


def _kinds(td, by_speed: bool = True) -> list[np.ndarray]:
    from densephys import actions as A

    typ = td.get(keys.ACTION_TYPE).numpy()
    speed = td.get(keys.ACTION_SPEED).numpy()
    slides = [(typ == A.SLIDE) & (speed == s) for s in range(A.NUM_SPEEDS)] if by_speed else [typ == A.SLIDE]
    return slides + [typ == A.SLOW_PUSH, typ == A.COLLIDE]


def _yaw(q: np.ndarray) -> np.ndarray:
    """Yaw (rad) of wxyz quaternions ``[..., 4]``."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def rich_motion_features(td) -> np.ndarray:
    """``[N, 18]``: per interaction kind (as :func:`motion_features`) the mean signed log of the
    displacement along the push, the mean displacement across it (m) and the mean absolute yaw
    change (rad); NaN where a kind is absent."""
    from densephys import actions as A

    pose0 = td.get(keys.OBJECT_POSE)[:, :, 0].double().numpy()
    pose1 = td.get((keys.NEXT, keys.OBJECT_POSE))[:, :, 0].double().numpy()
    d = pose1[..., :2] - pose0[..., :2]
    typ = td.get(keys.ACTION_TYPE).numpy()
    ang = A.direction_angle(td.get(keys.ACTION_DIRECTION)).double().numpy()
    side = td.get(keys.ACTION_SIDE).numpy()
    ang = np.where(typ == A.COLLIDE, np.where(side == 0, 0.0, np.pi), ang)  # side 0 pushes towards +x
    ux, uy = np.cos(ang), np.sin(ang)
    along = d[..., 0] * ux + d[..., 1] * uy
    across = -d[..., 0] * uy + d[..., 1] * ux
    turn = np.abs(np.angle(np.exp(1j * (_yaw(pose1[..., 3:]) - _yaw(pose0[..., 3:])))))
    per_step = [np.sign(along) * np.log1p(np.abs(along) / 1e-3), across, turn]
    cols = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for k in _kinds(td):
            cols += [np.nanmean(np.where(k, f, np.nan), 1) for f in per_step]
    return np.stack(cols, 1)


def _step_inputs(td) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per step (flattened ``[N * T]``): what a motion predictor sees without the properties
    (action type, direction as cos / sin, speed, side, start xy and yaw, and the footprint in
    pixels where the segmentation is given), the true friction and mass bins, the centroid
    displacement (m) and the interaction type."""
    from densephys import actions as A

    n, t = td.shape[:2]
    zeros = np.zeros((n, t), np.int64)
    get = lambda key: td.get(key).numpy() if key in td.keys(True) else zeros  # noqa: E731
    typ, direction, speed, side = (get(k) for k in (keys.ACTION_TYPE, keys.ACTION_DIRECTION,
                                                    keys.ACTION_SPEED, keys.ACTION_SIDE))
    ang = A.direction_angle(torch.as_tensor(direction)).numpy()
    pose0 = td.get(keys.OBJECT_POSE)[:, :, 0].double().numpy()
    pose1 = td.get((keys.NEXT, keys.OBJECT_POSE))[:, :, 0].double().numpy()
    cols = [typ, np.cos(ang), np.sin(ang), speed, side, pose0[..., 0], pose0[..., 1], _yaw(pose0[..., 3:])]
    if keys.SEGMENTATION in td.keys():
        cols.append((td.get(keys.SEGMENTATION) == 1).sum((-1, -2)).numpy())
    phys = td.get(keys.PHYSICS)
    props = np.stack([phys.get(keys.FRICTION_BIN)[:, :, 0].numpy(), phys.get(keys.MASS_BIN)[:, :, 0].numpy()], -1)
    flat = lambda x: x.reshape(n * t, *x.shape[2:])  # noqa: E731
    return (flat(np.stack(cols, -1).astype(np.float64)), flat(props).astype(np.float64),
            flat(pose1[..., :2] - pose0[..., :2]), flat(typ))


def property_value(train_td, test_td, num_train: int | None = 1000, known_shapes: bool = False,
                   folds: int = 4) -> dict[str, Any]:
    """What knowing the properties is worth to a predictor of each interaction's motion.

    Boosted trees predict every step's centroid displacement (x and y) from what a flow model
    sees without the properties (:func:`_step_inputs`: the action, the object's start pose and
    footprint), and again with the true friction and mass bins added; the test split's mean error
    of the predicted displacement, in mm, per interaction type and over all steps. The gap is how
    much of the motion the properties explain beyond the action and the object's look: the most a
    flow predictor's centroid error can fall by inferring them, hence how strongly a flow loss
    asks for them. Test shapes are novel, so the object's look enters only through its pose and
    footprint; a learned model sees its shape too, which can explain more of the rest. With
    ``known_shapes`` the shape id is a categorical input too, and the errors come from ``folds``-fold
    cross-validation over the train split's sequences (``test_td`` is not used).

    Returns:
        ``{"all": {...}, "<type name>": {...}}``, each ``{"without_mm", "with_mm",
        "mean_displacement_mm", "steps"}``, plus ``"num_train"`` (sequences).
    """
    from sklearn.ensemble import HistGradientBoostingRegressor
    from threadpoolctl import threadpool_limits

    from densephys import actions as A

    train_td = train_td if num_train is None else train_td[:num_train]
    xtr, ptr, dtr, ttr = _step_inputs(train_td)
    if known_shapes:  # cross-validation over the train split's sequences, the shape as a category
        n, t = train_td.shape[:2]
        shape = train_td.get(keys.PHYSICS).get(keys.SHAPE_ID)[:, :, 0].numpy().reshape(-1, 1).astype(np.float64)
        fold = np.repeat(np.random.default_rng(0).permutation(n) % folds, t)
        splits = [(fold != k, fold == k) for k in range(folds)]
        inputs = {"without": np.c_[shape, xtr], "with": np.c_[shape, xtr, ptr]}
        disp, typ, scored = dtr, ttr, np.ones(len(dtr), bool)
    else:  # fit on the train split, score on the test split
        xte, pte, dte, typ = _step_inputs(test_td)
        scored = np.r_[np.zeros(len(xtr), bool), np.ones(len(xte), bool)]
        splits = [(~scored, scored)]
        inputs = {"without": np.r_[xtr, xte], "with": np.r_[np.c_[xtr, ptr], np.c_[xte, pte]]}
        disp = np.r_[dtr, dte]
    err = {}
    with threadpool_limits(limits=1):
        for name, x in inputs.items():
            pred = np.zeros_like(disp)
            for fit, score in splits:
                for j in range(2):
                    gbr = HistGradientBoostingRegressor(max_iter=300, learning_rate=0.1, random_state=0,
                                                        categorical_features=[0] if known_shapes else None)
                    pred[score, j] = gbr.fit(x[fit], disp[fit, j]).predict(x[score])
            err[name] = np.linalg.norm(pred - disp, axis=1)[scored] * 1e3
    dte = disp[scored]
    size = np.linalg.norm(dte, axis=1) * 1e3
    out: dict[str, Any] = {"num_train": int(train_td.shape[0]), "known_shapes": bool(known_shapes)}
    for name, sel in [("all", np.ones_like(typ, bool))] + [(A.INTERACTIONS[k], typ == k) for k in np.unique(typ)]:
        out[name] = {"without_mm": float(err["without"][sel].mean()), "with_mm": float(err["with"][sel].mean()),
                     "mean_displacement_mm": float(size[sel].mean()), "steps": int(sel.sum())}
    return out


def redrawn_fraction(td) -> float | None:
    """Fraction of sequences that the collector re-drew at least once (None: not recorded)."""
    if keys.REDRAWS not in td.keys():
        return None
    return float((td.get(keys.REDRAWS)[:, 0] > 0).float().mean())


def _expand(f: np.ndarray, fill: np.ndarray) -> np.ndarray:
    f = np.where(np.isnan(f), fill, f)
    pairs = (f[:, :, None] * f[:, None, :]).reshape(len(f), -1)
    return np.concatenate([f, pairs], 1)


def oracle_probe(train_td, test_td, num_train: int | None = 1000, C: float = 1.0,
                 features: str = "centroid") -> dict[str, Any]:
    """See :func:`_oracle_probe`; runs with one BLAS / OpenMP thread. These fits are small, and a
    wider pool spin-waits when another process holds a core: measured on 2 cores beside a
    training run, the decoding experiment's oracle took 205 s with the default pool and 4 s with one
    thread."""
    import sklearn.ensemble  # noqa: F401  (load its OpenMP runtime first: threadpoolctl limits loaded libraries)
    import sklearn.linear_model  # noqa: F401
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return _oracle_probe(train_td, test_td, num_train=num_train, C=C, features=features)


def _oracle_probe(train_td, test_td, num_train: int | None = 1000, C: float = 1.0,
                  features: str = "centroid") -> dict[str, Any]:
    """D_err (linear 30-way) and mean absolute bin error (boosted trees) from exact motions.

    ``features``: ``centroid`` (:func:`motion_features`), ``rich`` (those and
    :func:`rich_motion_features`) or ``speed_blind`` (the centroid features with the slides of all
    speeds pooled: what the motions say to a reader that does not know the push speed, as
    DensePhysNet's encoder does not).
    """
    from sklearn.ensemble import HistGradientBoostingRegressor

    from densephys.analysis.probes import decode_properties

    if features not in ("centroid", "rich", "speed_blind"):
        raise ValueError(f"features must be 'centroid', 'rich' or 'speed_blind', got {features!r}")
    train_td = train_td if num_train is None else train_td[:num_train]
    by_speed = features != "speed_blind"
    ftr, ytr = motion_features(train_td, by_speed)
    fte, yte = motion_features(test_td, by_speed)
    if features == "rich":
        ftr = np.concatenate([ftr, rich_motion_features(train_td)], 1)
        fte = np.concatenate([fte, rich_motion_features(test_td)], 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        fill = np.nanmean(ftr, 0)
    fill = np.where(np.isnan(fill), 0.0, fill)  # a kind absent from the whole env
    xtr, xte = _expand(ftr, fill), _expand(fte, fill)
    lin = decode_properties(xtr, ytr["mass_bin"], ytr["friction_bin"], xte, yte["mass_bin"], yte["friction_bin"],
                            C=C, max_iter=5000)
    out: dict[str, Any] = {"num_train": len(xtr), "num_test": len(xte), "random": lin["random"], "middle": lin["middle"],
                           "features": features}
    for prop in ("friction", "mass"):
        y1, y2 = ytr[f"{prop}_bin"], yte[f"{prop}_bin"]
        gbr = HistGradientBoostingRegressor(max_iter=200, learning_rate=0.05, random_state=0).fit(xtr, y1)
        pred = np.clip(np.round(gbr.predict(xte)), 0, 29)
        out[prop] = {"linear_d_err": lin[prop]["d_err"], "trees_abs_bin_error": float(np.abs(pred - y2).mean())}
    if "material" in ytr and (ytr["material"] >= 0).all() and (yte["material"] >= 0).all():
        out["material"] = _material_oracle(xtr, ytr["material"], xte, yte["material"], C=C)
    return out


def _material_oracle(xtr, ytr, xte, yte, C: float = 1.0) -> dict[str, float]:
    """Accuracy of a linear SVM (standardised features) and of boosted trees on the material label."""
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import LinearSVC

    svm = make_pipeline(StandardScaler(), LinearSVC(C=C, max_iter=20000)).fit(xtr, ytr)
    trees = HistGradientBoostingClassifier(max_iter=200, learning_rate=0.05, random_state=0).fit(xtr, ytr)
    return {"linear_svm_accuracy": float((svm.predict(xte) == yte).mean()),
            "trees_accuracy": float((trees.predict(xte) == yte).mean()),
            "chance": float(np.bincount(yte).max() / len(yte))}
