import math

import torch
from tensordict import TensorDict

from densephys import actions as A
from densephys import keys
from densephys.envs import TaskConfig
from densephys.policies import BalancedRandomPolicy


def _obs(positions, res=16, is_init=False, counts=None):
    k = 4
    counts = torch.zeros(A.NUM_TYPES, k, dtype=torch.int64) if counts is None else counts
    pose = torch.zeros(k, 7)
    pose[: len(positions), :2] = torch.tensor(positions, dtype=torch.float32)
    pose[:, 3] = 1
    seg = torch.zeros(res, res, dtype=torch.uint8)
    for j in range(len(positions)):
        seg[j, j] = j + 1
    return TensorDict({keys.OBJECT_POSE: pose, keys.SEGMENTATION: seg, keys.IS_INIT: torch.tensor([is_init]),
                       keys.INTERACTION_COUNTS: counts}, [])


def test_pick_probabilities_follow_one_half_to_the_count():
    cfg = TaskConfig(num_objects=2)
    pol = BalancedRandomPolicy(cfg, seed=0)
    n = 6000
    hits = torch.zeros(2, 2)
    counts = torch.zeros(A.NUM_TYPES, 4, dtype=torch.int64)
    counts[A.SLIDE, :2] = torch.tensor([3, 0])
    counts[A.COLLIDE, :2] = torch.tensor([1, 0])
    counts[A.SLOW_PUSH] = 7  # not offered: ignored
    for _ in range(n):
        td = pol(_obs([(0.0, 0.0), (0.05, 0.05)], counts=counts))
        ti = cfg.interactions.index(A.INTERACTIONS[int(td[keys.ACTION_TYPE])])
        hits[ti, int(td[keys.ACTION_OBJECT])] += 1
    w = 0.5 ** torch.tensor([[3.0, 0.0], [1.0, 0.0]])
    expected = w / w.sum()
    assert (hits / n - expected).abs().max() < 0.02, (hits / n, expected)


def test_counts_come_from_the_env_restart_at_reset_and_stay_balanced(env):
    from densephys.envs import make_env

    from ..conftest import SMALL

    e = make_env("slide_collide", seed=0, max_steps=None, num_objects=2, **SMALL)
    try:
        td = e.rollout(40, BalancedRandomPolicy(e.config, seed=1))
        t, o = td[keys.ACTION_TYPE], td[keys.ACTION_OBJECT]
        mine = torch.zeros(A.NUM_TYPES, 4, dtype=torch.int64)
        for ti, oi in zip(t.tolist(), o.tolist()):
            mine[ti, oi] += 1
        torch.testing.assert_close(td["next", keys.INTERACTION_COUNTS][-1], mine)
        used = mine[[A.SLIDE, A.COLLIDE], :2]
        assert used.sum() == 40 and used.max() - used.min() <= 3  # (1/2)^a keeps all pairs close
        assert e.reset()[keys.INTERACTION_COUNTS].sum() == 0
    finally:
        e.close()


def test_same_actions_in_a_two_worker_parallel_env(env):
    """Two ParallelEnv workers with the same seed and policy seed act as one env does: the policy
    keeps no counts of its own, so nothing can diverge between copies."""
    from torchrl.envs import ParallelEnv

    from densephys.envs import DensePhysEnv, load_env_config

    from ..conftest import SMALL

    cfg = load_env_config("slide_collide", num_objects=2, **SMALL)
    single = DensePhysEnv(cfg, seed=5, max_steps=6)
    ref = single.rollout(6, BalancedRandomPolicy(cfg, seed=2))
    single.close()
    import functools

    par = ParallelEnv(2, functools.partial(DensePhysEnv, cfg, seed=5, max_steps=6), mp_start_method="spawn")
    try:
        pol = BalancedRandomPolicy(cfg, seed=2)
        out = par.rollout(6, pol)
        # the policy draws for both workers from one generator: worker 0 of step 0 sees the same
        # observation as the single env, and both workers' counts follow their own actions
        for w in range(2):
            mine = torch.zeros(A.NUM_TYPES, 4, dtype=torch.int64)
            for ti, oi in zip(out[keys.ACTION_TYPE][w].tolist(), out[keys.ACTION_OBJECT][w].tolist()):
                mine[ti, oi] += 1
            torch.testing.assert_close(out["next", keys.INTERACTION_COUNTS][w, -1], mine)
        torch.testing.assert_close(out[keys.DEPTH][:, 0], ref[keys.DEPTH][0].expand(2, *ref[keys.DEPTH].shape[1:]))
        assert out["next", keys.TRUNCATED][:, -1].all()
    finally:
        par.close()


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


def test_a_batch_draws_what_one_sample_at_a_time_draws():
    """The guard is computed for the whole batch at once; the draws keep the generator's order."""
    cfg = TaskConfig(num_objects=2)
    g = torch.Generator().manual_seed(0)
    obs = [_obs([tuple(x) for x in ((torch.rand(2, 2, generator=g) * 2 - 1) * 0.15).tolist()],
                counts=torch.randint(0, 3, (A.NUM_TYPES, 4), generator=g)) for _ in range(12)]
    one = BalancedRandomPolicy(cfg, seed=5)
    singles = [one(o.clone()) for o in obs]
    batched = BalancedRandomPolicy(cfg, seed=5)(torch.stack(obs))
    for name in A.FIELD_NAMES:
        assert batched["action", name].tolist() == [int(s["action", name]) for s in singles], name


def test_draws_are_pinned():
    """The policy's draws for fixed inputs and seed, pinned: datasets collected with a seed must
    stay the same across refactors (a change here changes every collected dataset)."""
    import hashlib

    g = torch.Generator().manual_seed(0)
    out = []
    for interactions in (("slide", "collide"), ("slow_push", "collide"), ("slide",)):
        cfg = TaskConfig(num_objects=3, interactions=interactions)
        pol = BalancedRandomPolicy(cfg, seed=3)
        for _ in range(100):
            pose = torch.zeros(4, 7)
            pose[:3, :2] = (torch.rand(3, 2, generator=g) * 2 - 1) * 0.15
            pose[:, 3] = 1
            counts = torch.randint(0, 3, (A.NUM_TYPES, 4), generator=g)
            td = TensorDict({keys.OBJECT_POSE: pose, keys.SEGMENTATION: torch.zeros(16, 16, dtype=torch.uint8),
                             keys.INTERACTION_COUNTS: counts}, [])
            td = pol(td)
            out.append(tuple(int(td["action", k]) for k in A.FIELD_NAMES))
    digest = hashlib.sha256(repr(out).encode()).hexdigest()[:16]
    assert digest == "bc32e0d7d75e6072", digest
