"""densephys.analysis.diagnostics and the ``densephys.diagnose`` app: gate, memory swap, loss split,
the supervised bound's head per step."""

from __future__ import annotations

import pytest
import torch

import dataclasses
import math

from densephys.analysis.diagnostics import (
    _mean_replaced,
    gate_by_region,
    loss_split,
    memory_swap,
    property_head_by_step,
    region_masks,
)
from densephys.data.sequences import Sequences
from densephys.diagnose import main, parse
from densephys.models import DensePhysNet, DensePhysNetConfig

H = W = 16
N, T = 5, 3
CFG = DensePhysNetConfig(channels=8, num_res_blocks=1, action_hidden=(16,), predictor_channels=(8,), image_size=(H, W),
                         downsample=2, norm="group", memory="warp_mean", observed_flow=True)


def _sequences(seed: int = 0) -> Sequences:
    g = torch.Generator().manual_seed(seed)
    seg = torch.zeros(N, T, H, W, dtype=torch.uint8)
    seg[:, :, 4:10, 5:11] = 1
    flow = torch.randn(N, T, 2, H, W, generator=g) * (seg > 0).unsqueeze(2)
    is_init = torch.zeros(N, T, 1, dtype=torch.bool)
    is_init[:, 0] = True
    depth = 0.5 + 0.05 * torch.rand(N, T, 1, H, W, generator=g)
    labels = torch.randint(0, 30, (N, 1), generator=g)
    return Sequences(depth=depth, action=torch.rand(N, T, CFG.action_dim, generator=g), is_init=is_init, flow=flow,
                     segmentation=seg, next_depth=depth, next_segmentation=seg, mass_bin=labels, friction_bin=labels,
                     material=torch.zeros(N, 1, dtype=torch.long), index=torch.arange(N))


def _net(gate_bias: float | None = None) -> DensePhysNet:
    torch.manual_seed(0)
    net = DensePhysNet(CFG).eval()
    if gate_bias is not None:
        with torch.no_grad():
            net.aggregator.g.weight.zero_()
            net.aggregator.g.bias.fill_(gate_bias)
    return net


def test_region_masks_of_a_square():
    seg = torch.zeros(1, 12, 12, dtype=torch.uint8)
    seg[0, 2:9, 2:9] = 1  # 7x7 object
    m = region_masks(seg, ring=2)
    assert int(m["interior"].sum()) == 3 * 3  # 2 px eroded from each side
    assert int(m["ring"].sum()) == 11 * 11 - 3 * 3  # dilated by 2 (clipped at 0: rows 0..10) minus interior
    assert int(m["background"].sum()) == 144 - 11 * 11
    assert not (m["interior"] & m["ring"]).any() and not (m["ring"] & m["background"]).any()


def test_mean_replaced_removes_a_rigid_shift_exactly():
    seg = torch.zeros(2, 8, 8, dtype=torch.uint8)
    seg[:, 1:4, 1:4], seg[:, 5:7, 5:7] = 1, 2
    true = torch.randn(2, 2, 8, 8)
    pred = true + torch.tensor([1.5, -2.0]).view(1, 2, 1, 1) * (seg == 1).unsqueeze(1) \
        + torch.tensor([0.5, 0.5]).view(1, 2, 1, 1) * (seg == 2).unsqueeze(1)
    torch.testing.assert_close(_mean_replaced(pred, true, seg), true)


def test_gate_is_the_sigmoid_of_its_bias_on_every_cell():
    gate = gate_by_region(_net(gate_bias=0.7), _sequences(), batch_size=2)
    expected = float(torch.sigmoid(torch.tensor(0.7)))
    for region in ("object", "background"):
        assert gate[region] == pytest.approx([expected] * T, abs=1e-6)


def test_memory_swap_is_zero_when_the_gate_ignores_the_memory():
    data = _sequences()
    shut = memory_swap(_net(gate_bias=100.0), data, batch_size=2)  # gate 1: the memory never reaches R_p
    assert shut["swap_change"] == 0.0 and shut["swap_epe"] == shut["own_epe"]
    assert shut["zero_flow_epe"] > 0
    open_ = memory_swap(_net(gate_bias=-100.0), data, batch_size=2)  # gate 0: R_p is the memory
    assert open_["swap_change"] > 0


def test_loss_split_total_is_the_training_mse_and_the_shares_add_up():
    data, net = _sequences(), _net()
    split = loss_split(net, data, batch_size=2)
    td = data.training_input(slice(0, N))
    with torch.no_grad():
        _, stats = net.training_loss(td)
    assert split["mse"] == pytest.approx(float(stats["mse"]), rel=1e-5)
    assert sum(split["share"].values()) == pytest.approx(1.0)
    assert sum(split["pixels"].values()) == pytest.approx(1.0)
    assert 0.0 <= split["mse_mean_replaced"] <= split["mse"]


