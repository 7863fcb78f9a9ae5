"""What-if supervision at collection (issue 33): K other interactions simulated from each state."""

import pytest
import torch

from densephys import keys
from densephys.actions import FIELD_NAMES
from densephys.envs import make_env
from densephys.policies import BalancedRandomPolicy
from tests.conftest import SMALL

K = 3


@pytest.fixture(scope="module")
def wi_env(env):  # ``env`` keeps one scene alive: no second shader compile
    e = make_env("slide_collide", seed=0, what_if_actions=K, **SMALL)
    yield e
    e.close()


def _action(fields: torch.Tensor) -> torch.Tensor:
    from tensordict import TensorDict

    return TensorDict({keys.ACTION: {f: fields[i].clone() for i, f in enumerate(FIELD_NAMES)}}, batch_size=[])


def test_rollout_carries_k_what_ifs(wi_env):
    td = wi_env.rollout(3, BalancedRandomPolicy(wi_env.config), auto_reset=True)
    h = w = SMALL["resolution"]
    assert td.get(keys.NEXT_WHAT_IF_FLOW).shape == (3, K, 2, h, w)
    assert td.get(keys.NEXT_WHAT_IF_ACTION).shape == (3, K, 5)
    assert td.get(keys.NEXT_WHAT_IF_ACTION_VECTOR).shape[:2] == (3, K)
    # the what-ifs move the object (flow on its pixels), and the scene is as if they never ran:
    # the executed flow is that of a rollout of the same actions in an env without what-ifs
    assert td.get(keys.NEXT_WHAT_IF_FLOW).abs().amax((-1, -2, -3)).min() > 0.5
    plain = make_env("slide_collide", seed=0, **SMALL)
    try:
        plain.set_seed(0)
        wi_env.set_seed(0)
        pa, pb = BalancedRandomPolicy(wi_env.config), BalancedRandomPolicy(plain.config)
        pa.set_seed(5)
        pb.set_seed(5)
        a = wi_env.rollout(3, pa, auto_reset=True)
        b = plain.rollout(3, pb, auto_reset=True)
    finally:
        plain.close()
    assert torch.equal(a.get(keys.NEXT_FLOW), b.get(keys.NEXT_FLOW))
    assert torch.equal(a.get((keys.NEXT, keys.OBJECT_POSE)), b.get((keys.NEXT, keys.OBJECT_POSE)))


def test_what_if_flow_equals_the_same_action_executed(wi_env):
    """Each stored what-if flow is bit for bit the flow of that action executed from that state."""
    wi_env.set_seed(11)
    td = wi_env.reset()
    step = wi_env.step(td.update(_action(torch.tensor([0, 0, 3, 2, 0]))))
    flows, acts = step.get(keys.NEXT_WHAT_IF_FLOW), step.get(keys.NEXT_WHAT_IF_ACTION)
    for j in range(K):
        wi_env.set_seed(11)
        replay = wi_env.step(wi_env.reset().update(_action(acts[j])))
        assert torch.equal(replay.get(keys.NEXT_FLOW), flows[j]), f"what-if {j} ({acts[j].tolist()})"


def test_what_if_actions_are_valid_and_vary(wi_env):
    wi_env.set_seed(3)
    wi_env.reset()
    drawn = torch.tensor([[a[f] for f in FIELD_NAMES] for _ in range(20) for a in wi_env.sample_what_if_actions()])
    assert set(drawn[:, 0].tolist()) == {0, 1}  # slide and collide, the interactions offered
    for a in drawn[:10].tolist():
        wi_env.task.parse_action(a)  # raises if invalid
    wi_env.set_seed(3)
    wi_env.reset()
    again = torch.tensor([[a[f] for f in FIELD_NAMES] for _ in range(20) for a in wi_env.sample_what_if_actions()])
    assert torch.equal(drawn, again)  # seeded by the episode


@pytest.mark.parametrize("value", [-1, 1.5, True])
def test_bad_what_if_count_is_refused(value):
    from densephys.envs.config import TaskConfig

    with pytest.raises(ValueError, match="what_if_actions"):
        TaskConfig(what_if_actions=value)
