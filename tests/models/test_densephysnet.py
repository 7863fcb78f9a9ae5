"""Tests of :mod:`densephys.models.densephysnet` on tiny configs (each well under a few seconds)."""

from __future__ import annotations

import copy
import math
import re
import dataclasses

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from densephys import keys
from densephys.actions import ACTION_VECTOR_DIM
from densephys.models import (
    DensePhysNet,
    DensePhysNetConfig,
    cross_convolution,
    flops_per_frame,
    forward_splat,
    normalize_depth,
    object_mean_error,
)
from densephys.models.densephysnet import Aggregator, ResidualBlock

H = W = 32
TINY = DensePhysNetConfig(
    channels=8,
    num_res_blocks=2,
    action_hidden=(16, 16),
    predictor_channels=(8, 8, 8),
    image_size=(H, W),
)


@pytest.fixture(autouse=True)
def _one_thread_and_rng():
    threads = torch.get_num_threads()
    rng = torch.get_rng_state()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
    torch.set_rng_state(rng)
    torch.set_num_threads(threads)


def _randomise_bn(net: torch.nn.Module) -> None:
    """Non-trivial BN parameters and running stats, so that eval mode is not near-identity."""
    g = torch.Generator().manual_seed(123)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.weight.data = 0.5 + torch.rand(m.num_features, generator=g)
            m.bias.data = 0.1 * torch.randn(m.num_features, generator=g)
            m.running_mean = 0.1 * torch.randn(m.num_features, generator=g)
            m.running_var = 0.5 + torch.rand(m.num_features, generator=g)


def _make_net(cfg: DensePhysNetConfig = TINY, **kw) -> DensePhysNet:
    net = DensePhysNet(cfg, **kw)
    _randomise_bn(net)
    return net


