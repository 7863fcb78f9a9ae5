"""The torchrl env and the ManiSkill task: specs, physics, flow, determinism, bad input."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from densephys import actions as A
from densephys import keys
from densephys.envs import ENV_ID, OUT_OF_WORKSPACE, TaskConfig, available_envs, make_env
from densephys.policies import BalancedRandomPolicy

from ..conftest import SMALL


def _act(type=0, object=0, direction=0, speed=0, side=0):
    return TensorDict({keys.ACTION: {k: torch.tensor(v) for k, v in
                                     dict(type=type, object=object, direction=direction, speed=speed, side=side).items()}},
                      batch_size=[])


def _displacement(env, action, seed=3, mass=None, friction=None, slot=0):
    """Planar displacement (m) of ``slot`` caused by ``action`` from the initial state of ``seed``."""
    env.set_seed(seed)
    td = env.reset()
    env.task.set_properties(slot, mass=mass, friction=friction)
    p0 = td[keys.OBJECT_POSE][slot, :2].clone()
    out = env.step(td.update(action))
    return float((out["next", keys.OBJECT_POSE][slot, :2] - p0).norm())


@pytest.mark.parametrize("name", available_envs())
def test_check_env_specs_every_config(env, name):
    e = make_env(name, seed=1, **SMALL)
    try:
        check_env_specs(e)
        td = e.rollout(2)
        assert td[keys.SEGMENTATION].max() >= 1  # objects visible
    finally:
        e.close()


def test_observation_shapes_and_dtypes(env):
    env.set_seed(0)
    td = env.reset()
    h = SMALL["resolution"]
    assert td[keys.DEPTH].shape == (1, h, h) and td[keys.DEPTH].dtype == torch.float32
    assert td[keys.SEGMENTATION].shape == (h, h) and td[keys.SEGMENTATION].dtype == torch.uint8
    assert td[keys.IS_INIT].item() is True
    # depth is metric: the table is camera_height away along the optical axis
    table = td[keys.DEPTH][0][td[keys.SEGMENTATION] == 0]
    assert abs(float(table.median()) - env.config.camera_height) < 0.01
    obj = td[keys.DEPTH][0][td[keys.SEGMENTATION] == 1]
    assert float(obj.min()) < env.config.camera_height - 0.02  # objects are 3-5 cm tall
    phys = td[keys.PHYSICS]
    assert phys[keys.PRESENT].tolist() == [True, False, False, False]
    assert 0.11 <= float(phys[keys.MASS][0]) <= 0.2 and 0.4 <= float(phys[keys.FRICTION][0]) <= 0.7
    assert phys[keys.MASS][1:].eq(0).all() and phys[keys.SHAPE_ID][1:].eq(-1).all()
    nxt = env.step(td.update(_act()))["next"]
    assert nxt[keys.FLOW].shape == (2, h, h) and nxt[keys.IS_INIT].item() is False


def test_camera_matrices_available(env):
    K = env.intrinsic
    assert K.shape == (3, 3) and K[0, 0] > 0 and abs(K[0, 2] - SMALL["resolution"] / 2) < 1
    assert env.extrinsic.shape == (3, 4) and env.cam2world_gl.shape == (4, 4)
    # the camera looks straight down from camera_height
    np.testing.assert_allclose(env.cam2world_gl[:3, 3], [0, 0, env.config.camera_height], atol=1e-5)


# ---------------------------------------------------------------- physics
# friction against the table, v^2 / (2 mu g) and the launch speed: tests/envs/test_calibration.py


def test_slide_goes_further_at_higher_speed(env):
    d_slow = _displacement(env, _act(type=A.SLIDE, direction=4, speed=0), friction=0.55, mass=0.15)
    d_fast = _displacement(env, _act(type=A.SLIDE, direction=4, speed=3), friction=0.55, mass=0.15)
    push = env.config.slide_align_distance + env.config.slide_contact_stroke  # moved with the pusher
    assert d_fast - push > 3.0 * (d_slow - push), (d_slow, d_fast)  # (0.85 / 0.4)^2 = 4.5 for the free slide


def test_slide_distance_nearly_independent_of_mass(env):
    slide = _act(type=A.SLIDE, direction=4, speed=2)
    d_light = _displacement(env, slide, mass=0.11, friction=0.55)
    d_heavy = _displacement(env, slide, mass=0.20, friction=0.55)
    assert abs(d_light - d_heavy) < 0.1 * (d_light + d_heavy) / 2, (d_light, d_heavy)


def test_heavier_object_moves_less_after_collision(env):
    for side in (0, 1):
        collide = _act(type=A.COLLIDE, side=side)
        d_light = _displacement(env, collide, mass=0.11, friction=0.5)
        d_heavy = _displacement(env, collide, mass=0.20, friction=0.5)
        assert d_light > 1.1 * d_heavy > 0.005, (side, d_light, d_heavy)


def test_slow_push_moves_object_about_the_pusher_travel(env):
    e = make_env("slow_push", seed=0, **SMALL)
    try:
        d = _displacement(e, _act(type=A.SLOW_PUSH, direction=6), mass=0.15, friction=0.55)
        assert abs(d - e.config.slow_push_distance) < 0.3 * e.config.slow_push_distance, d
    finally:
        e.close()


# ---------------------------------------------------------------- flow
def _hit_rate(seg0, seg1, flow):
    h, w = seg0.shape
    rows, cols = torch.nonzero(seg0 > 0, as_tuple=True)
    c2 = (cols.float() + flow[0, rows, cols]).round().long()
    r2 = (rows.float() + flow[1, rows, cols]).round().long()
    inside = (c2 >= 0) & (c2 < w) & (r2 >= 0) & (r2 < h)
    return float((seg1[r2[inside], c2[inside]] == seg0[rows[inside], cols[inside]]).float().mean())


def test_flow_maps_object_pixels_onto_the_object_at_t_plus_1(env):
    e = make_env("slide_collide", seed=0, **dict(SMALL, resolution=64))
    try:
        policy = BalancedRandomPolicy(e.config, seed=5)
        e.set_seed(5)
        policy.set_seed(5)
        r = e.rollout(6, policy)
    finally:
        e.close()
    checked = 0
    for t in range(6):
        seg0, seg1 = r[t][keys.SEGMENTATION], r[t]["next", keys.SEGMENTATION]
        flow = r[t]["next", keys.FLOW]
        assert flow[:, seg0 == 0].abs().max() == 0
        if flow[:, seg0 > 0].norm(dim=0).median() < 3.0:
            continue  # barely moved
        exact = _hit_rate(seg0, seg1, flow)
        assert exact > 0.85, (t, exact)  # 0.895 seen at one step: pixels on the silhouette rim round off it
        assert exact > _hit_rate(seg0, seg1, -flow) + 0.3  # a wrong flow lands elsewhere
        checked += 1
    assert checked >= 2


# ---------------------------------------------------------------- determinism
def test_same_seed_same_rollout_in_fresh_envs(env):
    """A freshly built env gives the same rollout for a seed, whatever else the process ran.

    (An env that ran other episodes first may differ at the 1e-5 m level: PhysX keeps internal
    caches; the collector therefore builds a fresh scene per chunk of sequences.)"""
    def run(e, seed):
        p = BalancedRandomPolicy(e.config, seed=seed)
        e.set_seed(seed)
        return e.rollout(3, p)

    env.rollout(3)  # the session env has run other episodes: must not matter to fresh envs
    outs = []
    for _ in range(2):
        fresh = make_env("slide_collide", seed=0, **SMALL)
        try:
            outs.append(run(fresh, 12))
        finally:
            fresh.close()
    a, b = outs
    for key in a.keys(True, True):
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=lambda m: f"{key}: {m}")
    assert a[keys.ACTION_VECTOR].abs().sum() > 0


# ---------------------------------------------------------------- bad input
def test_action_not_offered_raises(env):
    e = make_env("slide", seed=0, **SMALL)
    try:
        td = e.reset()
        with pytest.raises(ValueError, match="not offered"):
            e.step(td.update(_act(type=A.COLLIDE)))
    finally:
        e.close()


def test_object_out_of_range_raises(env):
    td = env.reset()
    with pytest.raises(ValueError, match="object 2 out of range"):
        env.step(td.update(_act(object=2)))


@pytest.mark.parametrize("field,value,match", [
    ("num_objects", 5, "num_objects"), ("num_objects", 0, "num_objects"), ("resolution", 8, "resolution"),
    ("property_sampler", "gold", "property_sampler"), ("interactions", ["fly"], "interactions"),
    ("slide_speeds", [1.0], "slide_speeds"),
])
def test_bad_config_raises_naming_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        TaskConfig(**{field: value})


def test_make_env_rejects_unknown_names():
    with pytest.raises(ValueError, match="unknown env config field.*resolutoin"):
        make_env("slide_collide", resolutoin=32)
    with pytest.raises(ValueError, match="unknown env 'nope'.*slide_collide"):
        make_env("nope")


def test_out_of_workspace_flag(env):
    env.set_seed(2)
    td = env.reset()
    assert td[OUT_OF_WORKSPACE].item() is False
    env.task.set_properties(0, friction=0.4)
    # push hard towards the nearest border repeatedly: it must eventually be flagged
    flagged = False
    for _ in range(6):
        td = env.step(td.update(_act(type=A.SLIDE, direction=0, speed=3)))["next"].clone()
        flagged |= td[OUT_OF_WORKSPACE].item()
    assert flagged


def test_gymnasium_make(env):
    g = gym.make(ENV_ID, task_config=dict(SMALL), obs_mode="depth+segmentation")
    try:
        obs, _ = g.reset(seed=0)
        assert obs["sensor_data"]["cam"]["depth"].shape[-3:-1] == (32, 32)
        obs, *_ = g.step(np.array([0, 0, 3, 1, 0]))
        # the default task offers slide (0) and collide (1) on one object
        assert g.action_space.nvec.tolist() == [2, 1, 16, 4, 2] and g.action_space.start.tolist() == [0] * 5
    finally:
        g.close()


@pytest.mark.parametrize("flat", [True, False])
def test_a_state_set_back_replays_the_same_interaction(env, flat):
    """ManiSkill's state round trip, flat (``set_state(get_state())``) and as a dict: an
    interaction from a state set back gives the same poses as from the state itself."""
    g = gym.make(ENV_ID, task_config=dict(SMALL), obs_mode="state_dict")
    try:
        g.reset(seed=0)
        u = g.unwrapped
        state = u.get_state() if flat else u.get_state_dict()
        for action in (np.array([0, 0, 3, 2, 0]), np.array([1, 0, 5, 1, 1])):  # a slide, then a collision
            g.step(action)
            after = u.object_poses().copy()
            u.set_state(state) if flat else u.set_state_dict(state)
            np.testing.assert_allclose(u.get_state(), state if flat else u.get_state(), atol=0)
            g.step(action)
            np.testing.assert_array_equal(u.object_poses(), after)
            state = u.get_state() if flat else u.get_state_dict()
    finally:
        g.close()


@pytest.mark.parametrize("interactions, start", [(("slide", "collide"), 0), (("collide",), 1), (("slow_push", "collide"), 1)])
def test_every_sampled_gym_action_is_valid(env, interactions, start):
    g = gym.make(ENV_ID, task_config=dict(SMALL, interactions=interactions, num_objects=2), obs_mode="none")
    try:
        g.reset(seed=0)
        g.action_space.seed(0)
        assert g.action_space.start[0] == start and g.action_space.nvec[1] == 2
        for _ in range(12):
            g.step(g.action_space.sample())  # raises on an invalid action
    finally:
        g.close()


def test_sequences_end_with_truncated(env):
    e = make_env("slide_collide", seed=0, max_steps=3, **SMALL)
    try:
        td = e.rollout(10, BalancedRandomPolicy(e.config), break_when_any_done=True)
        assert td.shape == (3,)
        assert td["next", keys.TRUNCATED].squeeze(-1).tolist() == [False, False, True]
        assert td["next", keys.DONE].squeeze(-1).tolist() == [False, False, True]
        counts = td["next", keys.INTERACTION_COUNTS][-1]
        assert counts.sum() == 3 and counts[td[keys.ACTION, "type"][0], 0] >= 1
    finally:
        e.close()
    assert make_env("slide", **SMALL).max_steps == 9  # the config's steps_per_sequence by default


def test_crowded_scenes_are_placed_without_overlap():
    """4 objects in the 2-object start box: a scene that finds no free spot starts again."""
    import numpy as np

    from densephys.envs import load_env_config
    from densephys.envs.task import DensePhysTask

    from ..conftest import SMALL

    task = DensePhysTask(task_config=load_env_config("two_objects", num_objects=4, shape_split="test", **SMALL),
                         obs_mode="none")
    try:
        for seed in range(40):
            task.reset(seed=seed)
            p = task.object_poses()[:4, :2]
            r = np.array([task.shapes[k].radius for k in task.physics()["shape_id"][:4]])
            for i in range(4):
                for j in range(i):
                    assert np.linalg.norm(p[i] - p[j]) > r[i] + r[j], (seed, i, j)
    finally:
        task.close()