def test_the_property_head_per_step_is_the_priors_when_uniform_and_a_distance_when_certain():
    data = _sequences()
    torch.manual_seed(0)
    net = DensePhysNet(dataclasses.replace(CFG, property_head_weight=1.0)).eval()
    linear = net.property_head[-1]
    with torch.no_grad():
        linear.weight.zero_()
        linear.bias.zero_()
    y = data.friction_bin[:, 0].float()  # one object per sequence, the same bin for both properties here
    uniform_d_err = float(sum((torch.arange(30.0) - y[:, None]).abs().sum(1) / 30) / N)
    flat = property_head_by_step(net, data, batch_size=2)
    assert flat["objects"] == [N] * T
    for name in ("friction", "mass"):
        assert flat[f"{name}_ce"] == pytest.approx([math.log(30)] * T, rel=1e-6)
        assert flat[f"{name}_d_err"] == pytest.approx([uniform_d_err] * T, rel=1e-5)
    with torch.no_grad():  # all the probability on bin 7 (friction) and bin 20 (mass), whatever R_p holds
        linear.bias[7] = linear.bias[30 + 20] = 100.0
    sure = property_head_by_step(net, data, batch_size=2)
    assert sure["friction_d_err"] == pytest.approx([float((y - 7).abs().mean())] * T, abs=1e-4)
    assert sure["mass_d_err"] == pytest.approx([float((y - 20).abs().mean())] * T, abs=1e-4)
    with pytest.raises(ValueError, match="property_head_weight > 0"):
        property_head_by_step(_net(), data)


@pytest.mark.parametrize("args, match", [(["sequences=1", "run=x"], "sequences must be >= 2"),
                                         (["split=val", "run=x"], "split must be"),
                                         (["run=x", "colour=red"], "colour"),
                                         ([], "run")])
def test_bad_arguments_are_refused_naming_the_field(args, match):
    with pytest.raises(ValueError, match=match):
        parse(args)


def test_the_app_refuses_a_folder_without_a_checkpoint(tmp_path, capsys):
    assert main([f"run={tmp_path}"]) == 2
    assert "no checkpoint.pt" in capsys.readouterr().err


def test_evidence_share_of_a_memory_that_weighs_every_step_alike_is_the_plain_means():
    """With a constant confidence and no predicted motion (the memory stays in place), the evidence
    memory is the plain mean of the steps: step t's share is 1 / (t + 1) on every cell."""
    from densephys.analysis.diagnostics import evidence_share_by_region

    torch.manual_seed(0)
    net = DensePhysNet(dataclasses.replace(CFG, memory="evidence", push_input=True)).eval()
    with torch.no_grad():
        net.confidence.weight.zero_()
        net.confidence.bias.fill_(0.7)
        last = net.motion_predictor[-1]
        last = last if isinstance(last, torch.nn.Conv2d) else [m for m in last.modules() if isinstance(m, torch.nn.Conv2d)][-1]
        last.weight.zero_()
        if last.bias is not None:
            last.bias.zero_()
    share = evidence_share_by_region(net, _sequences(), batch_size=2)
    assert share["plain_mean"] == [1.0, 0.5, pytest.approx(1 / 3)]
    for region in ("object", "background"):
        assert share[region] == pytest.approx(share["plain_mean"], abs=1e-5)
    with pytest.raises(ValueError, match="memory='evidence'"):
        evidence_share_by_region(_net(), _sequences())



def _still_uniform_net(**changes) -> DensePhysNet:
    """An evidence memory of uniform confidence whose predicted flow is zero (its last conv zeroed), so nothing moves."""
    torch.manual_seed(0)
    net = DensePhysNet(dataclasses.replace(CFG, memory="evidence", evidence_confidence="uniform", push_input=True,
                                           **changes)).eval()
    with torch.no_grad():
        last = [m for m in net.motion_predictor.modules() if isinstance(m, torch.nn.Conv2d)][-1]
        last.weight.zero_()
        if last.bias is not None:
            last.bias.zero_()
    return net


def test_evidence_share_of_the_uniform_memory_is_the_plain_means():
    """evidence_confidence="uniform" has no confidence layer to read: every step weighs 1, so with no
    predicted motion the share is the plain mean's and the confidence 1 on every cell."""
    from densephys.analysis.diagnostics import evidence_share_by_region

    share = evidence_share_by_region(_still_uniform_net(), _sequences(), batch_size=2)
    for region in ("object", "background"):
        assert share[region] == pytest.approx(share["plain_mean"], abs=1e-5)
        assert share["confidence"][region] == pytest.approx([1.0] * T)

def test_evidence_share_by_kind_counts_only_the_channels_a_step_feeds():
    """evidence_by_kind with every interaction a collision: after the first step only the second half
    of the channels takes evidence, so the channel-averaged share is half the plain mean's and the
    confidence half of 1 (uniform)."""
    from densephys.actions import COLLIDE, NUM_TYPES, PUSH_INDICES
    from densephys.analysis.diagnostics import evidence_share_by_region

    net = _still_uniform_net(evidence_by_kind=True)
    seq = _sequences()
    action = torch.zeros_like(seq.action)
    action[..., PUSH_INDICES[:NUM_TYPES][COLLIDE]] = 1.0
    share = evidence_share_by_region(net, dataclasses.replace(seq, action=action), batch_size=2)
    expected = [1.0] + [0.5 / (t + 1) for t in range(1, T)]
    for region in ("object", "background"):
        assert share[region] == pytest.approx(expected, abs=1e-5)
        assert share["confidence"][region] == pytest.approx([1.0] + [0.5] * (T - 1))


