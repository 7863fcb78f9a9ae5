import math

import torch
from tensordict import TensorDict

from densephys import keys
from densephys.envs import TaskConfig
from densephys.envs import actions as A
from densephys.policies import BalancedRandomPolicy


def _obs(positions, res=16, is_init=False):
    k = 4
    pose = torch.zeros(k, 7)
    pose[: len(positions), :2] = torch.tensor(positions, dtype=torch.float32)
    pose[:, 3] = 1
    seg = torch.zeros(res, res, dtype=torch.uint8)
    for j in range(len(positions)):
        seg[j, j] = j + 1
    return TensorDict({keys.OBJECT_POSE: pose, keys.SEGMENTATION: seg, keys.IS_INIT: torch.tensor([is_init])}, [])


def test_pick_probabilities_follow_one_half_to_the_count():
    cfg = TaskConfig(num_objects=2)
    pol = BalancedRandomPolicy(cfg, seed=0)
    n = 6000
    hits = torch.zeros(2, 2)
    for _ in range(n):
        pol.counts = torch.tensor([[[3.0, 0.0], [1.0, 0.0]]])  # [batch, type, object]
        td = pol(_obs([(0.0, 0.0), (0.05, 0.05)]))
        ti = cfg.interactions.index(A.INTERACTIONS[int(td[keys.ACTION_TYPE])])
        hits[ti, int(td[keys.ACTION_OBJECT])] += 1
    w = 0.5 ** torch.tensor([[3.0, 0.0], [1.0, 0.0]])
    expected = w / w.sum()
    assert (hits / n - expected).abs().max() < 0.02, (hits / n, expected)


def test_counts_restart_at_is_init_and_stay_balanced():
    cfg = TaskConfig(num_objects=2)
    pol = BalancedRandomPolicy(cfg, seed=1)
    pol(_obs([(0.0, 0.0), (0.05, 0.0)], is_init=True))
    for _ in range(39):
        pol(_obs([(0.0, 0.0), (0.05, 0.0)]))
    c = pol.counts[0]
    assert c.sum() == 40 and c.max() - c.min() <= 3  # (1/2)^a keeps all pairs close; uniform would not
    pol(_obs([(0.0, 0.0), (0.05, 0.0)], is_init=True))
    assert pol.counts[0].sum() == 1


def test_parameters_keep_the_object_inside_the_workspace():
    cfg = TaskConfig(num_objects=1)
    pol = BalancedRandomPolicy(cfg, seed=2)
    lim = cfg.workspace_half - pol.margin
    x = 0.12  # near the +x border
    for _ in range(300):
        td = pol(_obs([(x, 0.0)], is_init=True))
        t = int(td[keys.ACTION_TYPE])
        if t == A.COLLIDE:
            assert int(td[keys.ACTION_SIDE]) == 1  # only the right striker pushes it back to -x
        else:
            ang = 2 * math.pi * int(td[keys.ACTION_DIRECTION]) / A.NUM_DIRECTIONS
            reach = pol.reach(t, int(td[keys.ACTION_SPEED]))
            assert abs(x + math.cos(ang) * reach) <= lim and abs(math.sin(ang) * reach) <= lim


def test_writes_the_encoded_action_vector():
    cfg = TaskConfig(num_objects=2)
    pol = BalancedRandomPolicy(cfg, seed=3)
    obs = _obs([(0.0, 0.0), (0.05, 0.0)], is_init=True)
    td = pol(obs)
    torch.testing.assert_close(td[keys.ACTION_VECTOR], A.encode_action(td[keys.ACTION], td[keys.SEGMENTATION], 4))
    assert td[keys.ACTION_VECTOR].shape == (A.ACTION_VECTOR_DIM,)


def test_only_offered_interactions_are_chosen():
    cfg = TaskConfig(num_objects=1, interactions=("slow_push",))
    pol = BalancedRandomPolicy(cfg, seed=4)
    types = {int(pol(_obs([(0.0, 0.0)]))[keys.ACTION_TYPE]) for _ in range(20)}
    assert types == {A.SLOW_PUSH}


def test_workspace_guard_holds_in_the_simulator(env):
    """The policy's guard against the physics, not against its own formula: objects of the lowest
    friction and mass of the range, near every border and corner, are acted on as the policy says
    and must end inside the workspace."""
    import numpy as np

    task = env.task
    policy = BalancedRandomPolicy(env.config, seed=3)
    half = env.config.workspace_half
    edge = half - 0.03
    starts = [(x, y) for x in (-edge, 0.0, edge) for y in (-edge, 0.0, edge) if (x, y) != (0.0, 0.0)]
    tried = 0
    for i, (x, y) in enumerate(starts):
        for rep in range(4):
            env.set_seed(100 + 10 * i + rep)
            td = env.reset()
            task.set_object_pose(0, (x, y), 0.3 * rep)
            task.set_properties(0, mass=0.11, friction=0.4)
            td.set(keys.OBJECT_POSE, torch.as_tensor(task.object_poses()))
            td.set(keys.IS_INIT, torch.tensor([rep == 0]))
            policy(td)
            a = {k: int(td.get((keys.ACTION, k))) for k in A.FIELD_NAMES}
            task.run_interaction(task.parse_action(a))
            p = np.asarray(task.object_poses()[0, :2])
            assert not task.out_of_workspace(), (x, y, a, p)
            tried += 1
    assert tried == 32
