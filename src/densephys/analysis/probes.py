"""Linear probes on learned representations (docs/design.md, "The paper's numbers").

Two probes from the paper:

- **Material classification**: a linear SVM (:class:`MaterialClassifier`) on per-pixel
  features of ``R_p`` sampled inside object silhouettes (:func:`pixel_features`).
- **Property decoding**: ``K``-way (30-way) linear classifiers (:class:`PropertyDecoder`) on
  bounding-box features of ``R_p`` (:func:`bbox_features`), one for the mass bin and one for
  the friction bin, scored with the expected bin distance
  ``D_err = sum_i p_i |i - y|`` (:func:`d_err`); see :func:`decode_properties`.

Baselines for ``D_err`` (``K = 30``):

- :func:`d_err_random`: uniform probabilities over the ``K`` bins with uniformly distributed
  labels, ``(K**2 - 1) / (3 K)`` = 9.989 for ``K = 30`` (the paper's "random ~10").
- :func:`d_err_middle`: all probability on the middle of the bin range.  For even ``K`` the
  mass is split 0.5 / 0.5 over the two middle classes ``K/2 - 1`` and ``K/2``; for odd ``K`` it
  is all on class ``(K - 1) / 2``.  For integer labels both equal ``|(K - 1) / 2 - y|``, so with
  uniform labels over ``0..29`` the baseline is exactly 7.5 (the paper's value).

Conventions:

- Segmentation maps follow :mod:`densephys.keys`: 0 background, ``k`` for object slot ``k - 1``.
- :func:`bbox_features` raises a ``ValueError`` naming the sample index when the requested
  object has no pixel in a sample's segmentation (``on_empty="raise"``, the default); with
  ``on_empty="full"`` it falls back to pooling the whole feature map.
- :func:`pixel_features` skips samples whose silhouette is empty at the representation's
  resolution (they contribute no rows; ``sample_index`` says which sample each row came from).
- Accuracies are fractions in ``[0, 1]``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import LinearSVC

from densephys import keys

__all__ = [
    "d_err",
    "d_err_random",
    "d_err_middle",
    "bbox_features",
    "pixel_features",
    "PropertyDecoder",
    "MaterialClassifier",
    "decode_properties",
    "REP_NAMES",
    "probe_properties",
]

_ROW_SUM_ATOL = 1e-4


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------


def _to_numpy(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def _check_num_classes(num_classes: Any, name: str = "num_classes") -> int:
    if isinstance(num_classes, bool) or not isinstance(num_classes, (int, np.integer)):
        raise ValueError(f"{name} must be a positive int, got {num_classes!r}")
    if num_classes < 1:
        raise ValueError(f"{name} must be a positive int, got {num_classes}")
    return int(num_classes)


def _check_solver(C: Any, max_iter: Any) -> tuple[float, int]:
    """A linear model's regularisation ``C`` (positive) and ``max_iter`` (positive int)."""
    if isinstance(C, bool) or not (isinstance(C, (int, float, np.floating)) and C > 0):
        raise ValueError(f"C must be a positive number, got {C!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be a positive int, got {max_iter!r}")
    return float(C), int(max_iter)


def _check_labels(labels: Any, name: str, num_classes: int | None = None) -> np.ndarray:
    """1-D integer labels (integral floats accepted), optionally in ``[0, num_classes)``."""
    arr = _to_numpy(labels)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D [N], got shape {tuple(arr.shape)}")
    if arr.dtype == bool or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise ValueError(f"{name} must hold integer class indices, got dtype {arr.dtype}")
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            bad = arr[~(np.isfinite(arr) & (arr == np.round(arr)))][:5]
            raise ValueError(f"{name} must hold integer class indices, got values {bad.tolist()}")
    arr = arr.astype(np.int64)
    if num_classes is not None and arr.size:
        lo, hi = int(arr.min()), int(arr.max())
        if lo < 0 or hi >= num_classes:
            raise ValueError(
                f"{name} must lie in [0, {num_classes - 1}] (num_classes={num_classes}), "
                f"got values in [{lo}, {hi}]"
            )
    return arr


def _check_features(x: Any, name: str) -> np.ndarray:
    arr = _to_numpy(x)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be 2-D [N, D], got shape {tuple(arr.shape)}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} must have at least one row, got shape {tuple(arr.shape)}")
    arr = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return arr


def _check_same_length(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str) -> None:
    if a.shape[0] != b.shape[0]:
        raise ValueError(
            f"{name_a} and {name_b} must have the same length, got {a.shape[0]} and {b.shape[0]}"
        )


