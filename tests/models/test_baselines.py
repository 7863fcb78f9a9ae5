import pytest
import torch
from tensordict import TensorDict

from densephys import keys
from densephys import actions as A
from densephys.models import DensePhysNet
from densephys.models.baselines import ForwardModel, InverseModel, PushNetModel, action_targets

B, T, H = 3, 4, 16


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny convolutions: threads only add overhead
    yield
    torch.set_num_threads(n)


def _batch(seed=0):
    g = torch.Generator().manual_seed(seed)
    depth = 0.7 - 0.04 * torch.rand(B, T, 1, H, H, generator=g)
    seg = (torch.rand(B, T, H, H, generator=g) > 0.7).to(torch.uint8)
    types = torch.randint(0, 2, (B, T), generator=g)
    act = TensorDict({"type": types, "object": torch.zeros(B, T, dtype=torch.long),
                      "direction": torch.randint(0, 16, (B, T), generator=g), "speed": torch.randint(0, 4, (B, T), generator=g),
                      "side": torch.randint(0, 2, (B, T), generator=g)}, [B, T])
    is_init = torch.zeros(B, T, 1, dtype=torch.bool)
    is_init[:, 0] = True
    return TensorDict({
        keys.DEPTH: depth, keys.SEGMENTATION: seg, keys.ACTION_VECTOR: A.encode_action(act, seg, 1), keys.IS_INIT: is_init,
        keys.NEXT: {keys.DEPTH: depth.roll(-1, 1), keys.SEGMENTATION: seg.roll(-1, 1),
                    keys.FLOW: torch.randn(B, T, 2, H, H, generator=g)},
    }, [B, T])


def test_action_targets_invert_the_encoding():
    td = _batch()
    tgt = action_targets(td[keys.ACTION_VECTOR])
    assert tgt["type"].max() <= 1 and tgt["direction"].shape == (B, T)


def test_forward_model_has_no_memory():
    torch.manual_seed(0)
    fwd = ForwardModel(channels=8, num_res_blocks=1, image_size=(H, H)).eval()
    td = _batch()
    with fwd.set_recurrent_mode(True):
        out = fwd(td.clone())
    # each step equals a fresh single step: no information from the past
    for t in range(T):
        one = fwd(td[:, t].clone().set(keys.IS_INIT, torch.ones(B, 1, dtype=torch.bool)))
        torch.testing.assert_close(out[:, t][keys.R_P], one[keys.R_P])
    # whereas DensePhysNet with the same weights does remember
    dpn = DensePhysNet(channels=8, num_res_blocks=1, image_size=(H, H)).eval()
    dpn.load_state_dict(fwd.state_dict())
    with dpn.set_recurrent_mode(True):
        mem = dpn(td.clone())
    assert not torch.allclose(mem[:, 2][keys.R_P], out[:, 2][keys.R_P])
    # nor may it be given the last interaction through an input
    for name in ("observed_flow", "previous_depth"):
        with pytest.raises(ValueError, match=f"single-step: model.{name}=true"):
            ForwardModel(channels=8, num_res_blocks=1, image_size=(H, H), **{name: True})


def _fits(model, td, steps=60):
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(steps):
        loss, _ = model.training_loss(td.clone())
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first if first is not None else float(loss.detach())
    return first, float(loss.detach())


def test_inverse_model_outputs_and_fits():
    torch.manual_seed(0)
    m = InverseModel(channels=8, downsample=1)
    td = _batch()
    out = m(td.clone())
    assert out[keys.R_P].shape == (B, T, 8, H, H)
    assert out[keys.ACTION_LOGITS, "direction"].shape == (B, T, 16)
    first, last = _fits(m, td)
    assert last < 0.5 * first


def test_pushnet_state_resets_and_fits():
    torch.manual_seed(0)
    m = PushNetModel(channels=8, hidden=16, downsample=1).eval()  # eval: BN statistics fixed
    td = _batch()
    out = m(td.clone())
    assert out[keys.R_P].shape == (B, T, 16)
    # a reset at t=2 makes step 2 independent of steps 0-1
    td2 = td.clone()
    td2[keys.IS_INIT][:, 2] = True
    other = td2.clone()
    other[keys.SEGMENTATION][:, :2] = 1 - other[keys.SEGMENTATION][:, :2]
    a, b = m(td2.clone())[keys.R_P], m(other.clone())[keys.R_P]
    torch.testing.assert_close(a[:, 2:], b[:, 2:])
    assert not torch.allclose(a[:, 1], b[:, 1])
    first, last = _fits(m.train(), td)
    assert last < 0.7 * first


def test_action_targets_invert_encode_action_exactly():
    """Every (type, direction, speed, side): the fields that apply come back; the others are 0."""
    import itertools

    combos = list(itertools.product(range(A.NUM_TYPES), range(A.NUM_DIRECTIONS), range(A.NUM_SPEEDS), range(A.NUM_SIDES)))
    t, d, s, side = (torch.tensor(c) for c in zip(*combos))
    act = TensorDict({"type": t, "object": torch.zeros_like(t), "direction": d, "speed": s, "side": side},
                     batch_size=[len(combos)])
    seg = torch.zeros(len(combos), 8, 8, dtype=torch.uint8)
    out = action_targets(A.encode_action(act, seg, 1))
    pushes = (t == A.SLIDE) | (t == A.SLOW_PUSH)
    torch.testing.assert_close(out["type"], t)
    torch.testing.assert_close(out["direction"], torch.where(pushes, d, 0))
    torch.testing.assert_close(out["speed"], torch.where(t == A.SLIDE, s, 0))
    torch.testing.assert_close(out["side"], torch.where(t == A.COLLIDE, side, 0))