def _inputs(batch: tuple[int, ...], h: int = H, w: int = W, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    depth = 1.0 - 0.08 * torch.rand(*batch, 1, h, w, generator=g)
    depth[..., :2, :] = 0.0  # a band with no hit
    return TensorDict(
        {
            keys.DEPTH: depth,
            keys.ACTION_VECTOR: torch.rand(*batch, ACTION_VECTOR_DIM, generator=g),
            keys.IS_INIT: torch.zeros(*batch, 1, dtype=torch.bool),
            keys.FLOW: 3.0 * torch.randn(*batch, 2, h, w, generator=g),  # read with observed_flow only
        },
        batch_size=list(batch),
    )


OUT_FIELDS = [keys.PRED_FLOW, keys.R_V, keys.R_P, keys.R_A, keys.R_M, (keys.NEXT, keys.MODEL_STATE)]


# --------------------------------------------------------------------------------------------
# shapes and keys
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("batch", [(), (3,)])
def test_step_mode_keys_shapes_dtypes(batch):
    net = _make_net()
    td = net(_inputs(batch))
    c, fh, fw = net.state_shape()
    assert (c, fh, fw) == (8, H, W)
    assert td[keys.PRED_FLOW].shape == (*batch, 2, H, W)
    for key in (keys.R_V, keys.R_P, keys.R_A, (keys.NEXT, keys.MODEL_STATE)):
        assert td[key].shape == (*batch, c, fh, fw), key
    for key in OUT_FIELDS:
        assert td[key].dtype == torch.float32, key
        assert torch.isfinite(td[key]).all(), key
    assert set(net.out_keys) == set(OUT_FIELDS)
    assert keys.MODEL_STATE in net.in_keys and keys.IS_INIT in net.in_keys


def test_sequence_mode_shapes_and_downsample_rescales_flow():
    cfg = dataclasses.replace(TINY, downsample=2, image_size=(30, 30))
    net = _make_net(cfg)
    with net.set_recurrent_mode(True):
        td = net(_inputs((2, 3), 30, 30))
    assert net.state_shape() == (8, 15, 15)
    assert td[keys.PRED_FLOW].shape == (2, 3, 2, 30, 30)
    assert td[keys.R_P].shape == (2, 3, 8, 15, 15)
    assert td[keys.NEXT, keys.MODEL_STATE].shape == (2, 3, 8, 15, 15)

    # flow is upsampled and its values scaled from feature pixels to input pixels (x2)
    net.eval()
    one = _inputs((1,), 30, 30)
    out = net.step(one[keys.DEPTH], one[keys.ACTION_VECTOR])
    flow_feat = net.motion_predictor(out.r_a)
    expected = 2.0 * F.interpolate(flow_feat, size=(30, 30), mode="bilinear", align_corners=False)
    torch.testing.assert_close(out.flow, expected)


# --------------------------------------------------------------------------------------------
# recurrence
# --------------------------------------------------------------------------------------------


def _run_steps(net: DensePhysNet, td: TensorDict) -> dict:
    """Call step mode T times, carrying ("next", state) to the root as torchrl's step_mdp does."""
    outs = {k: [] for k in OUT_FIELDS}
    state = td[keys.MODEL_STATE][:, 0] if keys.MODEL_STATE in td.keys() else None
    for t in range(td.batch_size[1]):
        step_td = td[:, t].select(keys.DEPTH, keys.ACTION_VECTOR, keys.IS_INIT, keys.FLOW).clone()
        if state is not None:
            step_td[keys.MODEL_STATE] = state
        step_td = net(step_td)
        for k in OUT_FIELDS:
            outs[k].append(step_td[k])
        state = step_td[keys.NEXT, keys.MODEL_STATE]
    return {k: torch.stack(v, 1) for k, v in outs.items()}


def _assert_sequence_equals_steps(net: DensePhysNet, td: TensorDict) -> None:
    """Sequence mode over ``td`` ``[B, T]`` gives every output of ``T`` step-mode calls."""
    with copy.deepcopy(net).set_recurrent_mode(True) as seq_net:
        seq = seq_net(td.clone())
    ref = _run_steps(net, td)
    for k in OUT_FIELDS:
        torch.testing.assert_close(seq[k], ref[k], msg=lambda m, k=k: f"{k}: {m}")


def _assert_candidates_equal_steps(net: DensePhysNet, td: TensorDict) -> None:
    """Each of 4 candidates' flows from ``step_candidates`` at step 1 is that of ``step`` under that action."""
    actions = torch.rand(2, 4, ACTION_VECTOR_DIM)
    state = torch.randn(2, *net.state_shape())
    with torch.no_grad():
        cands = net.step_candidates(td[keys.DEPTH][:, 1], actions, state, td[keys.IS_INIT][:, 1], td[keys.FLOW][:, 1])
        for j in range(4):
            out = net.step(td[keys.DEPTH][:, 1], actions[:, j], state, td[keys.IS_INIT][:, 1], td[keys.FLOW][:, 1])
            torch.testing.assert_close(cands[:, j], out.flow)


@pytest.mark.parametrize("memory", ["paper", "warp", "warp_both", "warp_mean", "evidence"])
@pytest.mark.parametrize("train", [False, True])
@pytest.mark.parametrize("extra", ["none", "previous_depth", "observed_flow", "observed_length", "expected_flow",
                                   "previous_action", "push_input", "gate_reads_memory"])
def test_step_mode_equals_sequence_mode(memory, train, extra):
    net = _make_net(dataclasses.replace(TINY, memory=memory, downsample=2, previous_depth=extra == "previous_depth",
                                        observed_flow=extra in ("observed_flow", "observed_length", "expected_flow"),
                                        observed_length=extra == "observed_length",
                                        expected_flow=extra == "expected_flow",
                                        previous_action=extra == "previous_action",
                                        push_input=extra == "push_input",
                                        gate_reads_memory=extra == "gate_reads_memory"))
    net.train(train)
    steps = 4
    td = _inputs((2, steps))
    td[keys.IS_INIT][0, 0] = True
    td[keys.IS_INIT][0, 2] = True  # a reset in the middle of sample 0's row
    # sample 1 starts from a non-zero state (not an episode start): it must be used
    td[keys.MODEL_STATE] = torch.randn(2, steps, *net.state_shape())

    net_seq = copy.deepcopy(net)
    with net_seq.set_recurrent_mode(True):
        seq = net_seq(td.clone())
    ref = _run_steps(net, td)
    for k in OUT_FIELDS:
        torch.testing.assert_close(seq[k], ref[k], msg=lambda m, k=k: f"{k}: {m}")
    # the same batch-norm running statistics were accumulated
    for b_seq, b_ref in zip(net_seq.buffers(), net.buffers()):
        torch.testing.assert_close(b_seq, b_ref)

    # the mid-sequence reset matters: without it the outputs from t=2 on differ
    td2 = td.clone()
    td2[keys.IS_INIT][0, 2] = False
    net_seq2 = copy.deepcopy(net)
    with net_seq2.set_recurrent_mode(True):
        seq2 = net_seq2(td2)
    torch.testing.assert_close(seq2[keys.PRED_FLOW][:, :2], seq[keys.PRED_FLOW][:, :2])
    assert not torch.allclose(seq2[keys.PRED_FLOW][0, 2], seq[keys.PRED_FLOW][0, 2])


@pytest.mark.parametrize("channels_last", [False, True])
def test_previous_depth_travels_in_the_state_and_reaches_the_encoder(channels_last):
    cfg = dataclasses.replace(TINY, previous_depth=True, downsample=2, norm="group", channels_last=channels_last)
    net = DensePhysNet(cfg).eval()
    c = cfg.channels
    assert net.state_shape() == (c + 4, H // 2, W // 2)
    assert net.image_encoder[0].in_channels == 2
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    with net.set_recurrent_mode(True):
        out = net(td.clone())
    # the extra channels of each step's next state are that step's normalised depth, packed
    for t in range(3):
        unpacked = F.pixel_shuffle(out["next", keys.MODEL_STATE][:, t, c:], 2)
        torch.testing.assert_close(unpacked, normalize_depth(td[:, t][keys.DEPTH], cfg.depth_scale))
    # the previous frame changes the next step's output (the encoder reads it) ...
    td2 = td.clone()
    td2[keys.DEPTH][:, 0, :, 10:20, 10:20] -= 0.03  # an object at step 0 only
    with net.set_recurrent_mode(True):
        out2 = net(td2.clone())
    assert not torch.allclose(out2[keys.R_V][:, 1], out[keys.R_V][:, 1])
    torch.testing.assert_close(out2[keys.R_V][:, 2], out[keys.R_V][:, 2])  # ... and only the next one
    # at a sequence start the previous frame is zeros, whatever the state holds
    first = net(td[:, 0].clone().set(keys.MODEL_STATE, torch.randn(2, *net.state_shape())))
    torch.testing.assert_close(first[keys.PRED_FLOW], out[keys.PRED_FLOW][:, 0])
    with pytest.raises(ValueError, match="previous_depth needs image_size divisible by downsample"):
        dataclasses.replace(cfg, image_size=(33, 32))
    assert flops_per_frame(cfg, H, W) - flops_per_frame(dataclasses.replace(cfg, previous_depth=False), H, W) == (
        c * 11 * 11 * (H // 2) * (W // 2))


@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize("previous_depth", [False, True])
def test_expected_flow_is_the_last_prediction_placed_where_the_observed_motion_is(channels_last, previous_depth):
    cfg = dataclasses.replace(TINY, observed_flow=True, expected_flow=True, previous_depth=previous_depth,
                              downsample=2, norm="group", channels_last=channels_last)
    net = DensePhysNet(cfg).eval()
    extra = 4 * int(previous_depth) + 8
    assert net.state_shape() == (cfg.channels + extra, H // 2, W // 2)
    assert net.image_encoder[0].in_channels == 5 + int(previous_depth)
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    with net.set_recurrent_mode(True):
        out = net(td.clone())
    # the last 8 channels of each next state are that step's predicted flow, packed, exactly
    for t in range(3):
        unpacked = F.pixel_shuffle(out["next", keys.MODEL_STATE][:, t, -8:], 2)
        torch.testing.assert_close(unpacked, out[keys.PRED_FLOW][:, t], rtol=0, atol=0)
    # the encoder reads them splatted by the observed flow: a perfect prediction gives channels equal
    # to the observed ones, pixel for pixel
    depth = torch.ones(1, 1, H, W)
    flow = torch.zeros(1, 2, H, W)
    flow[:, 0, 10:14, 8:12] = 5.0
    flow[:, 1, 10:14, 8:12] = -2.0
    state = torch.zeros(1, *net.state_shape())
    state[:, -8:] = F.pixel_unshuffle(flow, 2)
    seen = {}
    hook = net.image_encoder[0].register_forward_hook(lambda m, i, o: seen.update(x=i[0].detach().clone()))
    net.step(depth, torch.rand(1, ACTION_VECTOR_DIM), state=state, observed_flow=flow)
    first = 1 + int(previous_depth)
    observed, expected = seen["x"][:, first:first + 2], seen["x"][:, first + 2:first + 4]
    assert observed.abs().max() > 0
    torch.testing.assert_close(expected, observed, rtol=0, atol=0)
    # a prediction of no motion reads zeros; a sequence start zeroes both
    net.step(depth, torch.rand(1, ACTION_VECTOR_DIM), state=torch.zeros_like(state), observed_flow=flow)
    assert seen["x"][:, first + 2:first + 4].abs().max() == 0
    net.step(depth, torch.rand(1, ACTION_VECTOR_DIM), state=state, observed_flow=flow,
             is_init=torch.ones(1, dtype=torch.bool))
    assert seen["x"][:, first:first + 4].abs().max() == 0
    hook.remove()
    # what it expected changes the next step only; the plain observed-flow model is unchanged by the option
    td2 = td.clone()
    td2[keys.DEPTH][:, 0, :, 5:12, 5:12] -= 0.03  # another scene at step 0: another prediction
    with net.set_recurrent_mode(True):
        out2 = net(td2.clone())
    assert not torch.allclose(out2[keys.R_V][:, 1], out[keys.R_V][:, 1])
    with pytest.raises(ValueError, match="expected_flow=True needs observed_flow=True"):
        dataclasses.replace(cfg, observed_flow=False)
    with pytest.raises(ValueError, match="expected_flow needs image_size divisible by downsample"):
        dataclasses.replace(cfg, image_size=(33, 32), previous_depth=False)
    with pytest.raises(ValueError, match="expected_flow must be a bool"):
        dataclasses.replace(cfg, expected_flow="yes")


@pytest.mark.parametrize("channels_last", [False, True])
def test_observed_flow_reaches_the_encoder_on_the_moved_object(channels_last):
    cfg = dataclasses.replace(TINY, observed_flow=True, downsample=2, norm="group", channels_last=channels_last)
    net = DensePhysNet(cfg).eval()
    assert net.image_encoder[0].in_channels == 3 and keys.FLOW in net.in_keys
    assert net.state_shape() == (cfg.channels, H // 2, W // 2)  # nothing extra in the state
    depth = torch.ones(1, 1, H, W)
    flow = torch.zeros(1, 2, H, W)
    flow[:, 0, 10:14, 8:12] = 5.0  # a 4x4 patch moved 5 px along x
    seen = {}
    hook = net.image_encoder[0].register_forward_hook(lambda m, i, o: seen.update(x=i[0].detach().clone()))
    net.step(depth, torch.rand(1, ACTION_VECTOR_DIM), observed_flow=flow)
    channels = seen["x"][:, 1:]  # after the depth channel
    expected = torch.zeros(1, 2, H, W)
    # where the patch went, scaled; 0 where it was. The table pixels it lands on stay in the
    # splat's mean with importance exp(0) against the patch's exp(5)
    landed = math.exp(5.0) / (math.exp(5.0) + 1.0)
    expected[:, 0, 10:14, 13:17] = 5.0 * landed / (0.1 * W)
    torch.testing.assert_close(channels, expected)
    # a sequence start ignores the flow; an absent flow is zeros
    net.step(depth, torch.rand(1, ACTION_VECTOR_DIM), observed_flow=flow, is_init=torch.ones(1, dtype=torch.bool))
    assert seen["x"][:, 1:].abs().max() == 0
    hook.remove()
    # the flow changes only that step's representation (it is not carried in the state)
    td = _inputs((2, 3))
    td2 = td.clone()
    td2[keys.FLOW][:, 1] += 2.0
    with net.set_recurrent_mode(True):
        a, b = net(td.clone()), net(td2.clone())
    torch.testing.assert_close(a[keys.R_V][:, [0, 2]], b[keys.R_V][:, [0, 2]])
    assert not torch.allclose(a[keys.R_V][:, 1], b[keys.R_V][:, 1])
    assert flops_per_frame(cfg, H, W) - flops_per_frame(dataclasses.replace(cfg, observed_flow=False), H, W) == (
        2 * cfg.channels * 11 * 11 * (H // 2) * (W // 2))
    # a model without the option ignores the key
    plain = DensePhysNet(dataclasses.replace(cfg, observed_flow=False)).eval()
    torch.testing.assert_close(plain(td.clone()[:, 1])[keys.PRED_FLOW], plain(td2.clone()[:, 1])[keys.PRED_FLOW])


def test_warp_both_memory_keeps_r_p_beside_r_a():
    cfg = dataclasses.replace(TINY, memory="warp_both", downsample=2, norm="group", previous_depth=True)
    net = DensePhysNet(cfg).eval()
    c = cfg.channels
    assert net.state_shape() == (2 * c + 4, H // 2, W // 2)
    assert net.aggregator.m.in_channels == 2 * c and net.aggregator.m.out_channels == c
    one = _inputs((2,))
    with torch.no_grad():
        out = net.step(one[keys.DEPTH], one[keys.ACTION_VECTOR])
        flow_feat = net.motion_predictor(out.r_a)
    expected = forward_splat(torch.cat([out.r_p, out.r_a], 1), flow_feat)
    torch.testing.assert_close(out.next_state[:, : 2 * c], expected)
    assert flops_per_frame(cfg, H, W) - flops_per_frame(dataclasses.replace(cfg, memory="warp"), H, W) == (
        2 * c * c * (H // 2) * (W // 2))
    with pytest.raises(ValueError, match="memory must be one of"):
        dataclasses.replace(cfg, memory="both")


def test_warp_mean_memory_accumulates_r_p():
    """The warp_mean state is the running mean of R_p (warped with the objects), R_a (warped) and
    the step count: after a reset the mean is R_p itself and the count 1; a second step averages
    the warped mean with the new R_p."""
    cfg = dataclasses.replace(TINY, memory="warp_mean", downsample=2, norm="group", previous_depth=True)
    net = DensePhysNet(cfg).eval()
    c = cfg.channels
    assert net.state_shape() == (2 * c + 1 + 4, H // 2, W // 2)
    assert net.aggregator.m.in_channels == 2 * c + 1 and net.aggregator.m.out_channels == c
    one = _inputs((2,))
    with torch.no_grad():
        first = net.step(one[keys.DEPTH], one[keys.ACTION_VECTOR], is_init=torch.ones(2, dtype=torch.bool))
        flow1 = net.motion_predictor(first.r_a)
        second = net.step(one[keys.DEPTH], one[keys.ACTION_VECTOR], first.next_state)
        flow2 = net.motion_predictor(second.r_a)
    torch.testing.assert_close(first.next_state[:, : 2 * c], forward_splat(torch.cat([first.r_p, first.r_a], 1), flow1))
    torch.testing.assert_close(first.next_state[:, 2 * c], torch.ones(2, H // 2, W // 2))
    mean = (first.next_state[:, :c] + second.r_p) / 2
    torch.testing.assert_close(second.next_state[:, : 2 * c], forward_splat(torch.cat([mean, second.r_a], 1), flow2))
    torch.testing.assert_close(second.next_state[:, 2 * c], torch.full((2, H // 2, W // 2), 2.0))
    assert flops_per_frame(cfg, H, W) - flops_per_frame(dataclasses.replace(cfg, memory="warp"), H, W) == (
        (2 * c + 1) * c * (H // 2) * (W // 2))


def test_running_mean_of_a_sequence_is_the_mean_of_its_r_p(monkeypatch):
    """With the warp made the identity (objects that do not move), the running mean read at the
    last step of a sequence (the state the step before wrote, with the last R_p) is R_p averaged
    over every step; other memories refuse it."""
    import densephys.models.densephysnet as dpn

    monkeypatch.setattr(dpn, "forward_splat", lambda features, flow: features)
    cfg = dataclasses.replace(TINY, memory="warp_mean", downsample=2, norm="group", previous_depth=True)
    net = DensePhysNet(cfg).eval()
    td = _inputs((2, 4))
    td[keys.IS_INIT][:, 0] = True
    with torch.no_grad(), net.set_recurrent_mode(True):
        out = net(td)
    r_p = out[keys.R_P]
    memory = out[keys.NEXT, keys.MODEL_STATE][:, -2, : net.memory_channels]
    mean, count = net.running_mean(memory, r_p[:, -1])
    torch.testing.assert_close(mean, r_p.mean(1))
    torch.testing.assert_close(count, torch.full_like(count, 4.0))
    # R_m, the memory's own state the model writes, is that running mean at every step
    torch.testing.assert_close(out[keys.R_M][:, -1], r_p.mean(1))
    torch.testing.assert_close(out[keys.R_M][:, 1], r_p[:, :2].mean(1))
    with pytest.raises(ValueError, match="memory='warp_mean'"):
        DensePhysNet(dataclasses.replace(cfg, memory="warp_both")).running_mean(memory, r_p[:, -1])


def test_gate_reads_memory():
    """With gate_reads_memory the gate's logits are g(R_v) + h(M): a memory that drives h's
    logits up opens the gate towards f(R_v), one that drives them down keeps the memory."""
    cfg = dataclasses.replace(TINY, memory="warp", downsample=2, norm="group", gate_reads_memory=True)
    net = DensePhysNet(cfg).eval()
    agg = net.aggregator
    c = cfg.channels
    assert agg.h.in_channels == agg.h.out_channels == c and agg.h.bias is None
    assert flops_per_frame(cfg, H, W) - flops_per_frame(dataclasses.replace(cfg, gate_reads_memory=False), H, W) == (
        c * c * (H // 2) * (W // 2))
    g = torch.Generator().manual_seed(0)
    r_v = torch.randn(2, c, H // 2, W // 2, generator=g)
    memory = torch.randn(2, c, H // 2, W // 2, generator=g)
    with torch.no_grad():
        agg.blocks = torch.nn.Identity()  # look at the gated mix itself
        torch.nn.init.zeros_(agg.g.weight), torch.nn.init.zeros_(agg.g.bias)
        agg.h.weight.copy_(50.0 * torch.eye(c).view(c, c, 1, 1))
        mixed = agg(r_v, memory)
        f = agg.f(r_v)
    # the gate is ~1 where the memory is clearly positive (f(R_v) taken), ~0 where clearly negative
    torch.testing.assert_close(mixed[memory > 0.5], f[memory > 0.5], atol=1e-6, rtol=0)
    torch.testing.assert_close(mixed[memory < -0.5], memory[memory < -0.5], atol=1e-6, rtol=0)
    # the paper's gate ignores the memory: with g = 0 it is one half everywhere
    paper = Aggregator(c, 0, "group", cfg.norm_groups)
    with torch.no_grad():
        torch.nn.init.zeros_(paper.g.weight), torch.nn.init.zeros_(paper.g.bias)
        torch.testing.assert_close(paper(r_v, memory), 0.5 * paper.f(r_v) + 0.5 * memory)
    with pytest.raises(ValueError, match="gate_reads_memory must be a bool"):
        dataclasses.replace(cfg, gate_reads_memory=1)


def test_recurrent_mode_selection():
    from torchrl.modules import set_recurrent_mode

    net = _make_net()
    net.eval()
    assert not net.recurrent_mode
    with set_recurrent_mode(True):
        assert net.recurrent_mode
        with net.set_recurrent_mode(False):
            assert not net.recurrent_mode  # the module's own setting wins
        assert net.recurrent_mode
    assert not net.recurrent_mode
    assert DensePhysNet(TINY, default_recurrent_mode=True).recurrent_mode

    # sequence mode on a [T] tensordict is one sequence; step mode treats T as a batch
    td = _inputs((3,))
    td[keys.IS_INIT][0] = True
    with net.set_recurrent_mode(True):
        seq = net(td.clone())
    step = net(td.clone())
    torch.testing.assert_close(seq[keys.PRED_FLOW][0], step[keys.PRED_FLOW][0])
    assert not torch.allclose(seq[keys.PRED_FLOW][1], step[keys.PRED_FLOW][1])
    with net.set_recurrent_mode(True), pytest.raises(ValueError, match="batch dim"):
        net(_inputs(()))


@pytest.mark.parametrize("memory", ["paper", "warp"])
def test_is_init_zeroes_state(memory):
    net = _make_net(dataclasses.replace(TINY, memory=memory))
    net.eval()
    td = _inputs((2,))
    state = 3.0 * torch.randn(2, *net.state_shape())

    def run(is_init: bool, s: torch.Tensor | None) -> torch.Tensor:
        x = td.clone()
        x[keys.IS_INIT] = torch.full((2, 1), is_init)
        if s is not None:
            x[keys.MODEL_STATE] = s
        return net(x)[keys.PRED_FLOW]

    zero = run(False, None)  # no state given: zeros
    torch.testing.assert_close(run(True, state), zero)
    torch.testing.assert_close(run(False, torch.zeros_like(state)), zero)
    assert not torch.allclose(run(False, state), zero)  # the state is used when not init


def _run_three_steps(net):
    """``net`` over a batch of 2 sequences of 3 steps, the first a sequence start, in sequence mode."""
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    with torch.no_grad(), net.set_recurrent_mode(True):
        return net(td)


def test_evidence_memory_is_the_confidence_weighted_mean_of_the_evidence(monkeypatch):
    """memory="evidence": with the warp the identity and a constant confidence, R_p at step t is the
    mean of the evidence of steps 0..t (the same evidence at every step: that evidence), W counts
    the confidence, and R_m is R_p."""
    import densephys.models.densephysnet as dpn

    monkeypatch.setattr(dpn, "forward_splat", lambda features, flow: features)
    cfg = dataclasses.replace(TINY, memory="evidence", downsample=2, norm="group")
    net = DensePhysNet(cfg).eval()
    c = cfg.channels
    assert net.state_shape() == (2 * c, H // 2, W // 2)
    evidence = [torch.randn(2, c, H // 2, W // 2) for _ in range(3)]
    calls = iter(evidence * 2)
    monkeypatch.setattr(net.aggregator, "forward", lambda r_v, memory: next(calls))
    with torch.no_grad():
        net.confidence.weight.zero_()
        net.confidence.bias.fill_(0.5)
    conf = float(torch.nn.functional.softplus(torch.tensor(0.5))) + dpn._MIN_CONFIDENCE
    out = _run_three_steps(net)
    for t in range(3):
        torch.testing.assert_close(out[keys.R_P][:, t], torch.stack(evidence[: t + 1]).mean(0))
        torch.testing.assert_close(out[keys.NEXT, keys.MODEL_STATE][:, t, c:], torch.full((2, c, H // 2, W // 2),
                                                                                         conf * (t + 1)))
    torch.testing.assert_close(out[keys.R_M], out[keys.R_P])
    # the same evidence at every step is held as it is
    same = evidence[0]
    monkeypatch.setattr(net.aggregator, "forward", lambda r_v, memory: same)
    out = _run_three_steps(net)
    torch.testing.assert_close(out[keys.R_P][:, -1], same)
    assert flops_per_frame(cfg, H, W) - flops_per_frame(dataclasses.replace(cfg, memory="warp"), H, W) == (
        3 * c * c * (H // 2) * (W // 2))



def test_uniform_evidence_memory_is_the_plain_mean_of_the_evidence_and_has_no_confidence(monkeypatch):
    """evidence_confidence="uniform": every step weighs 1, so with the warp the identity R_p at step t
    is the plain mean of the evidence of steps 0..t, even where a learned confidence would have
    weighed the steps unequally; W counts the steps; no confidence layer, and its MACs are gone."""
    import densephys.models.densephysnet as dpn

    monkeypatch.setattr(dpn, "forward_splat", lambda features, flow: features)
    cfg = dataclasses.replace(TINY, memory="evidence", evidence_confidence="uniform", downsample=2, norm="group")
    net = DensePhysNet(cfg).eval()
    assert net.confidence is None
    c = cfg.channels
    evidence = [torch.randn(2, c, H // 2, W // 2) * (t + 1) ** 2 for t in range(3)]
    calls = iter(evidence)
    monkeypatch.setattr(net.aggregator, "forward", lambda r_v, memory: next(calls))
    out = _run_three_steps(net)
    for t in range(3):
        torch.testing.assert_close(out[keys.R_P][:, t], torch.stack(evidence[: t + 1]).mean(0))
        torch.testing.assert_close(out[keys.NEXT, keys.MODEL_STATE][:, t, c:],
                                   torch.full((2, c, H // 2, W // 2), float(t + 1)))
    learned = dataclasses.replace(cfg, evidence_confidence="learned")
    assert flops_per_frame(learned, H, W) - flops_per_frame(cfg, H, W) == c * c * (H // 2) * (W // 2)


def _kind_vectors(kinds: list[int]) -> torch.Tensor:
    """``[2, len(kinds), ACTION_VECTOR_DIM]`` action vectors of the given interaction types (the rest zeros)."""
    from densephys.actions import NUM_TYPES, PUSH_INDICES

    vec = torch.zeros(2, len(kinds), ACTION_VECTOR_DIM)
    for t, kind in enumerate(kinds):
        vec[:, t, PUSH_INDICES[:NUM_TYPES][kind]] = 1.0
    return vec


@pytest.mark.parametrize("shared", [0, 2])
def test_evidence_by_kind_feeds_each_half_only_after_its_kind(monkeypatch, shared):
    """evidence_by_kind: the first step feeds both halves; after a slide (the action of step 0) only
    the first half takes step 1's evidence, after a collision (step 1's action) only the second half
    takes step 2's; each half is the confidence-weighted mean of the steps it took, W their count.
    The ``evidence_shared_channels`` first channels take every step."""
    import densephys.models.densephysnet as dpn
    from densephys.actions import COLLIDE, SLIDE

    monkeypatch.setattr(dpn, "forward_splat", lambda features, flow: features)
    cfg = dataclasses.replace(TINY, memory="evidence", evidence_by_kind=True, evidence_shared_channels=shared,
                              evidence_confidence="uniform", downsample=2, norm="group", push_input=True)
    net = DensePhysNet(cfg).eval()
    c = cfg.channels
    parts = (slice(0, shared), slice(shared, shared + (c - shared) // 2), slice(shared + (c - shared) // 2, c))
    evidence = [torch.randn(2, c, H // 2, W // 2) for _ in range(3)]
    calls = iter(evidence)
    monkeypatch.setattr(net.aggregator, "forward", lambda r_v, memory: next(calls))
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    td[keys.ACTION_VECTOR] = _kind_vectors([SLIDE, COLLIDE, SLIDE])
    with torch.no_grad(), net.set_recurrent_mode(True):
        out = net(td)
    e0, e1, e2 = evidence
    means = {  # per part: the mean at steps 0, 1, 2 and the count of the steps fed
        0: ([e0, (e0 + e1) / 2, (e0 + e1 + e2) / 3], [1, 2, 3]),  # shared: every step
        1: ([e0, (e0 + e1) / 2, (e0 + e1) / 2], [1, 2, 2]),  # after a push: steps 0 and 1
        2: ([e0, e0, (e0 + e2) / 2], [1, 1, 2]),  # after a collision: steps 0 and 2
    }
    for part, (mean, count) in means.items():
        ch = parts[part]
        for t in range(3):
            torch.testing.assert_close(out[keys.R_P][:, t, ch], mean[t][:, ch])
            weight = out[keys.NEXT, keys.MODEL_STATE][:, t, c:2 * c][:, ch]
            torch.testing.assert_close(weight, torch.full_like(weight, float(count[t])))


@pytest.mark.parametrize("train, split", [(False, {}), (True, {}),
                                           (True, {"evidence_kinds": "speed", "evidence_shared_channels": 3})])
def test_evidence_by_kind_step_mode_equals_sequence_mode(train, split):
    from densephys.actions import COLLIDE, SLIDE, SLOW_PUSH

    net = _make_net(dataclasses.replace(TINY, memory="evidence", evidence_by_kind=True, downsample=2,
                                        observed_flow=True, push_input=True, **split))
    net.train(train)
    td = _inputs((2, 4))
    td[keys.IS_INIT][:, 0] = True
    td[keys.ACTION_VECTOR] = _kind_vectors([SLIDE, COLLIDE, SLOW_PUSH, COLLIDE])
    _assert_sequence_equals_steps(net, td)
    # the kind matters: the same inputs with every action a slide give another R_p from step 2 on
    td2 = td.clone()
    td2[keys.ACTION_VECTOR] = _kind_vectors([SLIDE] * 4)
    with torch.no_grad(), copy.deepcopy(net).eval().set_recurrent_mode(True) as other:
        alt = other(td2)
    with torch.no_grad(), copy.deepcopy(net).eval().set_recurrent_mode(True) as same:
        seq = same(td.clone())
    torch.testing.assert_close(alt[keys.R_P][:, :2], seq[keys.R_P][:, :2])
    assert not torch.allclose(alt[keys.R_P][:, 2], seq[keys.R_P][:, 2])


@pytest.mark.parametrize("changes, match", [
    ({"memory": "warp_mean", "push_input": True}, "evidence_by_kind=True splits .* got memory='warp_mean'"),
    ({"memory": "evidence"}, "evidence_by_kind=True splits .* push_input=False, previous_action=False"),
    ({"memory": "evidence", "push_input": True, "channels": 7}, "evidence_by_kind=True splits .* channels=7"),
    ({"memory": "evidence", "push_input": True, "evidence_shared_channels": 3},
     r"divisible by 2 \(evidence_kinds='type'\).* evidence_shared_channels=3"),
    ({"memory": "evidence", "push_input": True, "evidence_kinds": "speed"},
     r"divisible by 5 \(evidence_kinds='speed'\).* channels=8, evidence_shared_channels=0"),
    ({"memory": "evidence", "push_input": True, "evidence_kinds": "action"},
     "evidence_kinds must be 'type' or 'speed', got 'action'"),
    ({"memory": "evidence", "push_input": True, "evidence_shared_channels": 8},
     r"evidence_shared_channels must be an int in \[0, channels=8\), got 8"),
])
def test_evidence_by_kind_is_validated(changes, match):
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(TINY, evidence_by_kind=True, **changes)
    with pytest.raises(ValueError, match="evidence_by_kind must be a bool, got 'yes'"):
        dataclasses.replace(TINY, memory="evidence", push_input=True, evidence_by_kind="yes")
    with pytest.raises(ValueError, match="evidence_shared_channels=2 .* needs evidence_by_kind=True"):
        dataclasses.replace(TINY, memory="evidence", push_input=True, evidence_shared_channels=2)
    with pytest.raises(ValueError, match="evidence_kinds='speed' .* needs evidence_by_kind=True"):
        dataclasses.replace(TINY, memory="evidence", push_input=True, evidence_kinds="speed")


def test_evidence_kinds_speed_feeds_each_slide_speed_and_the_collisions_apart(monkeypatch):
    """evidence_kinds="speed" (8 channels, 3 shared: one channel per group): step 0 feeds every group;
    a slide at speed s feeds only group s, a collision only the last group, a slow push only the
    shared channels; each group is the mean of the steps it took."""
    import densephys.models.densephysnet as dpn
    from densephys.actions import COLLIDE, NUM_SPEEDS, NUM_TYPES, PUSH_INDICES, SLIDE, SLOW_PUSH

    monkeypatch.setattr(dpn, "forward_splat", lambda features, flow: features)
    cfg = dataclasses.replace(TINY, memory="evidence", evidence_by_kind=True, evidence_kinds="speed",
                              evidence_shared_channels=3, evidence_confidence="uniform", downsample=2,
                              norm="group", push_input=True)
    net = DensePhysNet(cfg).eval()
    c, steps = cfg.channels, 6
    evidence = [torch.randn(2, c, H // 2, W // 2) for _ in range(steps)]
    calls = iter(evidence)
    monkeypatch.setattr(net.aggregator, "forward", lambda r_v, memory: next(calls))
    actions = [(SLIDE, 1), (COLLIDE, None), (SLIDE, 3), (SLOW_PUSH, None), (SLIDE, 1), (COLLIDE, None)]
    vec = torch.zeros(2, steps, ACTION_VECTOR_DIM)
    for t, (kind, speed) in enumerate(actions):
        vec[:, t, PUSH_INDICES[kind]] = 1.0
        if speed is not None:
            vec[:, t, PUSH_INDICES[NUM_TYPES + speed]] = 1.0
    td = _inputs((2, steps))
    td[keys.IS_INIT][:, 0] = True
    td[keys.ACTION_VECTOR] = vec
    with torch.no_grad(), net.set_recurrent_mode(True):
        out = net(td)
    # step t's evidence is fed after action t - 1: which steps each channel took, up to step 5
    fed = {ch: [0] for ch in range(c)}
    for t, (kind, speed) in enumerate(actions[:-1], start=1):
        for ch in range(3):
            fed[ch].append(t)  # shared
        if kind == SLIDE:
            fed[3 + speed].append(t)
        elif kind == COLLIDE:
            fed[3 + NUM_SPEEDS].append(t)
    assert fed[3] == [0] and fed[4] == [0, 1, 5] and fed[6] == [0, 3] and fed[7] == [0, 2]
    for ch, steps_fed in fed.items():
        mean = torch.stack([evidence[t][:, ch] for t in steps_fed]).mean(0)
        torch.testing.assert_close(out[keys.R_P][:, -1, ch], mean)
        weight = out[keys.NEXT, keys.MODEL_STATE][:, -1, c + ch]
        torch.testing.assert_close(weight, torch.full_like(weight, float(len(steps_fed))))


@pytest.mark.parametrize("changes, match", [
    ({"memory": "evidence", "evidence_confidence": "equal"}, "evidence_confidence must be 'learned' or 'uniform'"),
    ({"memory": "warp", "evidence_confidence": "uniform"}, "needs memory='evidence'"),
])
def test_evidence_confidence_is_validated(changes, match):
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(TINY, **changes)

def test_paper_memory_is_r_a():
    net = _make_net()
    td = net(_inputs((2,)))
    torch.testing.assert_close(td[keys.NEXT, keys.MODEL_STATE], td[keys.R_A])
    torch.testing.assert_close(td[keys.R_M], td[keys.R_A])


# --------------------------------------------------------------------------------------------
# functional pieces
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 3])
def test_cross_convolution_matches_per_sample_loop(n):
    x = torch.randn(n, 4, 9, 11)
    k = torch.randn(n, 4, 5, 5)
    out = cross_convolution(x, k)
    ref = torch.stack(
        [
            torch.cat([F.conv2d(x[i, c][None, None], k[i, c][None, None], padding=2) for c in range(4)], 1)[0]
            for i in range(n)
        ]
    )
    torch.testing.assert_close(out, ref)
    with pytest.raises(ValueError, match="kernels"):
        cross_convolution(x, k[:, :3])


def test_forward_splat_moves_features_with_flow():
    x = torch.zeros(1, 2, 8, 8)
    x[0, :, 2, 3] = torch.tensor([1.0, -2.0])  # an "object" pixel at row 2, col 3
    x[0, :, 3, 5] = 7.0  # a static "table" pixel where the object lands
    x[0, :, 6, 6] = 5.0  # another static pixel, alone
    flow = torch.zeros(1, 2, 8, 8)
    flow[0, 0, 2, 3] = 2.0  # 2 px along columns
    flow[0, 1, 2, 3] = 1.0  # 1 px along rows -> lands on (3, 5)
    x.requires_grad_(True)
    out = forward_splat(x, flow)
    # weighted mean of what lands there, the mover weighted by exp(|flow|)
    imp = torch.exp(torch.tensor(5.0).sqrt())
    expected = (imp * torch.tensor([1.0, -2.0]) + 7.0) / (imp + 1.0)
    torch.testing.assert_close(out[0, :, 3, 5], expected)
    assert out[0, :, 2, 3].abs().max() == 0  # where it came from nothing lands: a hole
    torch.testing.assert_close(out[0, :, 6, 6], torch.tensor([5.0, 5.0]))  # static: unmoved
    # half-pixel motion splits the value over two pixels, each the mean of what lands there
    y = torch.zeros(1, 1, 4, 4)
    y[0, 0, 1, 0] = 4.0
    f = torch.zeros(1, 2, 4, 4)
    f[0, 0, 1, 0] = 0.5
    z = forward_splat(y, f)
    w = 0.5 * torch.exp(torch.tensor(0.5))  # bilinear 1/2 times importance
    torch.testing.assert_close(z[0, 0, 1, 0], torch.tensor(4.0))  # only the mover lands there
    torch.testing.assert_close(z[0, 0, 1, 1], 4.0 * w / (w + 1.0))  # mover and a static 0
    # moving out of the image drops the contribution
    f[0, 0, 1, 0] = -3.0
    assert forward_splat(y, f).abs().max() == 0
    # differentiable w.r.t. the features only
    out.sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    # zero flow is the identity
    r = torch.randn(2, 3, 5, 6)
    torch.testing.assert_close(forward_splat(r, torch.zeros(2, 2, 5, 6)), r)


def test_forward_splat_in_bfloat16_lands_where_float32_does():
    """Pixel indices of a 32x32 grid are not exact in bfloat16 (31 * 32 + 31 rounds to 1024):
    the splat computes positions in float32 whatever the features' dtype."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 4, 32, 32, generator=g)
    flow = 3 * torch.randn(2, 2, 32, 32, generator=g)
    out = forward_splat(x.bfloat16(), flow.bfloat16())
    assert out.dtype == torch.bfloat16
    torch.testing.assert_close(out.float(), forward_splat(x.bfloat16().float(), flow.bfloat16().float()),
                               atol=2e-2, rtol=1e-2)
    torch.testing.assert_close(forward_splat(x.bfloat16().float(), flow.bfloat16().float()),
                               forward_splat(x.bfloat16().float().double(), flow.bfloat16().double()).float())


def test_cross_convolution_keeps_the_callers_dtype_and_format():
    x = torch.randn(2, 4, 9, 11)
    k = torch.randn(2, 4, 5, 5)
    ref = cross_convolution(x, k)
    assert ref.is_contiguous()  # out in the features' memory format
    cl = cross_convolution(x.contiguous(memory_format=torch.channels_last), k)
    assert cl.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(cl, ref)
    # with a gradient to take it runs channels_last inside (faster backward): the same values
    xg = x.clone().requires_grad_(True)
    out_g = cross_convolution(xg, k)
    torch.testing.assert_close(out_g, ref)
    out_g.square().sum().backward()
    xr = x.clone().requires_grad_(True)
    loop = torch.stack([torch.cat([F.conv2d(xr[i, c][None, None], k[i, c][None, None], padding=2) for c in range(4)], 1)[0]
                        for i in range(2)])
    loop.square().sum().backward()
    torch.testing.assert_close(xg.grad, xr.grad)
    out = cross_convolution(x.bfloat16(), k.bfloat16())
    assert out.dtype == torch.bfloat16
    torch.testing.assert_close(out.float(), cross_convolution(x.bfloat16().float(), k.bfloat16().float()),
                               atol=3e-2, rtol=1e-2)


@pytest.mark.skipif(not torch.ops.mkldnn._is_mkldnn_bf16_supported(), reason="no bfloat16 on this CPU")
@pytest.mark.parametrize("channels_last", [False, True])
def test_bf16_autocast_training_step_tracks_float32(channels_last):
    """Under CPU bfloat16 autocast the loss and the gradient are float32's within bfloat16
    rounding, and the memory stays in bfloat16 (a float32 memory would promote every step)."""
    cfg = dataclasses.replace(TINY, memory="warp", norm="group", channels_last=channels_last, image_size=(H, W))
    net = DensePhysNet(cfg)
    td = _inputs((3, 4))
    td[keys.IS_INIT][:, 0] = True
    td[keys.NEXT, keys.FLOW] = torch.randn(3, 4, 2, H, W, generator=torch.Generator().manual_seed(2))

    def loss_and_grad(amp):
        net.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            loss, _ = net.training_loss(td.clone())
        loss.backward()
        return loss.detach(), torch.cat([p.grad.flatten() for p in net.parameters()])

    l32, g32 = loss_and_grad(False)
    l16, g16 = loss_and_grad(True)
    assert l16.dtype == torch.float32
    assert abs(l16 - l32) / l32 < 0.02, (l16, l32)
    assert F.cosine_similarity(g16, g32, dim=0) > 0.98
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = net.step(td[:, 0][keys.DEPTH], td[:, 0][keys.ACTION_VECTOR])
    assert out.next_state.dtype == out.r_p.dtype == torch.bfloat16
    assert out.flow.dtype == torch.bfloat16


def test_normalize_depth():
    d = torch.full((2, 1, 6, 6), 1.0)
    d[0, 0, 1, 1] = 0.95  # an object 5 cm above the table
    d[0, 0, 0, :] = 0.0  # no hit
    d[1] = 0.0  # nothing at all
    out = normalize_depth(d, scale=0.05)
    torch.testing.assert_close(out[0, 0, 1, 1], torch.tensor(1.0))
    assert out[0, 0, 0].abs().max() == 0 and out[0, 0, 3, 3] == 0
    assert out[1].abs().max() == 0
    # a constant offset of the camera does not change the normalised image
    torch.testing.assert_close(normalize_depth(d[:1] + 0.3 * (d[:1] > 0), 0.05), out[:1])


def test_channels_last_matches_default():
    net = _make_net()
    net_cl = DensePhysNet(dataclasses.replace(TINY, channels_last=True))
    net_cl.load_state_dict(net.state_dict())
    net.eval()
    net_cl.eval()
    assert net_cl.image_encoder[0].weight.is_contiguous(memory_format=torch.channels_last)
    td = _inputs((2, 3))
    with net.set_recurrent_mode(True), net_cl.set_recurrent_mode(True):
        a = net(td.clone())
        b = net_cl(td.clone())
    for k in OUT_FIELDS:
        torch.testing.assert_close(a[k], b[k], atol=1e-5, rtol=1e-4)


# --------------------------------------------------------------------------------------------
# training, primer, config, flops
# --------------------------------------------------------------------------------------------


def test_overfits_a_fixed_batch():
    cfg = dataclasses.replace(TINY, image_size=(16, 16))
    net = DensePhysNet(cfg, default_recurrent_mode=True)
    g = torch.Generator().manual_seed(1)
    td = _inputs((2, 3), 16, 16, seed=1)
    td[keys.IS_INIT][:, 0] = True
    target = torch.randn(2, 3, 2, 16, 16, generator=g)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2, betas=(0.9, 0.95))
    losses = []
    for _ in range(200):
        loss = F.mse_loss(net(td.clone())[keys.PRED_FLOW], target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    # the reference: the best prediction that ignores the inputs (per pixel and channel, the mean
    # target over the batch and the steps); fitting the batch means a tenth of its loss
    blind = F.mse_loss(target.mean(dim=(0, 1), keepdim=True).expand_as(target), target).item()
    assert losses[-1] < blind / 10, (blind, losses[0], losses[-1])


def test_primer_spec():
    from torchrl.envs import TensorDictPrimer

    cfg = dataclasses.replace(TINY, downsample=2, image_size=(32, 24))
    net = DensePhysNet(cfg)
    primer = net.make_tensordict_primer()
    assert isinstance(primer, TensorDictPrimer)
    spec = primer.primers[keys.MODEL_STATE]
    assert spec.shape == (8, 16, 12) and spec.dtype == torch.float32
    assert net.make_tensordict_primer(64, 64).primers[keys.MODEL_STATE].shape == (8, 32, 32)


class _ToyDepthEnv:
    """A minimal torchrl env emitting random depth images and taking an action vector."""

    @staticmethod
    def make(h: int, w: int):
        from torchrl.data import Composite, Unbounded
        from torchrl.envs import EnvBase

        class Env(EnvBase):
            def __init__(self):
                super().__init__(batch_size=[])
                self.observation_spec = Composite({keys.DEPTH: Unbounded(shape=(1, h, w))})
                self.action_spec = Unbounded(shape=(ACTION_VECTOR_DIM,))
                self.full_action_spec = Composite({keys.ACTION_VECTOR: self.action_spec})
                self.reward_spec = Unbounded(shape=(1,))

            def _obs(self):
                return 1.0 - 0.05 * torch.rand(1, h, w)

            def _reset(self, td):
                return TensorDict({keys.DEPTH: self._obs()}, [])

            def _step(self, td):
                return TensorDict(
                    {
                        keys.DEPTH: self._obs(),
                        keys.REWARD: torch.zeros(1),
                        keys.DONE: torch.zeros(1, dtype=torch.bool),
                        keys.TERMINATED: torch.zeros(1, dtype=torch.bool),
                    },
                    [],
                )

            def _set_seed(self, seed):
                return seed

        return Env()


def test_primer_carries_state_in_a_torchrl_rollout():
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.envs import Compose, InitTracker, TransformedEnv

    net = DensePhysNet(TINY)
    net.eval()
    env = TransformedEnv(_ToyDepthEnv.make(H, W), Compose(InitTracker(), net.make_tensordict_primer()))
    assert env.observation_spec[keys.MODEL_STATE].shape == net.state_shape()
    actor = TensorDictModule(
        lambda d: torch.rand(*d.shape[:-3], ACTION_VECTOR_DIM), [keys.DEPTH], [keys.ACTION_VECTOR]
    )
    policy = TensorDictSequential(actor, net)
    with torch.no_grad():
        roll = env.rollout(3, policy)
    assert roll.batch_size == (3,)
    state = roll[keys.MODEL_STATE]
    assert state[0].abs().max() == 0 and roll[keys.IS_INIT][0].all()
    torch.testing.assert_close(state[1:], roll[keys.NEXT, keys.MODEL_STATE][:-1])
    torch.testing.assert_close(roll[keys.NEXT, keys.MODEL_STATE], roll[keys.R_A])
    # replaying the rollout in sequence mode gives the same predictions
    replay = roll.select(keys.DEPTH, keys.ACTION_VECTOR, keys.IS_INIT).clone()
    with torch.no_grad(), net.set_recurrent_mode(True):
        replay = net(replay)
    torch.testing.assert_close(replay[keys.PRED_FLOW], roll[keys.PRED_FLOW])


@pytest.mark.parametrize(
    "field, value",
    [
        ("channels", 0),
        ("channels", 2.5),
        ("num_res_blocks", -1),
        ("downsample", 0),
        ("encoder_kernels", (11, 4)),
        ("encoder_kernels", ()),
        ("kernel_size", 4),
        ("action_hidden", (64, 0)),
        ("predictor_channels", (32, -1)),
        ("memory", "lstm"),
        ("depth_scale", 0.0),
        ("image_size", (160,)),
        ("channels_last", "yes"),
    ],
)
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=rf"DensePhysNetConfig\.{field} .*{re.escape(repr(value))}"):
        DensePhysNetConfig(**{field: value})


def test_config_defaults_and_overrides():
    cfg = DensePhysNetConfig()
    assert cfg.channels == 32 and cfg.num_res_blocks == 50 and cfg.kernel_size == 5
    assert cfg.action_dim == ACTION_VECTOR_DIM and cfg.image_size == (160, 160)
    assert DensePhysNetConfig(action_hidden=[8, 8]).action_hidden == (8, 8)  # lists from yaml
    net = DensePhysNet(TINY, num_res_blocks=1)
    assert net.config.num_res_blocks == 1 and len(net.aggregator.blocks) == 1
    last = net.action_encoder.mlp[-1]
    assert last.out_features == 8 * 5 * 5 and net.action_encoder.mlp[0].in_features == ACTION_VECTOR_DIM
    with pytest.raises(ValueError, match="unknown DensePhysNetConfig field"):
        DensePhysNet(TINY, chanels=4)


def test_flops_per_frame():
    cfg = DensePhysNetConfig()
    f160 = flops_per_frame(cfg, 160, 160)
    assert f160 > 0
    # residual blocks dominate: 50 * 2 * 32*32*9 MACs per pixel
    assert f160 > 50 * 2 * 32 * 32 * 9 * 160 * 160
    ratio = flops_per_frame(TINY, 64, 64) / flops_per_frame(TINY, 32, 32)
    assert 3.9 < ratio <= 4.0
    down = dataclasses.replace(cfg, downsample=2)
    assert 3.5 < f160 / flops_per_frame(down, 160, 160) < 4.5


def test_training_loss_is_the_plain_mse_or_the_object_weighted_mean():
    import numpy as np
    from tensordict import TensorDict

    from densephys import keys

    torch.manual_seed(0)
    b, t, h = 2, 3, 16
    seg = torch.zeros(b, t, h, h, dtype=torch.uint8)
    seg[..., 4:8, 4:8] = 1
    td = TensorDict({keys.DEPTH: torch.rand(b, t, 1, h, h) * 0.05 + 0.65, keys.ACTION_VECTOR: torch.rand(b, t, 27),
                     keys.IS_INIT: torch.zeros(b, t, 1, dtype=torch.bool), keys.SEGMENTATION: seg,
                     keys.NEXT: {keys.FLOW: torch.randn(b, t, 2, h, h)}}, [b, t])
    for w in (1.0, 5.0):
        net = DensePhysNet(channels=8, num_res_blocks=1, image_size=(h, h), norm="group", object_weight=w)
        loss, stats = net.training_loss(td.clone())
        with net.set_recurrent_mode(True), torch.no_grad():
            pred = net(td.clone())[keys.PRED_FLOW].numpy()
        err = (pred - td[keys.NEXT, keys.FLOW].numpy()) ** 2  # [b, t, 2, h, h]
        wpx = np.where(seg.numpy()[:, :, None] > 0, w, 1.0) * np.ones_like(err)
        expected = (err * wpx).sum() / wpx.sum()
        assert float(loss.detach()) == pytest.approx(expected, rel=1e-5)
        assert float(stats["mse"]) == pytest.approx(err.mean(), rel=1e-5)
    with pytest.raises(ValueError, match="object_weight"):
        DensePhysNet(object_weight=0.0)


def _loss_batch(b: int, t: int, h: int, g: torch.Generator) -> tuple[TensorDict, torch.Tensor]:
    """``[b, t]`` training sequences of ``h x h`` random depth, actions and flows, one 4x4 object."""
    seg = torch.zeros(b, t, h, h, dtype=torch.uint8)
    seg[..., 4:8, 4:8] = 1
    td = TensorDict({keys.DEPTH: torch.rand(b, t, 1, h, h, generator=g) * 0.05 + 0.65,
                     keys.ACTION_VECTOR: torch.rand(b, t, 27, generator=g),
                     keys.IS_INIT: torch.zeros(b, t, 1, dtype=torch.bool), keys.SEGMENTATION: seg,
                     keys.NEXT: {keys.FLOW: torch.randn(b, t, 2, h, h, generator=g)}}, [b, t])
    return td, seg


@pytest.mark.parametrize("w", [1.0, 5.0])
def test_what_if_loss_is_the_sum_of_the_per_action_losses(w):
    """K + 1 actions from one R_p: the loss is the executed action's plus each what-if's, each
    what-if predicted as ``step_candidates`` predicts it, and the memory moves with the executed one."""
    b, t, h, k = 2, 3, 16, 3
    g = torch.Generator().manual_seed(1)
    td, seg = _loss_batch(b, t, h, g)
    td[keys.WHAT_IF_ACTION_VECTOR] = torch.rand(b, t, k, 27, generator=g)
    td[keys.NEXT, keys.WHAT_IF] = TensorDict({keys.FLOW: torch.randn(b, t, k, 2, h, h, generator=g)}, [b, t])
    td[keys.IS_INIT][:, 0] = True
    net = DensePhysNet(channels=8, num_res_blocks=1, image_size=(h, h), norm="group", object_weight=w)
    loss, stats = net.training_loss(td.clone())
    plain, _ = net.training_loss(td.exclude(keys.WHAT_IF_ACTION_VECTOR))
    # each what-if alone, as if it were the executed action of a sequence from the same states
    state, flows = None, []
    with torch.no_grad():
        for s in range(t):
            step = net.step(td[keys.DEPTH][:, s], td[keys.ACTION_VECTOR][:, s], state, td[keys.IS_INIT][:, s])
            flows.append(net.step_candidates(td[keys.DEPTH][:, s], td[keys.WHAT_IF_ACTION_VECTOR][:, s], state,
                                             td[keys.IS_INIT][:, s]))
            state = step.next_state
    flows = torch.stack(flows, 1)  # [b, t, k, 2, h, h]
    expected = float(plain.detach())
    for j in range(k):
        one = TensorDict({keys.SEGMENTATION: seg, keys.NEXT: {keys.FLOW: td[keys.NEXT, keys.WHAT_IF, keys.FLOW][:, :, j]}},
                         [b, t])
        expected += float(net._flow_loss(flows[:, :, j], one[keys.NEXT_FLOW], net._pixel_weight(one))[0])
    assert float(loss.detach()) == pytest.approx(expected, rel=1e-5)
    assert float(stats["mse"]) == pytest.approx(float(net.training_loss(td.exclude(keys.WHAT_IF_ACTION_VECTOR))[1]["mse"]))
    assert "what_if_mse" in stats
    loss.backward()  # the what-ifs reach the encoder's gradient
    assert net.image_encoder[0].weight.grad.abs().sum() > 0


def test_object_mean_error_is_the_mean_part_of_the_objects_squared_error():
    g = torch.Generator().manual_seed(3)
    b, t, h = 2, 3, 12
    seg = torch.zeros(b, t, h, h, dtype=torch.uint8)
    seg[..., 2:5, 2:6] = 1  # 12 pixels
    seg[..., 7:9, 7:10] = 2  # 6 pixels
    target = torch.randn(b, t, 2, h, h, generator=g)
    # an error that is zero-mean on every object (and anything on the background): no mean part
    noise = torch.randn(b, t, 2, h, h, generator=g)
    for k in (1, 2):
        m = (seg == k).unsqueeze(2)
        mean = (noise * m).sum((-2, -1), keepdim=True) / m.sum((-2, -1), keepdim=True)
        noise = torch.where(m, noise - mean, noise)
    assert float(object_mean_error(target + noise, target, seg)) == pytest.approx(0.0, abs=1e-6)
    # a constant offset d on object 1: n_1 |d|^2 per frame, over the pixels and channels of every frame
    d = torch.tensor([0.5, -2.0])
    pred = target + noise + (seg == 1).unsqueeze(2) * d.view(1, 1, 2, 1, 1)
    expected = 12 * float(d.square().sum()) * b * t / (b * t * 2 * h * h)
    assert float(object_mean_error(pred, target, seg)) == pytest.approx(expected, rel=1e-5)
    # the part never exceeds the plain MSE's share of the object pixels
    rough = torch.randn(b, t, 2, h, h, generator=g)
    assert float(object_mean_error(rough, target, seg)) <= float(((rough - target).square() * (seg > 0).unsqueeze(2)).mean())
    # no object: zero
    assert float(object_mean_error(rough, target, torch.zeros_like(seg))) == 0.0


def test_object_mean_weight_adds_the_mean_part_and_zero_is_the_papers_loss():
    b, t, h = 2, 3, 16
    g = torch.Generator().manual_seed(1)
    td, seg = _loss_batch(b, t, h, g)
    cfg = DensePhysNetConfig(channels=8, num_res_blocks=1, image_size=(h, h), norm="group")
    torch.manual_seed(0)
    plain = DensePhysNet(cfg)
    torch.manual_seed(0)
    weighted = DensePhysNet(dataclasses.replace(cfg, object_mean_weight=3.0))
    base, base_stats = plain.training_loss(td.clone())
    loss, stats = weighted.training_loss(td.clone())
    with plain.set_recurrent_mode(True), torch.no_grad():
        pred = plain(td.clone())[keys.PRED_FLOW]
    part = float(object_mean_error(pred, td[keys.NEXT_FLOW], seg))
    assert part > 0
    assert float(loss.detach()) == pytest.approx(float(base.detach()) + 3.0 * part, rel=1e-5)
    assert float(stats["object_mean_mse"]) == pytest.approx(part, rel=1e-5)
    assert "object_mean_mse" not in base_stats
    with pytest.raises(ValueError, match="object_mean_weight must be a finite number >= 0"):
        dataclasses.replace(cfg, object_mean_weight=-1.0)
    # with what-ifs, every action's loss gets its own mean part
    k = 2
    wi = td.clone()
    wi[keys.WHAT_IF_ACTION_VECTOR] = torch.rand(b, t, k, 27, generator=g)
    wi[keys.NEXT, keys.WHAT_IF] = TensorDict({keys.FLOW: torch.randn(b, t, k, 2, h, h, generator=g)}, [b, t])
    with torch.no_grad():
        base_wi, _ = plain.training_loss(wi.clone())
        loss_wi, _ = weighted.training_loss(wi.clone())
        state, parts = None, [part]
        flows = []
        for s in range(t):
            step = plain.step(wi[keys.DEPTH][:, s], wi[keys.ACTION_VECTOR][:, s], state, wi[keys.IS_INIT][:, s])
            flows.append(plain.step_candidates(wi[keys.DEPTH][:, s], wi[keys.WHAT_IF_ACTION_VECTOR][:, s], state,
                                               wi[keys.IS_INIT][:, s]))
            state = step.next_state
        flows = torch.stack(flows, 1)
    for j in range(k):
        parts.append(float(object_mean_error(flows[:, :, j], wi[keys.NEXT_WHAT_IF_FLOW][:, :, j], seg)))
    assert float(loss_wi) == pytest.approx(float(base_wi) + 3.0 * sum(parts), rel=1e-5)


def test_property_head_is_an_opt_in_supervised_loss_on_the_objects_mean_r_p():
    b, t, h = 2, 3, 16
    g = torch.Generator().manual_seed(2)
    seg = torch.zeros(b, t, h, h, dtype=torch.uint8)
    seg[..., 4:8, 4:8] = 1
    seg[1, ..., 10:14, 8:12] = 2
    friction = torch.tensor([[3, -1], [17, 29]])
    mass = torch.tensor([[0, -1], [8, 12]])
    td = TensorDict({keys.DEPTH: torch.rand(b, t, 1, h, h, generator=g) * 0.05 + 0.65,
                     keys.ACTION_VECTOR: torch.rand(b, t, 27, generator=g),
                     keys.IS_INIT: torch.zeros(b, t, 1, dtype=torch.bool), keys.SEGMENTATION: seg,
                     keys.NEXT: {keys.FLOW: torch.randn(b, t, 2, h, h, generator=g)},
                     keys.PHYSICS: {keys.FRICTION_BIN: friction.unsqueeze(1).expand(b, t, 2),
                                    keys.MASS_BIN: mass.unsqueeze(1).expand(b, t, 2)}}, [b, t])
    cfg = DensePhysNetConfig(channels=8, num_res_blocks=1, image_size=(h, h), norm="group", downsample=2)
    plain = DensePhysNet(cfg)
    assert not plain.reads_labels
    torch.manual_seed(0)
    sup = DensePhysNet(dataclasses.replace(cfg, property_head_weight=0.5))
    assert sup.reads_labels
    loss, stats = sup.training_loss(td.clone())
    # the loss is the flow loss plus 0.5 x the cross-entropies, computed by hand from R_p
    with sup.set_recurrent_mode(True), torch.no_grad():
        out = sup(td.clone())
    flow_loss = float((out[keys.PRED_FLOW] - td[keys.NEXT_FLOW]).square().mean())
    pooled, fb, mb = [], [], []
    for i in range(b):
        for s in range(t):
            for k, (x0, x1, y0, y1) in enumerate(((4, 8, 4, 8), (10, 14, 8, 12))):
                if friction[i, k] < 0:
                    continue
                cells = out[keys.R_P][i, s][:, x0 // 2:x1 // 2, y0 // 2:y1 // 2]  # objects on whole 2x2 cells
                pooled.append(cells.mean((-2, -1)))
                fb.append(friction[i, k]); mb.append(mass[i, k])
    # each channel standardised over the batch's objects (biased variance, BatchNorm's), then linear
    pooled = torch.stack(pooled)
    z = (pooled - pooled.mean(0)) / (pooled.var(0, unbiased=False) + 1e-5).sqrt()
    logits = F.linear(z, sup.property_head[-1].weight, sup.property_head[-1].bias)
    ce = F.cross_entropy(logits[:, :30], torch.stack(fb)) + F.cross_entropy(logits[:, 30:], torch.stack(mb))
    assert float(stats["property_ce"].detach()) == pytest.approx(float(ce.detach()), rel=1e-5)
    assert float(loss.detach()) == pytest.approx(flow_loss + 0.5 * float(ce.detach()), rel=1e-5)
    loss.backward()
    assert sup.image_encoder[0].weight.grad.abs().sum() > 0  # the labels reach the encoder
    with pytest.raises(KeyError, match="training_input\\(labels=True\\)"):
        sup.training_loss(td.exclude(keys.PHYSICS))
    with pytest.raises(ValueError, match="property_head_weight must be a finite number >= 0"):
        dataclasses.replace(cfg, property_head_weight=float("nan"))


@pytest.mark.parametrize("expected_flow", [False, True])
def test_previous_action_travels_in_the_state_and_modulates_the_next_r_v(expected_flow):
    cfg = dataclasses.replace(TINY, downsample=2, norm="group", observed_flow=True, expected_flow=expected_flow,
                              previous_action=True)
    net = DensePhysNet(cfg).eval()
    extra = 8 * int(expected_flow) + ACTION_VECTOR_DIM
    assert net.state_shape() == (net.memory_channels + extra, H // 2, W // 2)
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    with net.set_recurrent_mode(True):
        out = net(td.clone())
    # the last action_dim channels of each next state are that step's action vector, everywhere
    for t in range(3):
        carried = out["next", keys.MODEL_STATE][:, t, -ACTION_VECTOR_DIM:]
        torch.testing.assert_close(carried, td[keys.ACTION_VECTOR][:, t, :, None, None].expand_as(carried),
                                   rtol=0, atol=0)
    # the FiLM starts as the identity: R_v equals that of the same weights without the option
    plain = DensePhysNet(dataclasses.replace(cfg, previous_action=False)).eval()
    plain.load_state_dict({k: v for k, v in net.state_dict().items() if not k.startswith("action_film")})
    with plain.set_recurrent_mode(True):
        ref = plain(td.clone())
    torch.testing.assert_close(out[keys.R_V], ref[keys.R_V])
    # trained away from it, the previous action changes the next step's R_v only
    torch.nn.init.normal_(net.action_film[-1].weight, std=0.5)
    td2 = td.clone()
    td2[keys.ACTION_VECTOR][:, 1] = torch.rand(2, ACTION_VECTOR_DIM)
    with net.set_recurrent_mode(True):
        a, b = net(td.clone()), net(td2.clone())
    torch.testing.assert_close(a[keys.R_V][:, :2], b[keys.R_V][:, :2])
    assert not torch.allclose(a[keys.R_V][:, 2], b[keys.R_V][:, 2])
    # at a sequence start there is no previous action, whatever the state holds
    first = net(td[:, 0].clone().set(keys.MODEL_STATE, torch.randn(2, *net.state_shape())))
    torch.testing.assert_close(first[keys.R_V], a[keys.R_V][:, 0])
    with pytest.raises(ValueError, match="previous_action must be a bool"):
        dataclasses.replace(cfg, previous_action=1)


@pytest.mark.parametrize("previous_action", [False, True])
def test_push_input_gives_the_encoder_the_last_pushs_type_and_speed_on_every_pixel(previous_action):
    from densephys.actions import PUSH_INDICES

    cfg = dataclasses.replace(TINY, downsample=2, norm="group", observed_flow=True, push_input=True,
                              previous_action=previous_action)
    net = DensePhysNet(cfg).eval()
    assert cfg.encoder_in_channels == 1 + 2 + 7 and len(PUSH_INDICES) == 7
    assert net.state_shape() == (net.memory_channels + ACTION_VECTOR_DIM, H // 2, W // 2)  # one copy
    seen = []
    hook = net.image_encoder[0].register_forward_hook(lambda m, i, o: seen.append(i[0].detach().clone()))
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    try:
        with net.set_recurrent_mode(True):
            net(td.clone())
    finally:
        hook.remove()
    assert len(seen) == 3  # one encoder pass per step
    enc_in = torch.stack(seen, 1)  # [B, T, C_in, H, W]
    torch.testing.assert_close(enc_in[:, 0, -7:], torch.zeros_like(enc_in[:, 0, -7:]), rtol=0, atol=0)
    for t in (1, 2):  # the channels of step t are step t-1's type and speed one-hots, everywhere
        want = td[keys.ACTION_VECTOR][:, t - 1, list(PUSH_INDICES)]
        torch.testing.assert_close(enc_in[:, t, -7:], want[:, :, None, None].expand(-1, -1, H, W), rtol=0, atol=0)
    with pytest.raises(ValueError, match="push_input must be a bool"):
        dataclasses.replace(cfg, push_input="yes")
    with pytest.raises(ValueError, match="push_input .* needs action_dim=27"):
        dataclasses.replace(cfg, action_dim=5)


def test_observed_length_is_the_length_of_the_observed_flow_channels():
    """observed_length: one more encoder channel, exactly hypot of the two observed-flow channels
    (zero where nothing moved, and at a sequence start); refused without observed_flow."""
    cfg = dataclasses.replace(TINY, downsample=2, norm="group", observed_flow=True, observed_length=True)
    net = DensePhysNet(cfg).eval()
    assert cfg.encoder_in_channels == 1 + 2 + 1 == net.image_encoder[0].in_channels
    seen = []
    hook = net.image_encoder[0].register_forward_hook(lambda m, i, o: seen.append(i[0].detach().clone()))
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    td[keys.FLOW][1, 2] = 0.0  # sample 1 saw no motion before step 2 (the root flow is the one observed)
    try:
        with net.set_recurrent_mode(True):
            net(td.clone())
    finally:
        hook.remove()
    enc_in = torch.stack(seen, 1)  # [B, T, 4, H, W]: depth, the two flow channels, their length
    flow, length = enc_in[:, :, 1:3], enc_in[:, :, 3]
    torch.testing.assert_close(length, torch.sqrt(flow[:, :, 0] ** 2 + flow[:, :, 1] ** 2))
    assert float(length[:, 0].abs().max()) == 0.0  # a sequence start sees no motion
    assert float(length[1, 2].abs().max()) == 0.0 and float(length[0, 2].max()) > 0.0
    with pytest.raises(ValueError, match="observed_length=True .* needs observed_flow=True"):
        dataclasses.replace(cfg, observed_flow=False)
    with pytest.raises(ValueError, match="observed_length must be a bool"):
        dataclasses.replace(cfg, observed_length=1)


def test_the_property_head_has_the_label_grids_bins():
    from densephys.envs.properties import NUM_BINS

    assert DensePhysNetConfig().property_bins == NUM_BINS


# --------------------------------------------------------------------------------------------
# memory_motion="observed": the memory moved by the next step's observed flow
# --------------------------------------------------------------------------------------------


def test_feature_flow_is_the_mean_of_the_moving_pixels_in_feature_pixels():
    from densephys.models.densephysnet import feature_flow

    flow = torch.zeros(1, 2, 4, 4)
    flow[0, 0, 0, 0] = 4.0  # one moving pixel of the top-left 2x2 cell: the cell moves as it does
    flow[0, :, 2:, 2:] = torch.tensor([2.0, -6.0]).view(2, 1, 1)  # a whole cell moving
    out = feature_flow(flow, (2, 2))
    expected = torch.zeros(1, 2, 2, 2)
    expected[0, 0, 0, 0] = 2.0  # 4 input pixels = 2 feature pixels
    expected[0, :, 1, 1] = torch.tensor([1.0, -3.0])
    torch.testing.assert_close(out, expected)
    torch.testing.assert_close(feature_flow(flow, (4, 4)), flow)


@pytest.mark.parametrize("memory", ["warp", "warp_both", "evidence"])
def test_observed_memory_motion_is_the_state_splatted_by_the_observed_flow(memory):
    """A step with memory_motion="observed" given state S and observed flow F computes what the
    predicted-motion model (same weights) computes from S's memory splatted by F on the feature grid;
    and it carries its own memory unmoved."""
    from densephys.models.densephysnet import feature_flow, forward_splat

    cfg = dataclasses.replace(TINY, memory=memory, downsample=2, observed_flow=True, push_input=True)
    pred = _make_net(cfg).eval()
    obs = DensePhysNet(dataclasses.replace(cfg, memory_motion="observed")).eval()
    obs.load_state_dict(pred.state_dict())
    td = _inputs((2,))
    state = torch.randn(2, *pred.state_shape())
    c = pred.memory_channels
    moved = state.clone()
    moved[:, :c] = forward_splat(state[:, :c], feature_flow(td[keys.FLOW], state.shape[-2:]))
    with torch.no_grad():
        a = obs.step(td[keys.DEPTH], td[keys.ACTION_VECTOR], state, td[keys.IS_INIT], td[keys.FLOW])
        b = pred.step(td[keys.DEPTH], td[keys.ACTION_VECTOR], moved, td[keys.IS_INIT], td[keys.FLOW])
    for name in ("r_p", "flow"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name))
    if memory == "evidence":  # the carried memory is this step's [A_t, W_t], not splatted
        torch.testing.assert_close(a.next_state[:, :c], torch.cat([a.r_p, a.next_state[:, c // 2:c]], 1))
        assert not torch.allclose(a.next_state[:, :c], b.next_state[:, :c])


@pytest.mark.parametrize("memory", ["warp", "evidence"])
def test_step_mode_equals_sequence_mode_with_the_observed_memory_motion(memory):
    net = _make_net(dataclasses.replace(TINY, memory=memory, downsample=2, observed_flow=True,
                                        memory_motion="observed"))
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    _assert_sequence_equals_steps(net, td)


@pytest.mark.parametrize("bad, match", [(dict(memory="warp_mean"), "memory in"), (dict(memory="paper"), "memory in"),
                                        (dict(observed_flow=False), "observed_flow=True"),
                                        (dict(memory_motion="true"), "'predicted' or 'observed'")])
def test_observed_memory_motion_is_refused_where_nothing_can_move_it(bad, match):
    base = dict(memory="evidence", observed_flow=True, memory_motion="observed")
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(TINY, **{**base, **bad})


# --------------------------------------------------------------------------------------------
# predictor_view: the motion half also reads this frame's R_v
# --------------------------------------------------------------------------------------------

VIEW = dataclasses.replace(TINY, memory="evidence", downsample=2, observed_flow=True, push_input=True,
                           predictor_view=True)


# --------------------------------------------------------------------------------------------
# predictor_depth: the motion half also reads this frame's depth (the outline, not the evidence)
# --------------------------------------------------------------------------------------------

DEPTHVIEW = dataclasses.replace(VIEW, predictor_view=False, predictor_depth=True)
EXTRA_INPUTS = {"view": (VIEW, "predictor_view"), "outline": (DEPTHVIEW, "predictor_depth")}


@pytest.mark.parametrize("extra", ["view", "outline"])
def test_the_motion_halfs_extra_input_starts_at_zero_and_then_adds_its_term(extra):
    """predictor_view adds ``V(R_v)``, predictor_depth ``O(x')`` (this frame's packed depth) to what the
    motion half reads: from zero, so a run starts as without it; away from zero R_p (what the probe
    reads) is unchanged and the flow is that of ``R_p`` plus the term."""
    cfg, field = EXTRA_INPUTS[extra]
    net = _make_net(cfg).eval()
    plain = DensePhysNet(dataclasses.replace(cfg, **{field: False})).eval()
    plain.load_state_dict({k: v for k, v in net.state_dict().items() if not k.startswith(f"{extra}.")})
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    with net.set_recurrent_mode(True), plain.set_recurrent_mode(True):
        a, b = net(td.clone()), plain(td.clone())
    for k in OUT_FIELDS:
        torch.testing.assert_close(a[k], b[k], msg=lambda m, k=k: f"{k}: {m}")
    torch.nn.init.normal_(getattr(net, extra).weight, std=0.5)
    depth, action = td[keys.DEPTH][:, 0], td[keys.ACTION_VECTOR][:, 0]
    with torch.no_grad():
        one = net.step(depth, action, None, td[keys.IS_INIT][:, 0], td[keys.FLOW][:, 0])
        ref = plain.step(depth, action, None, td[keys.IS_INIT][:, 0], td[keys.FLOW][:, 0])
        packed = F.pixel_unshuffle(normalize_depth(depth, cfg.depth_scale), cfg.downsample)
        term = net.view(ref.r_v) if extra == "view" else net.outline(packed)
        _, _, flow = net._motion(ref.r_p + term, action, (H, W))
    torch.testing.assert_close(one.r_p, ref.r_p)
    torch.testing.assert_close(one.flow, flow)
    assert not torch.allclose(one.flow, ref.flow)
    fh, fw = cfg.feature_size(H, W)
    width = cfg.channels if extra == "view" else cfg.downsample**2
    assert flops_per_frame(cfg, H, W) - flops_per_frame(plain.config, H, W) == width * cfg.channels * fh * fw
    with pytest.raises(ValueError, match=f"{field} must be a bool"):
        dataclasses.replace(cfg, **{field: "yes"})


@pytest.mark.parametrize("extra", ["view", "outline"])
def test_the_motion_halfs_extra_inputs_give_candidates_and_what_ifs_as_the_steps_flows(extra):
    """predictor_view (``view``) and predictor_depth (``outline``): step = sequence mode, each candidate's
    flow is that of the step under that action, and a sequence's what-ifs are its steps' candidates."""
    net = _make_net(VIEW if extra == "view" else DEPTHVIEW).eval()
    torch.nn.init.normal_(getattr(net, extra).weight, std=0.5)
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    _assert_sequence_equals_steps(net, td)
    _assert_candidates_equal_steps(net, td)
    # the what-ifs of a sequence (training's K + 1 flows) read the same frame's depth as its step does
    td[keys.WHAT_IF_ACTION_VECTOR] = torch.rand(2, 3, 2, ACTION_VECTOR_DIM)
    with torch.no_grad():
        seq = net._forward_sequence(td.clone(), keep=("flow",), candidates=td[keys.WHAT_IF_ACTION_VECTOR])
    state = None
    with torch.no_grad():
        for s in range(3):
            want = net.step_candidates(td[keys.DEPTH][:, s], td[keys.WHAT_IF_ACTION_VECTOR][:, s], state,
                                       td[keys.IS_INIT][:, s], td[keys.FLOW][:, s])
            torch.testing.assert_close(seq[keys.PRED_WHAT_IF_FLOW][:, s], want)
            state = net.step(td[keys.DEPTH][:, s], td[keys.ACTION_VECTOR][:, s], state, td[keys.IS_INIT][:, s],
                             td[keys.FLOW][:, s]).next_state


# --------------------------------------------------------------------------------------------
# norm="none": no per-sample or per-batch statistics, so the size of the motion survives
# --------------------------------------------------------------------------------------------

NONORM = dataclasses.replace(TINY, memory="evidence", downsample=2, observed_flow=True, push_input=True, norm="none")


def test_no_norm_keeps_the_size_of_the_input_where_group_norm_divides_it_out():
    """Without biases a conv + ReLU stack is positively homogeneous: twice the input gives twice R_v's
    features, while GroupNorm divides each sample by its own spread and gives the same features."""
    x = torch.rand(3, NONORM.encoder_in_channels, H, W)
    for norm, factor in (("none", 2.0), ("group", 1.0)):
        net = DensePhysNet(dataclasses.replace(NONORM, norm=norm)).eval()
        for m in net.image_encoder.modules():
            if getattr(m, "bias", None) is not None:
                torch.nn.init.zeros_(m.bias)
        with torch.no_grad():
            torch.testing.assert_close(net.image_encoder(2 * x), factor * net.image_encoder(x), rtol=1e-4, atol=1e-4,
                                       msg=lambda m, norm=norm: f"norm={norm}: {m}")
    net = DensePhysNet(NONORM)
    assert not [m for m in net.modules() if isinstance(m, (torch.nn.GroupNorm, torch.nn.modules.batchnorm._BatchNorm))]
    block = ResidualBlock(8, "none")  # starts as the identity, then ReLU
    y = torch.randn(2, 8, 5, 5)
    torch.testing.assert_close(block(y), torch.relu(y))
    assert block.conv1.bias is not None and block.conv2.bias is not None
    with pytest.raises(ValueError, match=r"norm must be one of \('batch', 'group', 'none'\)"):
        dataclasses.replace(NONORM, norm="layer")


def test_no_norm_steps_each_sample_alone_in_train_mode_and_step_equals_sequence_mode():
    net = _make_net(NONORM).train()
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    _assert_sequence_equals_steps(net, td)
    with torch.no_grad():
        both = net.step(td[keys.DEPTH][:, 1], td[keys.ACTION_VECTOR][:, 1], None, td[keys.IS_INIT][:, 1],
                        td[keys.FLOW][:, 1])
        one = net.step(td[keys.DEPTH][:1, 1], td[keys.ACTION_VECTOR][:1, 1], None, td[keys.IS_INIT][:1, 1],
                       td[keys.FLOW][:1, 1])
    torch.testing.assert_close(both.flow[:1], one.flow)
    torch.testing.assert_close(both.r_p[:1], one.r_p)



# --------------------------------------------------------------------------------------------
# flow_head="subpixel": one flow per input pixel of each feature cell, where bilinear blurs outlines
# --------------------------------------------------------------------------------------------

SUBPIXEL = dataclasses.replace(TINY, memory="evidence", downsample=2, observed_flow=True, push_input=True,
                               norm="group", flow_head="subpixel")


def test_the_subpixel_head_starts_as_nearest_upsampling_and_can_draw_a_sharp_edge():
    """At init every pixel of a cell gets the cell's flow (nearest-neighbour upsampling); the memory moves by
    the cells' mean flow; set apart, the sub-pixel weights give a step at one input pixel that bilinear
    upsampling of any 2x2-cell flow cannot make."""
    net = DensePhysNet(SUBPIXEL).eval()
    r_p = torch.randn(3, SUBPIXEL.channels, *SUBPIXEL.feature_size(H, W))
    action = torch.rand(3, ACTION_VECTOR_DIM)
    with torch.no_grad():
        _, cells, flow = net._motion(r_p, action, (H, W))
    torch.testing.assert_close(flow, 2 * F.interpolate(cells, scale_factor=2, mode="nearest"))
    last = net.motion_predictor[-1]
    assert last.out_channels == 2 * 4
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]))  # x flow 1 on the right column
        _, cells, flow = net._motion(r_p, action, (H, W))
    want = torch.zeros(3, 2, H, W)
    want[:, 0, :, 1::2] = 2.0  # one feature pixel is two input pixels
    torch.testing.assert_close(flow, want)
    torch.testing.assert_close(cells, F.avg_pool2d(flow, 2) / 2)
    # the one extra cost: the last conv's 6 more outputs
    fh, fw = SUBPIXEL.feature_size(H, W)
    plain = dataclasses.replace(SUBPIXEL, flow_head="bilinear")
    assert flops_per_frame(SUBPIXEL, H, W) - flops_per_frame(plain, H, W) == SUBPIXEL.predictor_channels[-1] * 6 * 9 * fh * fw


def test_the_subpixel_head_keeps_step_equals_sequence_and_candidates_equal_steps():
    net = _make_net(SUBPIXEL).eval()
    torch.nn.init.normal_(net.motion_predictor[-1].weight, std=0.3)
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    _assert_sequence_equals_steps(net, td)
    _assert_candidates_equal_steps(net, td)


def test_a_flow_head_that_does_not_exist_is_refused_by_name():
    with pytest.raises(ValueError, match=r"flow_head must be one of \('bilinear', 'subpixel'\), got 'bicubic'"):
        dataclasses.replace(SUBPIXEL, flow_head="bicubic")


def test_evidence_average_is_the_running_mean_of_the_evidence_mean(monkeypatch):
    """evidence_average (uniform confidence): A_t is the mean of the evidence of steps 0..t, and
    R_p = S_t the mean of A_0..A_t; the state's count channel is the step number."""
    import densephys.models.densephysnet as dpn

    monkeypatch.setattr(dpn, "forward_splat", lambda features, flow: features)
    cfg = dataclasses.replace(TINY, memory="evidence", evidence_average=True, evidence_confidence="uniform",
                              downsample=2, norm="group")
    net = DensePhysNet(cfg).eval()
    c, steps = cfg.channels, 4
    evidence = [torch.randn(2, c, H // 2, W // 2) for _ in range(steps)]
    calls = iter(evidence)
    monkeypatch.setattr(net.aggregator, "forward", lambda r_v, memory: next(calls))
    td = _inputs((2, steps))
    td[keys.IS_INIT][:, 0] = True
    with torch.no_grad(), net.set_recurrent_mode(True):
        out = net(td)
    means = [torch.stack(evidence[:t + 1]).mean(0) for t in range(steps)]
    state = out[keys.NEXT, keys.MODEL_STATE]
    assert state.shape[2] == 3 * c + 1
    for t in range(steps):
        torch.testing.assert_close(out[keys.R_P][:, t], torch.stack(means[:t + 1]).mean(0))
        torch.testing.assert_close(state[:, t, :c], means[t])  # A_t, read by the evidence
        torch.testing.assert_close(state[:, t, 3 * c], torch.full_like(state[:, t, 3 * c], float(t + 1)))


@pytest.mark.parametrize("motion", ["predicted", "observed"])
def test_evidence_average_step_mode_equals_sequence_mode_and_keeps_the_count(motion):
    """Step = sequence; the step count is not moved with the objects (it stays t + 1 on every cell)
    whichever flow moves the memory."""
    net = _make_net(dataclasses.replace(TINY, memory="evidence", evidence_average=True, downsample=2,
                                        observed_flow=True, memory_motion=motion))
    td = _inputs((2, 3))
    td[keys.IS_INIT][:, 0] = True
    _assert_sequence_equals_steps(net, td)
    with torch.no_grad(), copy.deepcopy(net).eval().set_recurrent_mode(True) as seq_net:
        state = seq_net(td.clone())[keys.NEXT, keys.MODEL_STATE]
    c = TINY.channels
    for t in range(3):
        torch.testing.assert_close(state[:, t, 3 * c], torch.full_like(state[:, t, 3 * c], float(t + 1)))


def test_evidence_average_is_validated():
    with pytest.raises(ValueError, match="evidence_average=True averages .* needs memory='evidence', got memory='warp_mean'"):
        dataclasses.replace(TINY, memory="warp_mean", evidence_average=True)
    with pytest.raises(ValueError, match="evidence_average must be a bool, got 1"):
        dataclasses.replace(TINY, memory="evidence", evidence_average=1)
