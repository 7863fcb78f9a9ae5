import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, TransformedEnv

from densephys import actions as A
from densephys import keys
from densephys.camera import Camera
from densephys.envs import SlideTarget, sample_target
from densephys.models import DensePhysNet, build_model
from densephys.policies.exploration import BalancedRandomPolicy
from densephys.policies.planners import (NUM_CANDIDATES, ExploreThenPlan, FlowPlanner, InversePlanner,
                                         PushNetPlanner, SimulatedPlanner, slide_candidates)

H = 32
Z_CAM = 0.7
FX = 40.0
# a top-down camera 0.7 m above the origin, image up = world +y (OpenCV: world -> camera)
CAMERA = Camera(np.array([[FX, 0, H / 2], [0, FX, H / 2], [0, 0, 1]]),
                np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, Z_CAM]]))


class ShiftModel(TensorDictModuleBase):
    """A stub world model: every pixel moves by (speed + 1) * 2 px towards the slide's direction."""

    in_keys = [keys.DEPTH, keys.ACTION_VECTOR]
    out_keys = [keys.PRED_FLOW]

    def forward(self, td):
        fields = action_fields(td.get(keys.ACTION_VECTOR))
        du, dv = shift_pixels(fields["direction"], fields["speed"])
        flow = torch.stack([du, dv], -1)[..., :, None, None].expand(*td.batch_size, 2, H, H)
        td.set(keys.PRED_FLOW, flow.float())
        return td


def action_fields(vec):
    from densephys.models.baselines import action_targets

    return action_targets(vec)


def shift_pixels(direction, speed):
    ang = direction.double() * 2 * math.pi / A.NUM_DIRECTIONS
    r = (speed.double() + 1) * 2.0
    return r * torch.cos(ang), -r * torch.sin(ang)  # world +y is image up (rows decrease)


def object_td(col=12, row=18, depth=0.67):
    d = torch.full((1, 1, H, H), Z_CAM)
    seg = torch.zeros(1, H, H, dtype=torch.uint8)
    d[0, 0, row - 2:row + 2, col - 2:col + 2] = depth
    seg[0, row - 2:row + 2, col - 2:col + 2] = 1
    return TensorDict({keys.DEPTH: d, keys.SEGMENTATION: seg, keys.IS_INIT: torch.ones(1, 1, dtype=torch.bool)}, [1])