def _check_rep(rep: Any, name: str = "rep") -> torch.Tensor:
    if not isinstance(rep, torch.Tensor):
        rep = torch.as_tensor(np.asarray(rep))
    if rep.ndim != 4:
        raise ValueError(f"{name} must be 4-D [N, C, H, W], got shape {tuple(rep.shape)}")
    if rep.shape[0] == 0 or rep.shape[2] == 0 or rep.shape[3] == 0:
        raise ValueError(f"{name} must be non-empty [N, C, H, W], got shape {tuple(rep.shape)}")
    return rep


def _as_generator(rng: Any) -> np.random.Generator:
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    if isinstance(rng, np.random.Generator):
        return rng
    raise ValueError(f"rng must be None, an int seed or a numpy Generator, got {type(rng).__name__}")


# --------------------------------------------------------------------------------------------
# D_err and its baselines
# --------------------------------------------------------------------------------------------


def d_err(probs: np.ndarray, labels: np.ndarray) -> float:
    """Mean over samples of ``sum_i probs[n, i] * |i - labels[n]|``.

    ``probs`` is ``[N, K]`` with non-negative rows summing to 1 (within 1e-4); ``labels`` is
    ``[N]`` integer class indices in ``[0, K)``.
    """
    p = _to_numpy(probs)
    if p.ndim != 2:
        raise ValueError(f"probs must be 2-D [N, K], got shape {tuple(p.shape)}")
    n, k = p.shape
    if n == 0 or k == 0:
        raise ValueError(f"probs must be non-empty [N, K], got shape {tuple(p.shape)}")
    p = p.astype(np.float64, copy=False)
    if not np.all(np.isfinite(p)):
        raise ValueError("probs contains non-finite values (NaN or inf)")
    if p.min() < -_ROW_SUM_ATOL:
        raise ValueError(f"probs must be non-negative, got minimum {p.min():.6g}")
    sums = p.sum(axis=1)
    bad = np.flatnonzero(np.abs(sums - 1.0) > _ROW_SUM_ATOL)
    if bad.size:
        raise ValueError(
            f"probs rows must sum to 1 (atol {_ROW_SUM_ATOL}); row {int(bad[0])} sums to "
            f"{sums[bad[0]]:.6g} ({bad.size} bad row(s))"
        )
    y = _check_labels(labels, "labels", num_classes=k)
    _check_same_length(p, y, "probs", "labels")
    dist = np.abs(np.arange(k)[None, :] - y[:, None])
    return float((p * dist).sum(axis=1).mean())


def d_err_random(num_classes: int = 30, labels: np.ndarray | None = None) -> float:
    """``D_err`` of uniform probabilities ``1/K`` over the ``K`` bins.

    With ``labels=None`` the labels are taken as uniform over ``0..K-1`` (the expected value):
    ``(K**2 - 1) / (3 K)``, 9.989 for ``K = 30``.  With ``labels`` given, it is the exact value
    on those labels.
    """
    k = _check_num_classes(num_classes)
    if labels is None:
        return (k * k - 1) / (3.0 * k)
    return d_err(np.full((len(_to_numpy(labels)), k), 1.0 / k), labels)


