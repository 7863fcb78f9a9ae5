"""densephys.oracle: exact motion features and the ground-truth probe."""

import numpy as np
import torch
from tensordict import TensorDict

from densephys import keys
from densephys import actions as A
from densephys.analysis.motion import motion_features, oracle_probe, property_value


def _fake(n, rng, informative=True, random_speeds=False):
    t = 6
    typ = np.tile([A.SLIDE, A.SLIDE, A.COLLIDE, A.SLIDE, A.COLLIDE, A.SLIDE], (n, 1))
    speed = rng.integers(0, A.NUM_SPEEDS, (n, t)) * (typ == A.SLIDE) if random_speeds else np.tile([0, 1, 0, 2, 0, 3], (n, 1))
    mass_bin = rng.integers(0, 30, n)
    fric_bin = rng.integers(0, 30, n)
    # slides go further at low friction, collisions further for light objects
    d = np.where(typ == A.SLIDE, 0.1 * (1 + speed) / (1 + fric_bin[:, None] / 10), 0.1 / (1 + mass_bin[:, None] / 10))
    if not informative:
        d = rng.uniform(0.01, 0.1, (n, t))
    p0 = np.zeros((n, t, 4, 7), np.float32)
    p1 = p0.copy()
    p1[:, :, 0, 0] = d
    phys = TensorDict({keys.MASS_BIN: torch.as_tensor(np.repeat(mass_bin[:, None, None], t, 1).repeat(4, 2)),
                       keys.FRICTION_BIN: torch.as_tensor(np.repeat(fric_bin[:, None, None], t, 1).repeat(4, 2))},
                      batch_size=[n, t])
    return TensorDict({keys.OBJECT_POSE: torch.as_tensor(p0), (keys.NEXT, keys.OBJECT_POSE): torch.as_tensor(p1),
                       keys.ACTION_TYPE: torch.as_tensor(typ), keys.ACTION_SPEED: torch.as_tensor(speed),
                       keys.PHYSICS: phys}, batch_size=[n, t])


def test_motion_features_per_kind():
    td = _fake(3, np.random.default_rng(0))
    f, labels = motion_features(td)
    assert f.shape == (3, A.NUM_SPEEDS + 2)
    d = td.get((keys.NEXT, keys.OBJECT_POSE))[:, :, 0, 0].numpy()
    np.testing.assert_allclose(f[:, 0], np.log(d[:, 0] + 1e-4), rtol=1e-5)  # slides at speed 0
    np.testing.assert_allclose(f[:, 5], np.log(d[:, [2, 4]] + 1e-4).mean(1), rtol=1e-5)  # collisions
    assert np.isnan(f[:, 4]).all()  # no slow push in these sequences
    assert labels["mass_bin"].shape == (3,)


def test_oracle_probe_reads_exact_motions_and_not_noise():
    rng = np.random.default_rng(1)
    good = oracle_probe(_fake(600, rng), _fake(200, rng), num_train=None)
    bad = oracle_probe(_fake(600, rng, informative=False), _fake(200, rng, informative=False), num_train=None)
    for prop in ("friction", "mass"):
        assert good[prop]["trees_abs_bin_error"] < 1.0, good
        assert good[prop]["linear_d_err"] < bad[prop]["linear_d_err"] - 2, (good, bad)
        assert bad[prop]["linear_d_err"] > 9.0


def test_the_speed_blind_oracle_loses_friction_when_the_speeds_vary_and_keeps_mass():
    rng = np.random.default_rng(4)
    td = _fake(3, rng, random_speeds=True)
    f, _ = motion_features(td, by_speed=False)
    assert f.shape == (3, 3)
    d = td.get((keys.NEXT, keys.OBJECT_POSE))[:, :, 0, 0].numpy()
    np.testing.assert_allclose(f[:, 0], np.log(d[:, [0, 1, 3, 5]] + 1e-4).mean(1), rtol=1e-5)  # every slide
    train, test = _fake(600, rng, random_speeds=True), _fake(200, rng, random_speeds=True)
    aware = oracle_probe(train, test, num_train=None)
    blind = oracle_probe(train, test, num_train=None, features="speed_blind")
    # a slide's length here is (1 + speed) / (1 + friction / 10): unknown speeds blur the friction
    assert aware["friction"]["trees_abs_bin_error"] < 1.0
    assert blind["friction"]["trees_abs_bin_error"] > aware["friction"]["trees_abs_bin_error"] + 1.0
    # collisions do not depend on the speed: mass reads the same either way
    assert abs(blind["mass"]["trees_abs_bin_error"] - aware["mass"]["trees_abs_bin_error"]) < 0.3


