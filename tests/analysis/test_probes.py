import numpy as np
import pytest
import torch

from densephys.analysis.probes import (
    MaterialClassifier,
    PropertyDecoder,
    bbox_features,
    d_err,
    d_err_middle,
    d_err_random,
    decode_properties,
    pixel_features,
)


def _separable(num_classes, per_class, dim_extra=2, seed=0):
    """One-hot-of-label features (scaled) plus small noise: linearly separable."""
    rng = np.random.default_rng(seed)
    y = np.repeat(np.arange(num_classes), per_class)
    X = np.zeros((y.size, num_classes + dim_extra))
    X[np.arange(y.size), y] = 5.0
    X += 0.05 * rng.standard_normal(X.shape)
    perm = rng.permutation(y.size)
    return X[perm], y[perm]


# ----------------------------------------------------------------------------- d_err


def test_d_err_hand_computed():
    probs = np.array([[0.5, 0.5, 0.0], [0.0, 0.0, 1.0], [0.2, 0.3, 0.5]])
    labels = np.array([0, 0, 1])
    # row0: 0.5*1 = 0.5; row1: 1*2 = 2; row2: 0.2*1 + 0 + 0.5*1 = 0.7
    assert d_err(probs, labels) == pytest.approx((0.5 + 2.0 + 0.7) / 3)
    assert d_err(np.eye(4), np.arange(4)) == 0.0


def test_baselines():
    assert d_err_random(30) == pytest.approx(899 / 90)  # 9.989
    assert d_err_random(30) == pytest.approx(9.99, abs=0.01)
    assert d_err_random(30, labels=np.arange(30)) == pytest.approx(d_err_random(30))
    assert d_err_middle(np.arange(30), 30) == pytest.approx(7.5)
    assert d_err_middle(None, 30) == pytest.approx(7.5)
    # odd K: all mass on class 1 of 0..2 -> mean(|1-0|, 0, |1-2|) = 2/3
    assert d_err_middle(np.arange(3), 3) == pytest.approx(2 / 3)
    # concentrated labels: all at class 0 -> 0.5*14 + 0.5*15
    assert d_err_middle(np.zeros(5, int), 30) == pytest.approx(14.5)


@pytest.mark.parametrize(
    "probs, labels, match",
    [
        (np.array([[0.5, 0.4]]), np.array([0]), "probs rows must sum to 1"),
        (np.array([[0.5, 0.5]]), np.array([2]), "labels must lie in"),
        (np.array([[0.5, 0.5]]), np.array([-1]), "labels must lie in"),
        (np.array([[0.5, 0.5], [1.0, 0.0]]), np.array([0]), "probs and labels must have the same length"),
        (np.array([0.5, 0.5]), np.array([0]), r"probs must be 2-D \[N, K\], got shape \(2,\)"),
        (np.array([[1.5, -0.5]]), np.array([0]), "probs must be non-negative"),
        (np.array([[0.5, 0.5]]), np.array([0.5]), "labels must hold integer"),
    ],
)
def test_d_err_validation(probs, labels, match):
    with pytest.raises(ValueError, match=match):
        d_err(probs, labels)


def test_d_err_middle_validation():
    with pytest.raises(ValueError, match="labels must lie in"):
        d_err_middle(np.array([30]), 30)
    with pytest.raises(ValueError, match="num_classes must be a positive int"):
        d_err_random(0)


# ----------------------------------------------------------------------------- PropertyDecoder


def test_property_decoder_separable_gives_zero_d_err():
    Xtr, ytr = _separable(30, 6, seed=0)
    Xte, yte = _separable(30, 3, seed=1)
    dec = PropertyDecoder(num_classes=30, C=100.0).fit(Xtr, ytr)
    assert dec.accuracy(Xte, yte) == 1.0
    assert dec.score_d_err(Xte, yte) < 0.05
    probs = dec.predict_proba(Xte)
    assert probs.shape == (Xte.shape[0], 30)
    np.testing.assert_allclose(probs.sum(1), 1.0, atol=1e-6)