def test_flow_planner_picks_the_candidate_whose_known_outcome_is_nearest():
    planner = FlowPlanner(ShiftModel(), CAMERA, max_objects=4)
    td = object_td()
    # object centre in world by hand: pixel centre (12, 18) at depth 0.67 -> x = (12 - 16) z / f, y = -(18 - 16) z / f
    z = 0.67
    centre = np.array([(12 - 16) * z / FX, -(18 - 16) * z / FX])
    for j in (0, 7, 22, 63):
        du, dv = shift_pixels(torch.tensor(j // 4), torch.tensor(j % 4))
        end = centre + np.array([float(du) * z / FX, -float(dv) * z / FX])
        td.set(keys.TARGET, torch.tensor(end + 1e-4, dtype=torch.float32)[None])
        out = planner(td.clone())
        assert int(out["action", "direction"]) * 4 + int(out["action", "speed"]) == j
        assert int(out["action", "type"]) == A.SLIDE and int(out["action", "object"]) == 0
        np.testing.assert_allclose(out[keys.PLANNED_POSITION][0].numpy(), end, atol=1e-5)
        assert torch.equal(out[keys.ACTION_VECTOR], A.encode_action(out["action"], td[keys.SEGMENTATION], 4))


def test_planner_refuses_a_missing_target():
    planner = FlowPlanner(ShiftModel(), CAMERA, max_objects=4)
    with pytest.raises(KeyError, match="SlideTarget"):
        planner(object_td())
    td = object_td()
    td.set(keys.TARGET, torch.full((1, 2), float("nan")))
    with pytest.raises(ValueError, match="set_target"):
        planner(td)


@pytest.mark.parametrize("extra", ["none", "previous_depth", "observed_flow"])
def test_step_candidates_equals_one_step_per_candidate(extra):
    torch.manual_seed(0)
    net = DensePhysNet(channels=8, num_res_blocks=1, image_size=(H, H), norm="group", downsample=2,
                       previous_depth=extra == "previous_depth", observed_flow=extra == "observed_flow").eval()
    depth = torch.rand(2, 1, H, H) * 0.05 + 0.65
    state = torch.randn(2, *net.state_shape())
    observed = 3 * torch.randn(2, 2, H, H)
    vecs = torch.rand(2, 5, A.ACTION_VECTOR_DIM)
    flows = net.step_candidates(depth, vecs, state, observed_flow=observed)
    with torch.no_grad():
        for k in range(5):
            one = net.step(depth, vecs[:, k], state, observed_flow=observed).flow
            torch.testing.assert_close(flows[:, k], one, rtol=1e-4, atol=1e-5)


def test_flow_planner_fast_path_equals_the_generic_step():
    torch.manual_seed(1)
    net = DensePhysNet(channels=8, num_res_blocks=1, image_size=(H, H), norm="group", observed_flow=True).eval()

    class Hidden(TensorDictModuleBase):  # the same model without step_candidates
        in_keys, out_keys = net.in_keys, net.out_keys

        def forward(self, td):
            return net(td)

    td = object_td()
    td.set(keys.MODEL_STATE, torch.randn(1, *net.state_shape()))
    td.set(keys.IS_INIT, torch.zeros(1, 1, dtype=torch.bool))
    td.set(keys.FLOW, 3 * torch.randn(1, 2, H, H))  # the observed motion, passed on by both paths
    planner = FlowPlanner(net, CAMERA, 4)
    assert keys.FLOW in planner.in_keys
    fast = planner.predicted_ends(td)
    slow = FlowPlanner(Hidden(), CAMERA, 4).predicted_ends(td)
    torch.testing.assert_close(fast, slow, rtol=1e-4, atol=1e-6)
    without = planner.predicted_ends(td.clone().set(keys.FLOW, torch.zeros(1, 2, H, H)))
    assert not torch.allclose(fast, without)


class FixedInverse(torch.nn.Module):
    def features_and_logits(self, depth, goal):
        n = depth.shape[0]
        logits = {"type": torch.zeros(n, 3), "direction": torch.zeros(n, 16), "speed": torch.zeros(n, 4),
                  "side": torch.zeros(n, 2)}
        logits["direction"][:, 5] = 3.0
        logits["speed"][:, 2] = 1.0
        return None, logits


def test_inverse_planner_takes_the_most_probable_slide():
    td = object_td()
    td.set(keys.TARGET, torch.zeros(1, 2))
    td.set(keys.GOAL_DEPTH, td[keys.DEPTH].clone())
    out = InversePlanner(FixedInverse(), 4)(td)
    assert (int(out["action", "direction"]), int(out["action", "speed"])) == (5, 2)
    assert torch.isnan(out[keys.PLANNED_POSITION]).all()


def test_slide_candidates_cover_every_direction_and_speed_once():
    c = slide_candidates((2,), slot=1)
    assert c.batch_size == (2, NUM_CANDIDATES)
    pairs = {(int(d), int(s)) for d, s in zip(c["direction"][0], c["speed"][0])}
    assert len(pairs) == 64 and (c["type"] == A.SLIDE).all() and (c["object"] == 1).all()


def test_sample_target_is_in_the_disc_and_the_workspace():
    rng = np.random.default_rng(0)
    pts = np.array([sample_target(rng, [0.1, -0.1], 0.1, 0.15) for _ in range(500)])
    assert (np.linalg.norm(pts - [0.1, -0.1], axis=1) <= 0.1 + 1e-12).all()
    assert (np.abs(pts) <= 0.14 + 1e-12).all()
    # uniform in the disc where it is inside: the mean distance of a full disc is 2R/3
    full = np.array([sample_target(rng, [0.0, 0.0], 0.09, 0.15) for _ in range(2000)])
    assert np.linalg.norm(full, axis=1).mean() == pytest.approx(0.06, abs=0.003)
    with pytest.raises(ValueError, match="radius"):
        sample_target(rng, [0, 0], 0.0, 0.15)


# ---------------------------------------------------------------- in the env
@pytest.fixture(scope="module")
def target_env(env):
    return TransformedEnv(env, SlideTarget())


def test_goal_image_shows_the_object_at_the_target_and_restores_the_scene(target_env):
    env = target_env
    env.set_seed(5)
    td = env.reset()
    cam = Camera.from_info(env.base_env.camera_info())
    before = env.base_env.task.object_poses().copy()
    here = cam.object_positions(td[keys.DEPTH], td[keys.SEGMENTATION] == 1)
    assert np.linalg.norm(here.numpy() - before[0, :2]) < 0.004  # silhouette vs true centre, 32x32
    env.transform.set_target([0.04, -0.05])
    td = env.transform.observe(td)
    goal = cam.object_positions(td[keys.GOAL_DEPTH], td[keys.GOAL_SEGMENTATION] == 1)
    assert np.linalg.norm(goal.numpy() - [0.04, -0.05]) < 0.004
    np.testing.assert_array_equal(env.base_env.task.object_poses(), before)
    assert torch.isnan(env.reset()[keys.TARGET]).all()  # a reset clears it


def test_simulated_planner_with_true_properties_lands_where_it_simulated(target_env):
    env = target_env
    env.set_seed(11)
    td = env.reset()
    env.transform.set_target([0.0, 0.0])
    td = env.transform.observe(td)
    planner = SimulatedPlanner(env.base_env.task, "true")
    ends = planner.simulated_ends()
    td = planner(td)
    idx = int(td["action", "direction"]) * 4 + int(td["action", "speed"])
    assert idx == int(ends.norm(dim=-1).argmin())
    out = env.step(td)
    reached = out["next", keys.OBJECT_POSE][0, :2].double()
    assert float((reached - td[keys.PLANNED_POSITION].double()).norm()) < 0.002
    prior = SimulatedPlanner(env.base_env.task, "prior").simulated_ends()
    assert prior.shape == (64, 2) and not torch.equal(prior, ends)


def test_explore_then_plan_in_a_rollout_carries_the_memory(target_env):
    env = target_env
    cfg = env.base_env.config
    torch.manual_seed(0)
    net = DensePhysNet(channels=8, num_res_blocks=1, image_size=(cfg.resolution,) * 2, norm="group").eval()
    planner = FlowPlanner(net, Camera.from_info(env.base_env.camera_info()), cfg.max_objects)
    target = SlideTarget()
    env = TransformedEnv(env.base_env, Compose(target, net.make_tensordict_primer()))
    env.set_seed(3)
    policy = ExploreThenPlan(BalancedRandomPolicy(cfg, seed=0), planner, explore_steps=2)

    class WithTarget(TensorDictModuleBase):  # the target is set once the exploration is over
        in_keys, out_keys = policy.in_keys, policy.out_keys

        def forward(self, td):
            if int(td[keys.INTERACTION_COUNTS].sum()) == 2:
                target.set_target([0.02, 0.03])
                target.observe(td)
            return policy(td)

    roll = env.rollout(3, WithTarget(), auto_reset=True, break_when_any_done=False)
    assert roll.batch_size == (3,)
    assert int(roll["action", "type"][2]) == A.SLIDE and torch.isfinite(roll[keys.PLANNED_POSITION][2]).all()
    # the memory written after each step is the one read at the next
    torch.testing.assert_close(roll["next", keys.MODEL_STATE][:-1], roll[keys.MODEL_STATE][1:])
    # ... and it is the model's own step on the executed actions
    with net.set_recurrent_mode(True), torch.no_grad():
        seq = net(roll.select(keys.DEPTH, keys.ACTION_VECTOR, keys.IS_INIT).clone()[None])
    torch.testing.assert_close(seq[keys.NEXT, keys.MODEL_STATE][0], roll["next", keys.MODEL_STATE], rtol=1e-4, atol=1e-5)


def test_push_net_planner_history_is_the_model_roll(target_env):
    env = target_env
    cfg = env.base_env.config
    torch.manual_seed(0)
    model, _ = build_model("pushnet", {"channels": 4, "hidden": 8})
    model.eval()
    planner = PushNetPlanner(model, cfg.max_objects)
    env = TransformedEnv(env.base_env, Compose(SlideTarget(), planner.make_tensordict_primer(cfg.resolution, cfg.resolution)))
    env.set_seed(4)
    explore = BalancedRandomPolicy(cfg, seed=1)
    policy = ExploreThenPlan(explore, planner, explore_steps=3)
    roll = env.rollout(3, policy, auto_reset=True, break_when_any_done=False)
    with torch.no_grad():
        _, _, h_prev, h = model._roll(roll.clone()[None])
        # the history after the three exploration steps, as the planner folds it in at step 4
        last = roll[-1]["next"].clone()
        last.set(keys.PUSHNET_STATE, roll[-1]["next", keys.PUSHNET_STATE])
        h4, _ = planner._history(last[None])
    torch.testing.assert_close(roll["next", keys.PUSHNET_STATE, "h"][1:], h[0, :-1], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(h4[0], h[0, -1], rtol=1e-4, atol=1e-5)


def test_planner_in_a_collector_with_targets_drawn_at_reset(env):
    from torchrl.collectors import Collector

    cfg = env.config
    torch.manual_seed(0)
    net = DensePhysNet(channels=8, num_res_blocks=1, image_size=(cfg.resolution,) * 2, norm="group").eval()
    planner = FlowPlanner(net, Camera.from_info(env.camera_info()), cfg.max_objects)
    tenv = TransformedEnv(env, Compose(SlideTarget(radius=0.08, seed=0), net.make_tensordict_primer()))
    policy = ExploreThenPlan(BalancedRandomPolicy(cfg, seed=0), planner, explore_steps=1)
    collector = Collector(tenv, policy, frames_per_batch=4, total_frames=8)  # not run to its end: that closes the env
    batch = next(iter(collector))
    collector.shutdown(close_env=False)  # the env is the session's, shared with other tests
    assert batch.numel() == 4
    target = batch[keys.TARGET].reshape(-1, 2)
    assert torch.isfinite(target).all() and (target.abs() <= cfg.workspace_half).all()
    steps = batch[keys.INTERACTION_COUNTS].flatten(-2).sum(-1).reshape(-1)
    types = batch["action", "type"].reshape(-1)
    assert (types[steps >= 1] == A.SLIDE).all()  # planned slides after the exploration step