def test_property_value_is_the_motion_the_properties_explain():
    rng = np.random.default_rng(3)
    good = property_value(_fake(600, rng), _fake(200, rng), num_train=None)
    # the displacement is a function of the action and the bins: known bins leave ~no error
    assert good["all"]["with_mm"] < 0.2 * good["all"]["without_mm"], good
    assert good["slide"]["steps"] == 200 * 4 and good["collide"]["steps"] == 200 * 2
    # collisions here depend on the mass alone: without it the error is about its spread
    assert good["collide"]["without_mm"] > 10 and good["collide"]["with_mm"] < 3, good
    # noise: the properties explain nothing
    bad = property_value(_fake(600, rng, informative=False), _fake(200, rng, informative=False), num_train=None)
    assert bad["all"]["with_mm"] > 0.9 * bad["all"]["without_mm"], bad
    # with the shape known (cross-validated on the train split): a shape-dependent part is explained
    td = _fake(600, rng)
    shape = torch.as_tensor(rng.integers(0, 3, 600)).view(-1, 1, 1).expand(600, 6, 4).clone()
    td.get(keys.PHYSICS).set(keys.SHAPE_ID, shape)
    td.get((keys.NEXT, keys.OBJECT_POSE))[:, :, 0, 1] = 0.02 * shape[:, :, 0]  # y moves by shape alone
    novel = property_value(td, td[:200], num_train=None)
    known = property_value(td, None, num_train=None, known_shapes=True)
    assert known["known_shapes"] and known["all"]["steps"] == 600 * 6
    assert known["all"]["with_mm"] < 2 and novel["all"]["with_mm"] > 5 * known["all"]["with_mm"], (known, novel)


def _with_material(td, rng):
    """Label each sequence by its bins as the materials sampler would: wood (high friction),
    metal (heavy), plastic (neither)."""
    phys = td.get(keys.PHYSICS)
    fric, mass = phys.get(keys.FRICTION_BIN), phys.get(keys.MASS_BIN)
    mat = torch.where(fric >= 15, 1, torch.where(mass >= 15, 2, 0))
    phys.set(keys.MATERIAL, mat)
    return td


def test_material_oracle_separates_materials_from_motions_and_not_from_noise():
    rng = np.random.default_rng(2)
    good = oracle_probe(_with_material(_fake(600, rng), rng), _with_material(_fake(200, rng), rng), num_train=None)
    bad = oracle_probe(_with_material(_fake(600, rng, informative=False), rng),
                       _with_material(_fake(200, rng, informative=False), rng), num_train=None)
    assert good["material"]["linear_svm_accuracy"] > 0.9 and good["material"]["trees_accuracy"] > 0.9, good
    assert bad["material"]["linear_svm_accuracy"] < bad["material"]["chance"] + 0.1, bad
    # no material labels (the grid sampler): no material entry
    assert "material" not in oracle_probe(_fake(100, rng), _fake(50, rng), num_train=None)


def test_main_help_and_bad_arguments(capsys, tmp_path):
    from densephys.oracle import main

    assert main(["--help"]) == 0
    assert "ground truth" in capsys.readouterr().out
    assert main(["slide_collide"]) == 2
    assert "key=value" in capsys.readouterr().err
    assert main(["env.task.no_such_field=1"]) == 2
    assert "no_such_field" in capsys.readouterr().err
    assert main([f"data_dir={tmp_path}"]) == 2
    assert "no train dataset" in capsys.readouterr().err