def test_property_decoder_random_features_near_chance():
    rng = np.random.default_rng(0)
    Xtr, ytr = rng.standard_normal((900, 8)), rng.integers(0, 30, 900)
    Xte, yte = rng.standard_normal((1500, 8)), rng.integers(0, 30, 1500)
    dec = PropertyDecoder(num_classes=30, C=1.0).fit(Xtr, ytr)
    assert abs(dec.score_d_err(Xte, yte) - d_err_random(30)) < 0.7
    assert dec.accuracy(Xte, yte) < 0.08  # chance 1/30 = 0.033


def test_property_decoder_missing_classes():
    # only classes 3, 7, 20 in training; 30 columns out, zeros elsewhere, right column order
    X = np.array([[0.0, 0.0], [0.1, 0.0], [5.0, 0.0], [5.1, 0.0], [0.0, 5.0], [0.0, 5.1]])
    y = np.array([3, 3, 7, 7, 20, 20])
    dec = PropertyDecoder(num_classes=30, C=10.0).fit(X, y)
    probs = dec.predict_proba(X)
    assert probs.shape == (6, 30)
    absent = np.setdiff1d(np.arange(30), [3, 7, 20])
    assert np.all(probs[:, absent] == 0.0)
    np.testing.assert_array_equal(probs.argmax(1), y)
    np.testing.assert_allclose(probs.sum(1), 1.0, atol=1e-6)
    # single-class training set
    one = PropertyDecoder(num_classes=30).fit(X, np.full(6, 12))
    p1 = one.predict_proba(X)
    assert p1.shape == (6, 30) and np.all(p1[:, 12] == 1.0)
    assert one.score_d_err(X, np.full(6, 14)) == pytest.approx(2.0)


def test_property_decoder_validation():
    X = np.zeros((4, 3))
    with pytest.raises(ValueError, match=r"y must lie in \[0, 29\].*got values in \[0, 30\]"):
        PropertyDecoder(30).fit(X, np.array([0, 1, 2, 30]))
    with pytest.raises(ValueError, match="X and y must have the same length, got 4 and 3"):
        PropertyDecoder(30).fit(X, np.array([0, 1, 2]))
    with pytest.raises(ValueError, match=r"X must be 2-D \[N, D\], got shape \(4,\)"):
        PropertyDecoder(30).fit(np.zeros(4), np.array([0, 1, 2, 3]))
    with pytest.raises(ValueError, match="not fitted"):
        PropertyDecoder(30).predict_proba(X)
    dec = PropertyDecoder(30).fit(X + np.arange(4)[:, None], np.array([0, 1, 2, 3]))
    with pytest.raises(ValueError, match="X must have 3 features"):
        dec.predict_proba(np.zeros((2, 5)))
    with pytest.raises(ValueError, match="C must be a positive number"):
        PropertyDecoder(30, C=0.0)


# ----------------------------------------------------------------------------- MaterialClassifier


def test_material_classifier_separable_and_random():
    Xtr, ytr = _separable(3, 40, seed=0)
    Xte, yte = _separable(3, 20, seed=1)
    clf = MaterialClassifier().fit(Xtr, ytr)
    assert clf.accuracy(Xte, yte) == 1.0

    rng = np.random.default_rng(1)
    Xtr, ytr = rng.standard_normal((600, 6)), rng.integers(0, 3, 600)
    Xte, yte = rng.standard_normal((900, 6)), rng.integers(0, 3, 900)
    acc = MaterialClassifier().fit(Xtr, ytr).accuracy(Xte, yte)
    assert abs(acc - 1 / 3) < 0.08


def test_material_classifier_validation():
    with pytest.raises(ValueError, match="X and y must have the same length"):
        MaterialClassifier().fit(np.zeros((3, 2)), np.array([0, 1]))
    with pytest.raises(ValueError, match="not fitted"):
        MaterialClassifier().accuracy(np.zeros((3, 2)), np.array([0, 1, 2]))