def d_err_middle(labels: np.ndarray | None = None, num_classes: int = 30) -> float:
    """``D_err`` of predicting the middle of the bin range for every sample.

    Probability 0.5 on each of the two middle classes ``K/2 - 1`` and ``K/2`` when ``K`` is
    even, 1 on class ``(K - 1)/2`` when ``K`` is odd; for integer labels this equals
    ``mean |(K - 1)/2 - y|``.  ``labels=None`` means labels uniform over ``0..K-1``, which gives
    exactly 7.5 for ``K = 30``.
    """
    k = _check_num_classes(num_classes)
    y = np.arange(k) if labels is None else _check_labels(labels, "labels", num_classes=k)
    if y.size == 0:
        raise ValueError("labels must be non-empty, got shape (0,)")
    probs = np.zeros((y.size, k))
    if k % 2 == 0:
        probs[:, k // 2 - 1] = 0.5
        probs[:, k // 2] = 0.5
    else:
        probs[:, (k - 1) // 2] = 1.0
    return d_err(probs, y)


# --------------------------------------------------------------------------------------------
# features
# --------------------------------------------------------------------------------------------


def bbox_features(
    rep: torch.Tensor,
    segmentation: torch.Tensor,
    slot: int | torch.Tensor,
    pool: int = 4,
    on_empty: str = "raise",
) -> np.ndarray:
    """Bounding-box features of one object per sample: ``[N, C * pool * pool]`` float32.

    For sample ``n`` the box is the tight bounding box of ``segmentation[n] == slot[n] + 1``
    (keys convention: value ``k`` is object slot ``k - 1``).  Box coordinates are rescaled from
    the segmentation's ``[H_s, W_s]`` to ``rep``'s ``[H, W]`` (rows ``[r0, r1]`` map to
    ``[floor(r0 * H / H_s), ceil((r1 + 1) * H / H_s))``, at least one cell), ``rep[n]`` is
    cropped to it, adaptive-average-pooled to ``pool x pool`` and flattened channel-major
    (same order as ``tensor.flatten(1)``).

    ``on_empty``: ``"raise"`` (default) raises a ``ValueError`` naming the sample index when the
    object has no pixel; ``"full"`` pools the whole map for that sample instead.
    """
    rep = _check_rep(rep)
    n, c, h, w = rep.shape
    seg = _check_segmentation(segmentation, n)
    hs, ws = int(seg.shape[1]), int(seg.shape[2])
    if isinstance(pool, bool) or not isinstance(pool, (int, np.integer)) or pool < 1:
        raise ValueError(f"pool must be a positive int, got {pool!r}")
    if on_empty not in ("raise", "full"):
        raise ValueError(f"on_empty must be 'raise' or 'full', got {on_empty!r}")
    slots = _check_slots(slot, n)

    seg_cpu = seg.detach().cpu()
    rep_f = rep.detach().float()
    out = []
    for i in range(n):
        ys, xs = torch.nonzero(seg_cpu[i] == int(slots[i]) + 1, as_tuple=True)
        if ys.numel() == 0:
            if on_empty == "raise":
                raise ValueError(
                    f"segmentation has no pixel of slot {int(slots[i])} (value "
                    f"{int(slots[i]) + 1}) in sample {i}"
                )
            crop = rep_f[i]
        else:
            crop = _box_crop(rep_f[i], ys, xs, hs, ws)
        pooled = F.adaptive_avg_pool2d(crop.unsqueeze(0), (pool, pool))
        out.append(pooled.flatten(1))
    return torch.cat(out, 0).cpu().numpy().astype(np.float32)


def _check_segmentation(segmentation, n: int) -> torch.Tensor:
    """``segmentation`` as a tensor, checked: ``[N, H_s, W_s]`` with ``N = n``, non-empty."""
    seg = segmentation if isinstance(segmentation, torch.Tensor) else torch.as_tensor(
        np.asarray(segmentation)
    )
    if seg.ndim != 3:
        raise ValueError(f"segmentation must be 3-D [N, H_s, W_s], got shape {tuple(seg.shape)}")
    if seg.shape[0] != n:
        raise ValueError(
            f"segmentation must have the same batch size as rep ({n}), got shape "
            f"{tuple(seg.shape)}"
        )
    if int(seg.shape[1]) == 0 or int(seg.shape[2]) == 0:
        raise ValueError(f"segmentation must be non-empty, got shape {tuple(seg.shape)}")
    return seg


def _check_slots(slot: int | torch.Tensor, n: int) -> np.ndarray:
    """``[n]`` int slots of :func:`bbox_features`' ``slot`` (one int for all, or one per sample)."""
    if isinstance(slot, torch.Tensor) or isinstance(slot, np.ndarray):
        slots = _to_numpy(slot)
        if slots.ndim == 0:
            slots = np.full(n, int(slots))
        else:
            slots = _check_labels(slots, "slot")
            if slots.shape[0] != n:
                raise ValueError(f"slot must have length N={n}, got shape {tuple(slots.shape)}")
    elif isinstance(slot, (int, np.integer)) and not isinstance(slot, bool):
        slots = np.full(n, int(slot))
    else:
        raise ValueError(f"slot must be an int or an int tensor [N], got {type(slot).__name__}")
    if slots.size and slots.min() < 0:
        raise ValueError(f"slot must be >= 0, got {int(slots.min())}")
    return slots


def _box_crop(rep: torch.Tensor, ys: torch.Tensor, xs: torch.Tensor, hs: int, ws: int) -> torch.Tensor:
    """``rep`` ``[C, H, W]`` cropped to the bounding box of the pixels ``(ys, xs)`` of an
    ``[H_s, W_s]`` segmentation, rescaled to ``[H, W]`` (see :func:`bbox_features`)."""
    h, w = rep.shape[1], rep.shape[2]
    r0, r1 = int(ys.min()), int(ys.max())
    c0, c1 = int(xs.min()), int(xs.max())
    y0 = min(math.floor(r0 * h / hs), h - 1)
    y1 = max(min(math.ceil((r1 + 1) * h / hs), h), y0 + 1)
    x0 = min(math.floor(c0 * w / ws), w - 1)
    x1 = max(min(math.ceil((c1 + 1) * w / ws), w), x0 + 1)
    return rep[:, y0:y1, x0:x1]


def mask_to_rep_resolution(masks: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Nearest (cell-centre) resampling of ``[N, H_s, W_s]`` bool masks to ``[N, h, w]``."""
    hs, ws = masks.shape[1], masks.shape[2]
    if (hs, ws) == (h, w):
        return masks
    rows = ((torch.arange(h, dtype=torch.float64) + 0.5) * hs / h).floor().long().clamp_(0, hs - 1)
    cols = ((torch.arange(w, dtype=torch.float64) + 0.5) * ws / w).floor().long().clamp_(0, ws - 1)
    return masks[:, rows][:, :, cols]


def pixel_features(
    rep: torch.Tensor,
    masks: torch.Tensor,
    num_pixels_per_sample: int | None = None,
    total: int | None = None,
    rng: np.random.Generator | int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel features sampled inside silhouettes.

    ``masks`` ``[N, H_s, W_s]`` bool (segmentation resolution) is resampled to ``rep``'s
    ``[H, W]`` by nearest neighbour (each rep cell takes the mask value at its centre).  Give
    exactly one of

    - ``num_pixels_per_sample``: up to that many distinct pixels per sample, without
      replacement (all of them if the silhouette is smaller);
    - ``total``: that many distinct pixels drawn uniformly from the pooled silhouette pixels of
      all samples (``ValueError`` if fewer exist).

    Samples with an empty (resampled) silhouette contribute nothing.  Returns ``features``
    ``[M, C]`` float32 and ``sample_index`` ``[M]`` int64 (the sample each row came from; use
    it to gather labels).
    """
    rep = _check_rep(rep)
    n, c, h, w = rep.shape
    m = _check_pixel_args(masks, n, num_pixels_per_sample, total)
    gen = _as_generator(rng)

    small = mask_to_rep_resolution(m.detach().cpu(), h, w).reshape(n, h * w).numpy()
    flat_rep = rep.detach().float().cpu().reshape(n, c, h * w)
    if num_pixels_per_sample is not None:
        sample_index, pixel_index = _pick_per_sample(small, int(num_pixels_per_sample), gen)
    else:
        sample_index, pixel_index = _pick_total(small, total, gen, h, w)
    feats = flat_rep[torch.from_numpy(sample_index), :, torch.from_numpy(pixel_index)]
    return feats.numpy().astype(np.float32).reshape(-1, c), sample_index


def _check_pixel_args(masks, n: int, num_pixels_per_sample: int | None, total: int | None) -> torch.Tensor:
    """:func:`pixel_features`' masks as a bool tensor ``[n, H_s, W_s]``, and its counts, checked."""
    m = masks if isinstance(masks, torch.Tensor) else torch.as_tensor(np.asarray(masks))
    if m.ndim != 3:
        raise ValueError(f"masks must be 3-D [N, H_s, W_s], got shape {tuple(m.shape)}")
    if m.shape[0] != n:
        raise ValueError(
            f"masks must have the same batch size as rep ({n}), got shape {tuple(m.shape)}"
        )
    if m.dtype != torch.bool:
        raise ValueError(f"masks must be a bool tensor, got dtype {m.dtype}")
    if (num_pixels_per_sample is None) == (total is None):
        raise ValueError(
            "give exactly one of num_pixels_per_sample and total, got "
            f"num_pixels_per_sample={num_pixels_per_sample!r}, total={total!r}"
        )
    for name, val in (("num_pixels_per_sample", num_pixels_per_sample), ("total", total)):
        if val is not None and (
            isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1
        ):
            raise ValueError(f"{name} must be a positive int, got {val!r}")
    return m


def _pick_per_sample(small: np.ndarray, per_sample: int, gen: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``(sample index, pixel index)`` of up to ``per_sample`` distinct silhouette pixels of each
    sample of ``small`` ``[N, h * w]`` (bool, in sample order, pixels sorted)."""
    idx_s, idx_p = [], []
    for i in range(small.shape[0]):
        cand = np.flatnonzero(small[i])
        if cand.size == 0:
            continue
        k = min(per_sample, cand.size)
        pick = np.sort(gen.choice(cand, size=k, replace=False))
        idx_s.append(np.full(k, i, dtype=np.int64))
        idx_p.append(pick.astype(np.int64))
    sample_index = np.concatenate(idx_s) if idx_s else np.zeros(0, np.int64)
    pixel_index = np.concatenate(idx_p) if idx_p else np.zeros(0, np.int64)
    return sample_index, pixel_index


def _pick_total(small: np.ndarray, total: int, gen: np.random.Generator, h: int,
                w: int) -> tuple[np.ndarray, np.ndarray]:
    """``(sample index, pixel index)`` of ``total`` distinct pixels drawn from all the silhouette
    pixels of ``small`` ``[N, h * w]`` (bool) together."""
    all_s, all_p = np.nonzero(small)
    if all_s.size < total:
        raise ValueError(
            f"total={total} exceeds the {all_s.size} silhouette pixels available at rep "
            f"resolution {h}x{w}"
        )
    pick = np.sort(gen.choice(all_s.size, size=int(total), replace=False))
    return all_s[pick].astype(np.int64), all_p[pick].astype(np.int64)


# --------------------------------------------------------------------------------------------
# probes
# --------------------------------------------------------------------------------------------


class PropertyDecoder:
    """``K``-way linear classifier of a discretised property (mass or friction bin).

    StandardScaler + multinomial LogisticRegression (lbfgs).  ``predict_proba`` always returns
    ``K`` columns in class order ``0..K-1``; classes absent from the training set get
    probability 0.  If the training set holds a single class, that class gets probability 1.
    """

    def __init__(self, num_classes: int = 30, C: float = 1.0, max_iter: int = 2000):
        self.num_classes = _check_num_classes(num_classes)
        self.C, self.max_iter = _check_solver(C, max_iter)
        self._model = None
        self._classes: np.ndarray | None = None
        self._num_features: int | None = None

    def fit(self, X: np.ndarray, y: np.ndarray) -> "PropertyDecoder":
        X = _check_features(X, "X")
        y = _check_labels(y, "y", num_classes=self.num_classes)
        _check_same_length(X, y, "X", "y")
        self._num_features = X.shape[1]
        self._classes = np.unique(y)
        if self._classes.size == 1:
            self._model = None
        else:
            self._model = make_pipeline(
                StandardScaler(), LogisticRegression(C=self.C, max_iter=self.max_iter)
            )
            self._model.fit(X, y)
            self._classes = np.asarray(self._model.classes_, dtype=np.int64)
        return self

    def _check_fitted_input(self, X: np.ndarray) -> np.ndarray:
        if self._classes is None:
            raise ValueError("PropertyDecoder is not fitted; call fit(X, y) first")
        X = _check_features(X, "X")
        if X.shape[1] != self._num_features:
            raise ValueError(
                f"X must have {self._num_features} features (as in fit), got shape {tuple(X.shape)}"
            )
        return X

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """``[N, K]`` probabilities over bins ``0..K-1`` (zeros for classes unseen in fit)."""
        X = self._check_fitted_input(X)
        out = np.zeros((X.shape[0], self.num_classes))
        if self._model is None:
            out[:, self._classes[0]] = 1.0
        else:
            out[:, self._classes] = self._model.predict_proba(X)
        return out

    def predict(self, X: np.ndarray) -> np.ndarray:
        return self.predict_proba(X).argmax(axis=1)

    def score_d_err(self, X: np.ndarray, y: np.ndarray) -> float:
        return d_err(self.predict_proba(X), _check_labels(y, "y", num_classes=self.num_classes))

    def accuracy(self, X: np.ndarray, y: np.ndarray) -> float:
        y = _check_labels(y, "y", num_classes=self.num_classes)
        pred = self.predict(X)
        _check_same_length(pred, y, "X", "y")
        return float((pred == y).mean())

    def evaluate(self, X: np.ndarray, y: np.ndarray) -> dict[str, float]:
        """``{"d_err": ..., "accuracy": ...}`` on ``(X, y)``."""
        y = _check_labels(y, "y", num_classes=self.num_classes)
        probs = self.predict_proba(X)
        _check_same_length(probs, y, "X", "y")
        return {"d_err": d_err(probs, y), "accuracy": float((probs.argmax(1) == y).mean())}


class MaterialClassifier:
    """Linear SVM (StandardScaler + LinearSVC) on pixel features; labels are material ids."""

    def __init__(self, C: float = 1.0, max_iter: int = 10000):
        self.C, self.max_iter = _check_solver(C, max_iter)
        self._model = None
        self._single: int | None = None
        self._num_features: int | None = None

    def fit(self, X: np.ndarray, y: np.ndarray) -> "MaterialClassifier":
        X = _check_features(X, "X")
        y = _check_labels(y, "y")
        _check_same_length(X, y, "X", "y")
        self._num_features = X.shape[1]
        classes = np.unique(y)
        if classes.size == 1:
            self._model, self._single = None, int(classes[0])
        else:
            self._single = None
            self._model = make_pipeline(
                StandardScaler(), LinearSVC(C=self.C, max_iter=self.max_iter)
            )
            self._model.fit(X, y)
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        if self._model is None and self._single is None:
            raise ValueError("MaterialClassifier is not fitted; call fit(X, y) first")
        X = _check_features(X, "X")
        if X.shape[1] != self._num_features:
            raise ValueError(
                f"X must have {self._num_features} features (as in fit), got shape {tuple(X.shape)}"
            )
        if self._model is None:
            return np.full(X.shape[0], self._single, dtype=np.int64)
        return np.asarray(self._model.predict(X), dtype=np.int64)

    def accuracy(self, X: np.ndarray, y: np.ndarray) -> float:
        """Fraction of correctly classified rows, in ``[0, 1]``."""
        y = _check_labels(y, "y")
        pred = self.predict(X)
        _check_same_length(pred, y, "X", "y")
        return float((pred == y).mean())


# --------------------------------------------------------------------------------------------
# the property-decoding experiment
# --------------------------------------------------------------------------------------------


def decode_properties(
    train_feats: np.ndarray,
    train_mass_bins: np.ndarray,
    train_friction_bins: np.ndarray,
    test_feats: np.ndarray,
    test_mass_bins: np.ndarray,
    test_friction_bins: np.ndarray,
    num_bins: int = 30,
    C: float = 1.0,
    max_iter: int = 2000,
) -> dict[str, Any]:
    """Fit one :class:`PropertyDecoder` per property and score it on the test set.

    Returns ``{"friction": {"d_err", "accuracy", "middle"}, "mass": {...}, "random": float,
    "middle": float}``: top-level ``"random"`` / ``"middle"`` are the label-free baselines
    (:func:`d_err_random` and :func:`d_err_middle` with uniform labels: 9.989 and 7.5 for 30
    bins); each property's ``"middle"`` is the predict-the-middle baseline on its actual test
    labels.
    """
    k = _check_num_classes(num_bins, "num_bins")
    xtr = _check_features(train_feats, "train_feats")
    xte = _check_features(test_feats, "test_feats")
    if xtr.shape[1] != xte.shape[1]:
        raise ValueError(
            f"train_feats and test_feats must have the same feature dimension, got "
            f"{xtr.shape[1]} and {xte.shape[1]}"
        )
    out: dict[str, Any] = {}
    for prop, ytr_raw, yte_raw in (
        ("friction", train_friction_bins, test_friction_bins),
        ("mass", train_mass_bins, test_mass_bins),
    ):
        ytr = _check_labels(ytr_raw, f"train_{prop}_bins", num_classes=k)
        yte = _check_labels(yte_raw, f"test_{prop}_bins", num_classes=k)
        _check_same_length(xtr, ytr, "train_feats", f"train_{prop}_bins")
        _check_same_length(xte, yte, "test_feats", f"test_{prop}_bins")
        dec = PropertyDecoder(num_classes=k, C=C, max_iter=max_iter).fit(xtr, ytr)
        res = dec.evaluate(xte, yte)
        res["middle"] = d_err_middle(yte, k)
        out[prop] = res
    out["random"] = d_err_random(k)
    out["middle"] = d_err_middle(None, k)
    return out


def fit_property_decoders(
    X: np.ndarray, labels: dict[str, np.ndarray], C: float = 1.0, workers: int = 1
) -> dict[str, PropertyDecoder]:
    """One :class:`PropertyDecoder` per entry of ``labels`` (``{property: bins}``), all on the
    features ``X``, fitted ``workers`` at a time on one BLAS thread each (as in
    :func:`probe_properties`: on 2 cores one fit on one thread is ~4x faster than on two)."""
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be a positive int, got {workers!r}")
    X = _check_features(X, "X")
    jobs = {prop: (PropertyDecoder(C=C).fit, X, y) for prop, y in labels.items()}
    return _run_fits(jobs, min(int(workers), max(len(jobs), 1)))


def ridge_bin_error(train_feats, train_bins, test_feats, test_bins, num_bins: int = 30) -> float:
    """The mean of :func:`ridge_bin_errors`."""
    return float(ridge_bin_errors(train_feats, train_bins, test_feats, test_bins, num_bins).mean())


def ridge_bin_errors(train_feats, train_bins, test_feats, test_bins, num_bins: int = 30) -> np.ndarray:
    """Absolute bin error ``[N_test]`` of a ridge regression of the bin index (standardised features, the
    penalty chosen by leave-one-out over 1..1e5, predictions rounded and clipped to the bins).

    A check beside D_err, not the paper's metric: the 30-way classifier spreads its probability
    (and its guesses) when the features carry little, and D_err weighs every bin's distance by
    its probability, so it sits near random (~10) even where a
    read-out of the same features does better than predict-the-middle (7.5 for uniform bins);
    this regression falls to predict-the-middle's error when the features carry nothing, and
    below it as soon as they carry some of the property.
    """
    from sklearn.linear_model import RidgeCV
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    k = _check_num_classes(num_bins, "num_bins")
    xtr, xte = _check_features(train_feats, "train_feats"), _check_features(test_feats, "test_feats")
    ytr = _check_labels(train_bins, "train_bins", num_classes=k)
    yte = _check_labels(test_bins, "test_bins", num_classes=k)
    _check_same_length(xtr, ytr, "train_feats", "train_bins")
    _check_same_length(xte, yte, "test_feats", "test_bins")
    model = make_pipeline(StandardScaler(), RidgeCV(alphas=np.logspace(0, 5, 11))).fit(xtr, ytr)
    pred = np.clip(np.round(model.predict(xte)), 0, k - 1)
    return np.abs(pred - yte)


# ----------------------------------------------------------------------------- the main job's probe

REP_NAMES = keys.REPRESENTATIONS
"""The representations a probe decodes, by their names in the probe results (``R_m``: the memory's
own state, written by DensePhysNet, ``keys.R_M``)."""


def probe_properties(
    train_reps: dict[str, Any],
    test_reps: dict[str, Any],
    num_bins: int = 30,
    C: float = 1.0,
    max_iter: int = 2000,
    per_step: bool = True,
    per_step_reps: tuple[str, ...] = ("R_p", "R_v"),
    workers: int = 1,
) -> dict[str, Any]:
    """30-way linear decoders of the friction and mass bins on representation features.

    Every representation present in both ``train_reps`` and ``test_reps`` is decoded: ``R_p``
    is required, ``R_v`` optional (a model without it, e.g. Push-Net, has none).

    Args:
        train_reps / test_reps: outputs of
            :func:`densephys.training.validation.extract_representations` (the decoders are fit
            on ``train_reps`` and scored on ``test_reps``).
        num_bins, C, max_iter: see :func:`densephys.analysis.probes.decode_properties`.
        per_step: also decode at every step ``0..T-1`` (one decoder per step).
        per_step_reps: which representations to decode per step (those not present are skipped).
        workers: decoders fitted at once, in threads. Every fit runs with one BLAS / OpenMP thread
            whatever ``workers`` is: measured on 2 cores (1000 x 512 features, 30 bins), one
            logistic fit took 0.6 s on one BLAS thread and 2.4-2.7 s on two, and 18 fits took 8.6 s
            one after the other and 5.1 s with ``workers=2``. The results do not depend on
            ``workers`` (each fit is the same single-threaded computation).

    Returns:
        ``{"last_step": {"R_p": {"friction": {"d_err", "accuracy", "middle", "ridge_abs_bin_error"
        (:func:`ridge_bin_error`), "ridge_steps_mean_abs_bin_error" (the same read-out of the
        features averaged over all steps: below the last step's where the steps carry the property
        but the memory does not gather it into the last one), "steps_mean_d_err" (the 30-way
        decoders' D_err on those averaged features)}, "mass": {...}},
        "R_v": {...} (if present)}, "per_step": {"R_p": {"friction": [T], "mass": [T]}, ...},
        "per_step_ridge": the same for the ridge read-out's mean |bin error|,
        "random": 9.989, "middle": 7.5, "num_train": int, "num_test": int}`` (no ``per_step*``
        keys' entries without ``per_step``).
    """
    present = _probed_reps(train_reps, test_reps, workers)
    steps = train_reps["R_p"].shape[1]
    step_reps = [r for r in per_step_reps if r in present] if per_step else []
    # every fit is independent: list them, run them (in threads), then assemble the results
    jobs = _probe_jobs(train_reps, test_reps, present, step_reps, steps, num_bins, C, max_iter)
    out = _probe_results(_run_fits(jobs, workers), present, step_reps, steps, per_step)
    out["num_train"] = int(train_reps["R_p"].shape[0])
    out["num_test"] = int(test_reps["R_p"].shape[0])
    return out


def _probed_reps(train_reps: dict[str, Any], test_reps: dict[str, Any], workers: int) -> list[str]:
    """The representations :func:`probe_properties` decodes (checked: ``R_p`` in both, each other in
    both or neither, ``workers`` a positive int)."""
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be a positive int, got {workers!r}")
    for name, reps in (("train_reps", train_reps), ("test_reps", test_reps)):
        if "R_p" not in reps:
            raise ValueError(f"{name} has no 'R_p' features (the model must write keys.R_P; "
                             "extract with features=True)")
    present = [r for r in REP_NAMES if r in train_reps and r in test_reps]
    for r in REP_NAMES:
        if (r in train_reps) != (r in test_reps):
            raise ValueError(f"{r!r} features are in only one of train_reps and test_reps")
    return present


def _features_at(train_reps: dict, test_reps: dict, rep: str, t: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Train and test features of ``rep`` at step ``t`` (``None``: averaged over the steps)."""
    tr, te = train_reps[rep], test_reps[rep]
    return (tr.mean(1), te.mean(1)) if t is None else (tr[:, t], te[:, t])


def _decode_at(train_reps: dict, test_reps: dict, rep: str, t: int | None, num_bins: int, C: float,
               max_iter: int) -> dict[str, Any]:
    """:func:`decode_properties` of ``rep``'s features at step ``t`` (``None``: averaged over the steps)."""
    xtr, xte = _features_at(train_reps, test_reps, rep, t)
    return decode_properties(
        xtr, train_reps["mass_bin"], train_reps["friction_bin"],
        xte, test_reps["mass_bin"], test_reps["friction_bin"],
        num_bins=num_bins, C=C, max_iter=max_iter,
    )


def _ridge_at(train_reps: dict, test_reps: dict, rep: str, t: int | None, prop: str, num_bins: int) -> float:
    """:func:`ridge_bin_error` of ``prop`` on ``rep``'s features at step ``t`` (``None``: averaged)."""
    xtr, xte = _features_at(train_reps, test_reps, rep, t)
    return ridge_bin_error(xtr, train_reps[f"{prop}_bin"], xte, test_reps[f"{prop}_bin"], num_bins)


def _probe_jobs(train_reps: dict, test_reps: dict, present: list[str], step_reps: list[str], steps: int,
                num_bins: int, C: float, max_iter: int) -> dict[tuple, tuple]:
    """The fits of :func:`probe_properties`, as ``{key: (fn, *args)}`` for :func:`_run_fits`: per
    representation the last step and the steps averaged (``t`` None), and every step of ``step_reps``."""
    last = steps - 1
    reps = (train_reps, test_reps)
    jobs: dict[tuple, Any] = {}
    for rep in present:
        jobs[("decode", rep, last)] = (_decode_at, *reps, rep, last, num_bins, C, max_iter)
        jobs[("decode", rep, None)] = (_decode_at, *reps, rep, None, num_bins, C, max_iter)
        for prop in ("friction", "mass"):
            jobs[("ridge", rep, last, prop)] = (_ridge_at, *reps, rep, last, prop, num_bins)
            jobs[("ridge", rep, None, prop)] = (_ridge_at, *reps, rep, None, prop, num_bins)
    for rep in step_reps:
        for t in range(last):
            jobs[("decode", rep, t)] = (_decode_at, *reps, rep, t, num_bins, C, max_iter)
            for prop in ("friction", "mass"):
                jobs[("ridge", rep, t, prop)] = (_ridge_at, *reps, rep, t, prop, num_bins)
    return jobs


def _probe_results(done: dict[tuple, Any], present: list[str], step_reps: list[str], steps: int,
                   per_step: bool) -> dict[str, Any]:
    """:func:`probe_properties`'s results (less the counts) from the finished fits ``done``."""
    last = steps - 1
    out: dict[str, Any] = {"last_step": {}, "per_step": {}}
    for rep in present:
        res = done[("decode", rep, last)]
        out["last_step"][rep] = {"friction": res["friction"], "mass": res["mass"]}
        for prop in ("friction", "mass"):
            out["last_step"][rep][prop]["ridge_abs_bin_error"] = done[("ridge", rep, last, prop)]
            # a memory check: the same read-out of the features averaged over every step
            out["last_step"][rep][prop]["ridge_steps_mean_abs_bin_error"] = done[("ridge", rep, None, prop)]
            out["last_step"][rep][prop]["steps_mean_d_err"] = float(done[("decode", rep, None)][prop]["d_err"])
    base = done[("decode", present[0], last)]
    out["random"] = base["random"]
    out["middle"] = base["middle"]
    if per_step:
        out["per_step_ridge"] = {}
        for rep in step_reps:
            out["per_step"][rep] = {prop: [float(done[("decode", rep, t)][prop]["d_err"]) for t in range(steps)]
                                    for prop in ("friction", "mass")}
            out["per_step_ridge"][rep] = {prop: [float(done[("ridge", rep, t, prop)]) for t in range(steps)]
                                          for prop in ("friction", "mass")}
    return out


def _run_fits(jobs: dict[tuple, tuple], workers: int) -> dict[tuple, Any]:
    """``{key: fn(*args)}`` for ``jobs = {key: (fn, *args)}``, ``workers`` at a time in threads, with
    one BLAS / OpenMP thread (set once here, for the whole pool: threadpoolctl's limits are
    process-wide, so they are not nested inside the threads)."""
    import sklearn.linear_model  # noqa: F401  (threadpoolctl limits only the libraries already loaded)
    from concurrent.futures import ThreadPoolExecutor

    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        if workers == 1:
            return {key: fn(*args) for key, (fn, *args) in jobs.items()}
        with ThreadPoolExecutor(max_workers=workers) as pool:
            futures = {key: pool.submit(fn, *args) for key, (fn, *args) in jobs.items()}
            return {key: f.result() for key, f in futures.items()}