def test_evidence_share_by_kind_is_defined_where_the_weight_moved_away():
    """evidence_by_kind with every interaction a push and the memory moved by the observed flow: the
    square leaves cells whose weight went with it, where the collision half is neither fed nor holds
    weight; its share there is 0 (not 0 / 0), so every step's share is a number in [0, 1]."""
    from densephys.actions import NUM_TYPES, PUSH_INDICES
    from densephys.analysis.diagnostics import evidence_share_by_region

    net = _still_uniform_net(evidence_by_kind=True, memory_motion="observed")
    seq = _moving_square()
    action = torch.zeros_like(seq.action)
    action[..., PUSH_INDICES[:NUM_TYPES][0]] = 1.0  # a push every step
    share = evidence_share_by_region(net, dataclasses.replace(seq, action=action), batch_size=2)
    for region in ("object", "background"):
        assert all(0.0 <= v <= 1.0 for v in share[region]), (region, share[region])
    assert share["object"][0] == pytest.approx(1.0)


def _moving_square(shift: int = 2) -> Sequences:
    """One 6x6 square per sequence moving ``shift`` input pixels right per step, with the observed
    flow of each step (the motion into it) on the square's previous position."""
    seq = _sequences()
    seg = torch.zeros(N, T, H, W, dtype=torch.uint8)
    flow = torch.zeros(N, T, 2, H, W)
    for t in range(T):
        seg[:, t, 4:10, 2 + shift * t:8 + shift * t] = 1
        if t:
            flow[:, t, 0, 4:10, 2 + shift * (t - 1):8 + shift * (t - 1)] = float(shift)
    return dataclasses.replace(seq, segmentation=seg, next_segmentation=seg, flow=flow)


def _constant_confidence_net(**changes) -> DensePhysNet:
    torch.manual_seed(0)
    net = DensePhysNet(dataclasses.replace(CFG, memory="evidence", push_input=True, **changes)).eval()
    with torch.no_grad():
        net.confidence.weight.zero_()
        net.confidence.bias.fill_(0.7)
    return net


def test_evidence_share_follows_an_object_moved_by_its_observed_flow():
    """Moved by the observed flow (``memory_motion="observed"``) an object's summed weight follows
    it cell for cell: with a constant confidence its share is the plain mean's and all of the earlier
    steps' weight is kept, though the square moves one feature cell per step."""
    from densephys.analysis.diagnostics import evidence_share_by_region

    net = _constant_confidence_net(memory_motion="observed")
    share = evidence_share_by_region(net, _moving_square(), batch_size=2)
    conf = math.log1p(math.exp(0.7)) + 1e-3
    assert share["object"] == pytest.approx(share["plain_mean"], abs=1e-5)
    assert share["confidence"]["object"] == pytest.approx([conf] * T, rel=1e-5)
    assert math.isnan(share["weight_kept"]["object"][0])
    assert share["weight_kept"]["object"][1:] == pytest.approx([1.0] * (T - 1), abs=1e-5)


def test_evidence_share_reads_the_weight_the_model_divides_by_under_observed_motion():
    """With ``memory_motion="observed"`` the memory a step returns is not moved yet, so its weight
    part is exactly the ``W_t`` of that step: the diagnostic's object share equals ``c_t / W_t``
    read from it, for a network whose confidence varies from cell to cell."""
    from densephys import keys
    from densephys.analysis.diagnostics import _steps, evidence_share_by_region
    from densephys.analysis.probes import mask_to_rep_resolution

    torch.manual_seed(0)
    net = DensePhysNet(dataclasses.replace(CFG, memory="evidence", push_input=True, memory_motion="observed")).eval()
    with torch.no_grad():
        net.confidence.bias.fill_(-1.0)
        net.confidence.weight.mul_(20.0)  # a confidence far from constant
    data = _moving_square()
    td = data.model_input(torch.arange(N))
    logits = []
    hook = net.confidence.register_forward_hook(lambda m, i, o: logits.append(o))
    with torch.no_grad():
        outs, _, _ = _steps(net, td)
    hook.remove()
    c = CFG.channels
    expected = []
    for t, (logit, out) in enumerate(zip(logits, outs)):
        share = ((torch.nn.functional.softplus(logit) + 1e-3) / out.next_state[:, c:2 * c]).mean(1)
        obj = mask_to_rep_resolution(td[keys.SEGMENTATION][:, t] > 0, *share.shape[-2:])
        expected.append(float(share[obj].mean()))
    got = evidence_share_by_region(net, data, batch_size=N)["object"]
    assert got == pytest.approx(expected, rel=1e-4)