# ----------------------------------------------------------------------------- bbox_features


def test_bbox_features_crops_rescaled_box():
    # segmentation 32x32, rep 8x8 (factor 4); object slot 1 (value 2) occupies seg rows 8..15,
    # cols 4..19 -> rep rows 2..3, cols 1..4
    n, c = 2, 3
    seg = torch.zeros(n, 32, 32, dtype=torch.uint8)
    seg[0, 8:16, 4:20] = 2
    seg[0, 24:28, 24:28] = 1  # another object, must be ignored
    seg[1, 0:8, 0:8] = 2  # -> rep rows/cols 0..1
    rep = torch.zeros(n, c, 8, 8)
    rep[0, :, 2:4, 1:5] = 1.0
    rep[1, :, 0:2, 0:2] = 1.0
    feats = bbox_features(rep, seg, slot=1, pool=2)
    assert feats.shape == (n, c * 2 * 2)
    np.testing.assert_allclose(feats, 1.0)

    # a box one cell too large would pull zeros in: shrink the ones region -> features < 1
    rep2 = rep.clone()
    rep2[0, :, 2, 1:5] = 0.0
    assert bbox_features(rep2, seg, slot=1, pool=2)[0].min() < 1.0

    # per-sample slot tensor; slot 0 of sample 0 is the 4x4 object at seg rows 24..27
    rep3 = torch.zeros(n, c, 8, 8)
    rep3[0, :, 6:7, 6:7] = 2.0
    rep3[1, :, 0:2, 0:2] = 1.0
    f3 = bbox_features(rep3, seg, slot=torch.tensor([0, 1]), pool=1)
    np.testing.assert_allclose(f3[0], 2.0)
    np.testing.assert_allclose(f3[1], 1.0)


def test_bbox_features_channel_order():
    seg = torch.ones(1, 4, 4, dtype=torch.long)
    rep = torch.arange(2 * 4 * 4, dtype=torch.float32).reshape(1, 2, 4, 4)
    f = bbox_features(rep, seg, slot=0, pool=4)
    np.testing.assert_array_equal(f, rep.flatten(1).numpy())


def test_bbox_features_empty_silhouette():
    seg = torch.zeros(2, 8, 8, dtype=torch.long)
    seg[0, 2:4, 2:4] = 1
    rep = torch.ones(2, 1, 8, 8)
    rep[1, 0, :4] = 3.0  # whole-map mean = 2
    with pytest.raises(ValueError, match="in sample 1"):
        bbox_features(rep, seg, slot=0)
    f = bbox_features(rep, seg, slot=0, pool=1, on_empty="full")
    np.testing.assert_allclose(f[:, 0], [1.0, 2.0])


def test_bbox_features_validation():
    seg = torch.zeros(2, 8, 8, dtype=torch.long)
    with pytest.raises(ValueError, match=r"rep must be 4-D \[N, C, H, W\], got shape \(2, 8, 8\)"):
        bbox_features(torch.zeros(2, 8, 8), seg, slot=0)
    with pytest.raises(ValueError, match="segmentation must have the same batch size as rep"):
        bbox_features(torch.zeros(3, 1, 8, 8), seg, slot=0)
    with pytest.raises(ValueError, match="slot must have length N=2"):
        bbox_features(torch.zeros(2, 1, 8, 8), seg, slot=torch.tensor([0, 0, 0]))
    with pytest.raises(ValueError, match="pool must be a positive int"):
        bbox_features(torch.zeros(2, 1, 8, 8), seg, slot=0, pool=0)


# ----------------------------------------------------------------------------- pixel_features


