"""InformationSeekingPolicy with the learned belief (R_p's decoders): in a torchrl rollout, its
state and the model's memory in the tensordict; the belief it samples is the decoders'."""

import numpy as np
import pytest
import torch

from densephys import keys
from densephys.envs.properties import NUM_BINS


class _Known:
    def __init__(self, p):
        self.p = np.asarray(p, np.float64)

    def predict_proba(self, x):
        return self.p[None]


def _learned(pf, pm):
    from densephys.analysis.learned_belief import LearnedBelief
    from densephys.models import DensePhysNet

    torch.manual_seed(0)
    model = DensePhysNet(channels=8, num_res_blocks=2, image_size=(32, 32), memory="warp_mean")
    return LearnedBelief(model, {0: {"friction": _Known(pf), "mass": _Known(pm)}}, pool=2,
                         action_dim=model.config.action_dim)


def test_a_rollout_with_the_learned_belief_carries_its_state_and_the_models_memory(env):
    from torchrl.envs import Compose, TransformedEnv

    from densephys.policies import InformationSeekingPolicy

    rng = np.random.default_rng(1)
    pf, pm = rng.dirichlet(np.ones(NUM_BINS)), rng.dirichlet(np.ones(NUM_BINS))
    learned = _learned(pf, pm)
    policy = InformationSeekingPolicy(env.task, num_candidates=3, num_samples=3, seed=0, learned=learned)
    tenv = TransformedEnv(env, Compose(policy.make_tensordict_primer(), learned.make_tensordict_primer(32, 32)))
    env.set_seed(5)
    roll = tenv.rollout(3, policy, break_when_any_done=False)
    state = roll[keys.NEXT, keys.OBSERVER_STATE]
    assert state["steps"].reshape(-1).tolist() == [0, 1, 2]
    # the belief it sampled at every step is the decoders' product (fixed probabilities here)
    np.testing.assert_allclose(state["log_belief"].exp().numpy(), np.broadcast_to(np.outer(pf, pm), (3, 30, 30)),
                               rtol=1e-12)
    # the memory passes from ("next", state) to the root, advanced on every executed action
    mem = roll[keys.NEXT, keys.MODEL_STATE]
    assert torch.equal(roll[keys.MODEL_STATE][1:], mem[:-1]) and mem.abs().sum() > 0
    # the scene is restored after every what-if: replaying the actions gives the same poses
    env.set_seed(5)
    td = env.reset()
    for t in range(3):
        td.set(keys.ACTION, roll[t][keys.ACTION].clone())
        td = env.step(td)
        np.testing.assert_array_equal(td[keys.NEXT, keys.OBJECT_POSE].numpy(), roll[t][keys.NEXT, keys.OBJECT_POSE].numpy())
        td = td[keys.NEXT].clone()


def test_a_certain_learned_belief_has_nothing_to_learn_so_the_first_candidate_wins(env):
    from densephys.policies import InformationSeekingPolicy

    learned = _learned(np.eye(NUM_BINS)[3], np.eye(NUM_BINS)[20])
    policy = InformationSeekingPolicy(env.task, num_candidates=4, num_samples=4, seed=0, learned=learned)
    env.set_seed(2)
    td = policy(env.reset())
    assert policy.last_gains == [0.0] * len(policy.last_gains)  # every sample is (3, 20): equal outcomes
    cands = InformationSeekingPolicy(env.task, num_candidates=4, num_samples=4, seed=0).candidates(
        td.get(keys.OBJECT_POSE)[0, :2])
    assert {n: int(td["action", n]) for n in cands[0]} == cands[0]


@pytest.mark.parametrize("kw, name", [(dict(num_candidates=0), "num_candidates"), (dict(num_samples=0), "num_samples")])
def test_bad_counts_are_refused_with_a_learned_belief_too(env, kw, name):
    from densephys.policies import InformationSeekingPolicy

    with pytest.raises(ValueError, match=f"{name} must be an integer >= 1, got 0"):
        InformationSeekingPolicy(env.task, learned=_learned(np.ones(30), np.ones(30)), **kw)