def test_pixel_features_inside_silhouettes():
    n, c = 3, 2
    masks = torch.zeros(n, 16, 16, dtype=torch.bool)
    masks[0, 0:8, 0:8] = True
    masks[1, 8:16, 4:12] = True
    # sample 2 empty -> contributes nothing
    rep = torch.full((n, c, 4, 4), -1.0)
    rep[0, :, 0:2, 0:2] = 1.0
    rep[1, :, 2:4, 1:3] = 2.0
    feats, idx = pixel_features(rep, masks, num_pixels_per_sample=3, rng=0)
    assert feats.shape == (6, c) and idx.shape == (6,)
    np.testing.assert_array_equal(idx, [0, 0, 0, 1, 1, 1])
    np.testing.assert_allclose(feats[idx == 0], 1.0)
    np.testing.assert_allclose(feats[idx == 1], 2.0)
    # more than available -> all 4 distinct pixels of each silhouette
    feats, idx = pixel_features(rep, masks, num_pixels_per_sample=100, rng=0)
    assert np.bincount(idx).tolist() == [4, 4]
    # total: pooled sampling, deterministic with a seed
    f1, i1 = pixel_features(rep, masks, total=5, rng=3)
    f2, i2 = pixel_features(rep, masks, total=5, rng=3)
    assert f1.shape == (5, c)
    np.testing.assert_array_equal(i1, i2)
    np.testing.assert_array_equal(f1, f2)
    assert np.all(f1 > 0)
    with pytest.raises(ValueError, match="total=9 exceeds the 8 silhouette pixels"):
        pixel_features(rep, masks, total=9, rng=0)


def test_pixel_features_validation():
    rep = torch.zeros(2, 1, 4, 4)
    masks = torch.ones(2, 4, 4, dtype=torch.bool)
    with pytest.raises(ValueError, match="give exactly one of num_pixels_per_sample and total"):
        pixel_features(rep, masks)
    with pytest.raises(ValueError, match="give exactly one"):
        pixel_features(rep, masks, num_pixels_per_sample=2, total=2)
    with pytest.raises(ValueError, match="masks must be a bool tensor"):
        pixel_features(rep, masks.long(), total=2)
    with pytest.raises(ValueError, match="masks must have the same batch size as rep"):
        pixel_features(rep, masks[:1], total=2)
    with pytest.raises(ValueError, match="num_pixels_per_sample must be a positive int"):
        pixel_features(rep, masks, num_pixels_per_sample=0)


# ----------------------------------------------------------------------------- decode_properties


def test_decode_properties_end_to_end():
    rng = np.random.default_rng(0)
    ntr, nte = 300, 150
    mtr, mte = rng.integers(0, 30, ntr), rng.integers(0, 30, nte)
    ftr, fte = rng.integers(0, 30, ntr), rng.integers(0, 30, nte)

    def feats(m, f):
        # mass decodable (one-hot), friction not (noise only)
        x = np.zeros((m.size, 34))
        x[np.arange(m.size), m] = 5.0
        x[:, 30:] = rng.standard_normal((m.size, 4))
        return x

    res = decode_properties(feats(mtr, ftr), mtr, ftr, feats(mte, fte), mte, fte, num_bins=30, C=100.0)
    assert set(res) == {"friction", "mass", "random", "middle"}
    assert res["mass"]["accuracy"] == 1.0 and res["mass"]["d_err"] < 0.05
    assert res["friction"]["d_err"] > 7.0 and res["friction"]["accuracy"] < 0.15
    assert res["random"] == pytest.approx(d_err_random(30))
    assert res["middle"] == pytest.approx(7.5)
    assert res["mass"]["middle"] == pytest.approx(d_err_middle(mte, 30))

    with pytest.raises(ValueError, match="test_friction_bins must lie in"):
        decode_properties(feats(mtr, ftr), mtr, ftr, feats(mte, fte), mte, fte + 30)
    with pytest.raises(ValueError, match="train_feats and train_mass_bins must have the same length"):
        decode_properties(feats(mtr, ftr), mtr[:-1], ftr, feats(mte, fte), mte, fte)


def test_probe_driver_reads_an_exact_representation_and_not_noise():
    """The main job's probe (densephys.analysis.probes.probe_properties) on a synthetic R_p whose
    last step encodes both labels one-hot and whose earlier steps are noise: D_err ~0 at the last
    step and ~chance (9.99) before it; R_v, noise throughout, stays at chance."""
    from densephys.analysis.probes import probe_properties

    rng = np.random.default_rng(0)

    def reps(n):
        mass, fric = rng.integers(0, 30, n), rng.integers(0, 30, n)
        rp = rng.normal(size=(n, 3, 60)).astype(np.float32)
        rp[:, -1] = np.concatenate([np.eye(30)[mass], np.eye(30)[fric]], 1) + 0.05 * rp[:, -1]
        return {"R_p": rp, "R_v": rng.normal(size=(n, 3, 60)).astype(np.float32), "mass_bin": mass, "friction_bin": fric}

    res = probe_properties(reps(1500), reps(300), C=10.0, per_step=True, per_step_reps=("R_p",))
    for prop in ("friction", "mass"):
        assert res["last_step"]["R_p"][prop]["d_err"] < 0.3, res["last_step"]
        assert abs(res["last_step"]["R_v"][prop]["d_err"] - 9.99) < 1.0, res["last_step"]
        assert abs(res["per_step"]["R_p"][prop][0] - 9.99) < 1.0, res["per_step"]
        ridge = res["per_step_ridge"]["R_p"][prop]
        assert len(ridge) == 3 and ridge[-1] == res["last_step"]["R_p"][prop]["ridge_abs_bin_error"]
        # the bin is linear in the one-hot features (their 0.05 noise, summed with weights up to
        # 29, leaves ~2 bins); the noise steps are at predict-the-middle's error
        assert ridge[-1] < 2.5 and abs(ridge[0] - res["last_step"]["R_p"][prop]["middle"]) < 1.0, ridge
    assert "R_v" not in res["per_step_ridge"]


def test_steps_mean_ridge_sees_what_the_last_step_lost():
    """Every step carries the bin with independent noise: averaging the steps' features reads it
    better than the last step alone (the memory check); with the last step exact, no better."""
    from densephys.analysis.probes import probe_properties

    rng = np.random.default_rng(1)

    def reps(n, exact_last):
        mass, fric = rng.integers(0, 30, n), rng.integers(0, 30, n)
        clean = np.stack([mass, fric], 1).astype(np.float32)  # [n, 2]
        rp = clean[:, None, :] + 8.0 * rng.normal(size=(n, 6, 2)).astype(np.float32)
        if exact_last:
            rp[:, -1] = clean
        return {"R_p": rp, "mass_bin": mass, "friction_bin": fric}

    res = probe_properties(reps(1500, False), reps(400, False), per_step=False)["last_step"]["R_p"]
    for prop in ("friction", "mass"):
        last, mean = res[prop]["ridge_abs_bin_error"], res[prop]["ridge_steps_mean_abs_bin_error"]
        assert mean < last - 1.5, (last, mean)  # noise sd 8 bins per step, 8 / sqrt(6) averaged
        assert res[prop]["steps_mean_d_err"] < res[prop]["d_err"] - 1.0, res[prop]  # the 30-way decoders too
    res = probe_properties(reps(1500, True), reps(400, True), per_step=False)["last_step"]["R_p"]
    for prop in ("friction", "mass"):
        assert res[prop]["ridge_abs_bin_error"] < 0.5 < res[prop]["ridge_steps_mean_abs_bin_error"], res[prop]
        assert res[prop]["d_err"] < res[prop]["steps_mean_d_err"], res[prop]


def test_ridge_bin_error_sees_a_weak_signal_that_the_argmax_d_err_hides():
    from densephys.analysis.probes import decode_properties, ridge_bin_error

    rng = np.random.default_rng(0)
    ytr, yte = rng.integers(0, 30, 1000), rng.integers(0, 30, 400)
    exact = lambda y: np.c_[y, rng.normal(size=(len(y), 20))]  # noqa: E731
    assert ridge_bin_error(exact(ytr), ytr, exact(yte), yte) == 0.0
    noise = lambda y: rng.normal(size=(len(y), 50))  # noqa: E731
    middle = np.abs(14.5 - yte).mean()
    assert abs(ridge_bin_error(noise(ytr), ytr, noise(yte), yte) - middle) < 0.6
    # a weak signal: the bin plus noise of twice its spread, among 50 noise features
    weak = lambda y: np.c_[y + rng.normal(0, 17, len(y)), rng.normal(size=(len(y), 50))]  # noqa: E731
    xtr, xte = weak(ytr), weak(yte)
    ridge = ridge_bin_error(xtr, ytr, xte, yte)
    clf = decode_properties(xtr, ytr, ytr, xte, yte, yte)["friction"]["d_err"]
    assert ridge < middle - 0.5 and clf > middle, (ridge, clf, middle)  # measured 6.51, 8.84, 7.30
    with pytest.raises(ValueError, match="train_bins"):
        ridge_bin_error(xtr, ytr[:10], xte, yte)



def test_probe_results_do_not_depend_on_workers_and_the_thread_limit_comes_back():
    """The probe's decoders fitted two at a time (threads, one BLAS thread each) give exactly the
    serial results, and the process's BLAS pool is as wide afterwards as before."""
    from threadpoolctl import threadpool_info

    from densephys.analysis.probes import probe_properties

    rng = np.random.default_rng(2)

    def reps(n):
        mass, fric = rng.integers(0, 30, n), rng.integers(0, 30, n)
        rp = rng.normal(size=(n, 3, 40)).astype(np.float32)
        rp[..., 0] += 0.1 * mass[:, None]
        rp[..., 1] += 0.1 * fric[:, None]
        return {"R_p": rp, "R_v": rng.normal(size=(n, 3, 40)).astype(np.float32), "mass_bin": mass, "friction_bin": fric}

    train, test = reps(600), reps(200)
    before = [lib["num_threads"] for lib in threadpool_info()]
    serial = probe_properties(train, test, per_step_reps=("R_p", "R_v"), workers=1)
    threaded = probe_properties(train, test, per_step_reps=("R_p", "R_v"), workers=2)
    assert [lib["num_threads"] for lib in threadpool_info()] == before
    assert threaded == serial
    assert serial["last_step"]["R_p"]["mass"]["d_err"] < serial["last_step"]["R_v"]["mass"]["d_err"] - 0.5
    assert len(serial["per_step"]["R_v"]["friction"]) == 3
    with pytest.raises(ValueError, match="workers must be a positive int, got 0"):
        probe_properties(train, test, workers=0)


def test_fit_property_decoders_in_threads_equals_one_decoder_at_a_time():
    """The experiments' decoders (novel task, more objects) fitted two at a time on one BLAS thread
    each predict exactly what one PropertyDecoder per property fitted alone predicts."""
    from densephys.analysis.probes import PropertyDecoder, fit_property_decoders

    rng = np.random.default_rng(3)
    n = 500
    labels = {"friction": rng.integers(0, 30, n), "mass": rng.integers(0, 30, n)}
    x = rng.normal(size=(n, 20)).astype(np.float32)
    x[:, 0] += 0.5 * labels["friction"]
    x[:, 1] += 0.5 * labels["mass"]
    fitted = fit_property_decoders(x, labels, C=0.5, workers=2)
    assert set(fitted) == {"friction", "mass"}
    for prop, y in labels.items():
        alone = PropertyDecoder(C=0.5).fit(x, y)
        np.testing.assert_array_equal(fitted[prop].predict_proba(x), alone.predict_proba(x))
        assert fitted[prop].evaluate(x, y)["d_err"] < d_err_middle(y) - 2.0
    with pytest.raises(ValueError, match="workers must be a positive int, got 0"):
        fit_property_decoders(x, labels, workers=0)
