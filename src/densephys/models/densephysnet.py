"""DensePhysNet (Xu, Wu, Zeng, Tenenbaum, Song, RSS 2019) as a stateful tensordict module.

The model predicts the optical flow an interaction will cause from the current depth image, the
encoded action and a recurrent memory of the previous interaction. Five parts, as in the paper:

1. image encoder: conv 11x11, 5x5, 3x3, 3x3 (BN + ReLU between; GroupNorm with
   ``norm="group"``) -> ``R_v`` ``[C, H', W']``;
2. multi-step aggregator: ``C = S(g(R_v)) f(R_v) + (1 - S(g(R_v))) M`` (``f``, ``g`` 1x1 convs,
   ``S`` the sigmoid, ``M`` the memory of the previous step), then ``num_res_blocks`` residual
   blocks -> ``R_p`` ``[C, H', W']``; with ``gate_reads_memory`` (not in the paper) the gate is
   ``S(g(R_v) + h(M))``, as a GRU's update gate, so it can keep the memory where it holds
   something;
3. action encoder: an MLP mapping the action vector to ``C`` kernels of ``k x k``;
4. cross-convolution: each channel of ``R_p`` convolved with its own per-sample kernel
   (depthwise) -> ``R_a`` ``[C, H', W']``;
5. motion predictor: four 3x3 convs (32, 32, 32, 2; BN + ReLU between) -> flow ``[2, H, W]``
   in pixels (channel 0 along columns / x, channel 1 along rows / y, as ``keys.FLOW``).

``H' = ceil(H / downsample)``: with ``downsample > 1`` the first conv is strided, the whole
network runs at the lower resolution and the predicted flow is upsampled bilinearly to the
input resolution, its values rescaled from feature pixels to input pixels.

Memory (``DensePhysNetConfig.memory``). The recurrent state ``keys.MODEL_STATE`` is the map the
*next* step's aggregator reads, ``[C, H', W']`` in both modes:

- ``"paper"``: ``R_a`` of the step, unmoved (the paper's form).
- ``"warp"``: ``R_a`` of the step forward-warped by the step's own predicted flow (detached), so
  that at step t+1 the memory lies where the objects are in image t+1. Warping is done at the end
  of step t rather than at the start of step t+1, so the state needs no extra flow channels;
  the two are the same computation. See :func:`forward_splat` for the warp itself.
- ``"warp_both"`` (not in the paper): ``R_p`` and ``R_a`` of the step, stacked (``[2C, H', W']``)
  and forward-warped as in ``"warp"``; the aggregator maps them to ``C`` channels with a 1x1 conv
  before the gate. ``R_a`` has passed through the step's action kernels, so what the memory keeps
  must survive every action's cross-convolution; ``R_p`` carries it unchanged, beside ``R_a``'s
  record of the action taken.
- ``"warp_mean"`` (not in the paper): as ``"warp_both"``, but the ``R_p`` half is the running
  mean of ``R_p`` over the steps since the sequence start, ``A_t = A_{t-1} + (R_p,t - A_{t-1}) / t``
  (``A_{t-1}`` warped with the objects), and a last channel holds the step count ``t``
  (``[2C + 1, H', W']``; the count is not warped). The memory then accumulates the evidence of
  every interaction, where the gate of the other modes can only keep or overwrite it: measured
  on ``"warp_both"``, a ridge read-out of R_p averaged over a sequence's steps decodes friction
  and mass better than R_p of its last step (docs/notebook.md, "More attempts").
- ``"evidence"`` (not in the paper): R_p *is* the memory. The aggregator's output is this step's
  evidence ``E_t``; a 1x1 conv gives its per-pixel, per-channel confidence
  ``c_t = softplus(.) + 1e-3``; the memory is the confidence-weighted mean of the evidence so far,
  ``W_t = W_{t-1} + c_t``, ``R_p,t = A_t = A_{t-1} + c_t (E_t - A_{t-1}) / W_t``, and the state is
  ``[A_t, W_t]`` (``[2C, H', W']``) forward-warped with the objects; the aggregator reads
  ``[A, log(1 + W)]`` through a 1x1 conv. So the flow of every step is predicted from the
  accumulated state itself (the flow loss trains what the memory keeps), and the last step's R_p,
  which the probe reads, holds every step's evidence rather than a rebuilt one.

At the start of a sequence (``is_init`` True) the memory is zeros, whatever the state key holds.

Execution modes, following torchrl's :class:`~torchrl.modules.GRUModule`:

- step mode (default): the input tensordict has any batch shape (``[]`` or ``[B]`` ...), each
  element is one interaction; the state is read from ``MODEL_STATE`` (zeros if absent) and the
  new one written to ``("next", MODEL_STATE)``. This is what a collector or planner calls.
- sequence (recurrent) mode: batch shape ``[..., T]``, time the last batch dim; the module loops
  over time inside ``forward``, using ``MODEL_STATE[..., 0]`` (or zeros) as the initial state,
  carrying its own state afterwards and resetting it wherever ``is_init`` is True. Every step runs
  exactly the computation of step mode, so the numbers are identical to T step-mode calls (in
  train mode too: batch-norm statistics are per time step, over the batch, in both modes).
  Because of that, BatchNorm's running statistics (eval mode) average over time steps whose
  distributions differ (the memory is zero at step 0 and grows); measured at 64x64 this made
  eval-mode flow error ~35% worse than train mode. ``norm="group"`` avoids it.

The mode is chosen by, in order: :meth:`DensePhysNet.set_recurrent_mode` (a context manager on
this module), torchrl's global :class:`torchrl.modules.set_recurrent_mode` context manager (which
torchrl's losses enable), then the constructor's ``default_recurrent_mode``.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from densephys import keys
    >>> from densephys.models import DensePhysNet, DensePhysNetConfig
    >>> cfg = DensePhysNetConfig(channels=8, num_res_blocks=2, image_size=(32, 32))
    >>> net = DensePhysNet(cfg)
    >>> td = TensorDict({keys.DEPTH: torch.rand(4, 3, 1, 32, 32),
    ...                  keys.ACTION_VECTOR: torch.rand(4, 3, 27),
    ...                  keys.IS_INIT: torch.zeros(4, 3, 1, dtype=torch.bool)}, [4, 3])
    >>> with net.set_recurrent_mode(True):
    ...     out = net(td)
    >>> out[keys.PRED_FLOW].shape, out["next", keys.MODEL_STATE].shape
    (torch.Size([4, 3, 2, 32, 32]), torch.Size([4, 3, 8, 32, 32]))
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator
from typing import Literal, NamedTuple

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from densephys import keys
from densephys.actions import ACTION_VECTOR_DIM, COLLIDE, NUM_SPEEDS, NUM_TYPES, PUSH_INDICES

__all__ = [
    "DensePhysNet",
    "DensePhysNetConfig",
    "DensePhysNetOutput",
    "cross_convolution",
    "flops_per_frame",
    "forward_splat",
    "normalize_depth",
    "object_mean_error",
]

MEMORY_MODES = ("paper", "warp", "warp_both", "warp_mean", "evidence")
_MIN_CONFIDENCE = 1e-3
"""Floor of the ``"evidence"`` memory's confidence, so its weight ``W`` never divides by zero."""
NORMS = ("batch", "group", "none")
FLOW_HEADS = ("bilinear", "subpixel")

_SPLAT_MAX_IMPORTANCE = 20.0
"""Cap of the splatting importance ``|flow|`` (feature pixels); ``exp(20)`` is safe in fp32."""
_SPLAT_EPS = 1e-6
OBSERVED_FLOW_SCALE = 0.1
"""The observed-flow channels are the flow in pixels over ``OBSERVED_FLOW_SCALE * width``."""


# --------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DensePhysNetConfig:
    """Sizes and options of :class:`DensePhysNet`; the defaults are the paper's.

    Attributes:
        channels: channels of R_v, R_p and R_a (paper: 32); also the number of action kernels.
        encoder_kernels: kernel sizes of the image encoder's convs (paper: 11, 5, 3, 3); odd.
        downsample: stride of the first encoder conv; features are ``ceil(H / downsample)`` x
            ``ceil(W / downsample)``. 1 is the paper (full 160x160 features).
        num_res_blocks: residual blocks after the gate of the aggregator (paper: 50).
        action_dim: length of the action vector (``ACTION_VECTOR_DIM`` of
            :mod:`densephys.actions`).
        action_hidden: hidden widths of the action encoder MLP (paper: 64, 128, 256, 256, 256,
            512; its output layer has ``channels * kernel_size**2`` units, 800 in the paper).
        kernel_size: size of the action kernels of the cross-convolution (paper: 5); odd.
        predictor_channels: widths of the motion predictor's hidden convs (paper: 32, 32, 32);
            a final 3x3 conv to 2 channels follows.
        memory: ``"paper"`` (R_a of the previous step as is), ``"warp"`` (R_a forward-warped
            by the previous step's predicted flow, detached), ``"warp_both"`` (R_p and R_a,
            warped), ``"warp_mean"`` (the running mean of R_p, R_a and the step count) or
            ``"evidence"`` (R_p is the confidence-weighted mean of every step's evidence; module
            docs).
        depth_scale: metres per unit of the normalised depth (see :func:`normalize_depth`).
        image_size: ``(H, W)`` of the depth images, in pixels; used for the state's shape in
            :meth:`DensePhysNet.make_tensordict_primer` (the network itself is fully
            convolutional).
        channels_last: run the convolutions in ``torch.channels_last`` memory format.
        norm: normalisation after the convs: ``"batch"`` (BatchNorm, the paper) or ``"group"``
            (GroupNorm with ``norm_groups`` groups: per-sample statistics, so train and eval
            mode compute the same function; BatchNorm's running statistics average over the
            time steps of a sequence, whose distributions differ, and eval mode then lags
            train mode; see ``densephys.train``), or ``"none"`` (not in the paper: conv and ReLU only,
            each residual block's second conv starting at zero). GroupNorm divides each sample's
            features by that sample's own statistics, which its one small moving object dominates:
            halving or doubling the observed flow moves the cpu default's first normalised features
            0.76x / 1.16x (docs/notebook.md, "Normalisation squashes the motion's size"), and the
            motion's size is what tells friction and mass; ``"none"`` keeps it (R_p read no better).
        norm_groups: groups of GroupNorm (must divide every normalised width).
        previous_depth: also feed the previous step's normalised depth image to the image
            encoder (a second input channel; not in the paper). It travels in the recurrent state,
            packed space-to-depth (:func:`torch.nn.functional.pixel_unshuffle`) into
            ``downsample**2`` extra channels at the feature resolution, so the state is
            ``[C + downsample**2, H', W']``; it is zeros at a sequence start (the memory's reset).
            With it the encoder sees the before and after of the last interaction directly, where
            the paper's model must compare its memory (where it predicted the object) with the
            current image. Needs ``H`` and ``W`` divisible by ``downsample``.
        observed_flow: also feed the observed motion of the last interaction to the image
            encoder (two more input channels; not in the paper): the root ``keys.FLOW`` the env
            observes after each step (its exact flow in simulation; on real data an estimate from
            the images would be needed), forward-splatted by itself so that each value lies where its
            pixel went, i.e. on the object in the current image, and divided by
            ``OBSERVED_FLOW_SCALE`` times the image width. Zeros at a sequence start and where the
            key is absent. The paper's model must recover the motion by comparing its memory with
            the current image; this gives it directly (the motion is an observation, not the flow
            the model is trained to predict, which is that of the coming interaction).
        observed_length: also feed the length of the observed motion, ``|observed_flow|`` per pixel on
            the same scale, as one more encoder channel (needs ``observed_flow=True``; not in the
            paper). How far an object moved is what tells friction and mass (a linear read-out of
            each kind's mean displacement decodes them at 5.1 / 5.3 bins), and that is a vector
            norm, which ReLU convs over the two flow channels only approximate, while one friction
            bin moves a fast slide by ~0.2 px of ~10. Measured: R_v codes the length to 0.73 px with
            it (0.95 without), but R_p decodes level with the default over 3 seeds (docs/notebook.md).
        expected_flow: also feed the model's own prediction of the last interaction's motion (two
            more encoder channels, beside ``observed_flow``'s, which it needs; not in the paper):
            the flow this module predicted at the previous step, detached, travels in the state
            (packed space-to-depth at the feature resolution, ``2 * downsample**2`` channels after
            ``previous_depth``'s) and is forward-splatted by the *observed* flow, so that each
            value lies on the same pixel as the observed motion it predicted. The encoder then sees
            what it expected beside what happened: their difference is the evidence about the
            properties (an object that slid further than predicted has less friction than the
            memory said), as a filter's innovation. Zeros at a sequence start. Needs ``H`` and ``W``
            divisible by ``downsample``.
        previous_action: the action of the last interaction (the one whose motion ``observed_flow``
            shows) modulates ``R_v`` feature-wise, ``R_v (1 + gamma(a)) + beta(a)`` with ``gamma``,
            ``beta`` from a small MLP whose last layer starts at zero (not in the paper). How far a
            push at a given speed slid the object is what tells its friction; the paper's encoder
            sees the motion but not the push that caused it. The action vector travels in the state,
            broadcast over the map as ``action_dim`` channels after every other part; zeros at a
            sequence start.
        push_input: the last interaction's type and speed (the one-hots
            ``densephys.actions.PUSH_INDICES`` of its action vector, 7 values) as broadcast input
            channels of the image encoder (not in the paper). ``previous_action`` gives the push to
            R_v after the encoder; with this the encoder's convs can relate the observed motion to
            the push that caused it from their first layer (how far a slide went says the friction
            only once its speed is known: ``python -m densephys.oracle``'s speed-blind row). It
            travels in the state as ``previous_action``'s action channels (one copy when both are
            on); zeros at a sequence start. Needs ``action_dim == ACTION_VECTOR_DIM``.
        memory_motion: what moves the memory with the objects between steps (``warp``, ``warp_both``
            and ``evidence`` memories; not in the paper): ``"predicted"`` (default) splats it at the
            end of a step by the step's own predicted flow; ``"observed"`` carries it unmoved and
            splats it at the start of the next step by that step's observed flow (the encoder's
            ``observed_flow`` input, the env's flow; needs ``observed_flow=True``), pooled to the
            feature grid as the mean of the moving pixels of each cell. With the observed motion the
            memory, and the evidence memory's weight, follow the objects as well as the flow input
            does, whatever the prediction's error; a step given no observed flow moves nothing.
        predictor_view: the motion half also reads this frame's ``R_v`` (not in the paper): the
            cross-convolution runs on ``R_p + V(R_v)``, ``V`` a 1x1 conv that starts at zero (so a
            run starts as without it). The probe still reads ``R_p``. The predictor needs the
            object's current outline exactly (the 2-px ring about it holds ~90 % of the loss,
            ``python -m densephys.diagnose``), which only this frame shows; without this path R_p
            must carry it, and the evidence memory learns to weigh its last steps most (its
            confidence grows ~6x over nine steps on the objects). With the outline given fresh,
            R_p is free to gather the properties, which do not change.
        predictor_depth: the motion half also reads this frame's normalised depth (not in the paper):
            the cross-convolution runs on ``R_p + O(x')``, ``x'`` the depth packed to R_p's cells
            (``pixel_unshuffle`` by ``downsample``) and ``O`` a 1x1 conv that starts at zero. It gives
            the predictor the object's current outline, which holds ~90 % of the loss, but not this
            step's motion (a depth frame shows no friction or mass), so the properties still come
            through R_p alone; ``predictor_view`` gives R_v, observed flow included, and the predictor
            then reads the memory little (notebook, "The motion half reading this frame's R_v").
        flow_head: how the motion predictor reaches the input resolution when ``downsample > 1``:
            ``"bilinear"`` (the paper's network has no downsampling; default) upsamples the 2-channel
            flow of the feature cells bilinearly; ``"subpixel"`` (not in the paper) has the last conv
            give ``2 * downsample**2`` channels, one per input pixel of each cell, placed by
            ``pixel_shuffle``, so the flow can change sharply at an object's outline. Measured on the
            cpu data (64x64 flow, 32x32 cells): even the best 32x32 flow, upsampled bilinearly, keeps
            0.079 of zero flow's squared error, about half the trained default's (0.146-0.157), nearly
            all of it in the ring about the outlines. It starts as nearest-neighbour upsampling (the
            sub-pixel weights are copies of each other). The memory moves by the cells' mean flow.
        evidence_confidence: how the ``"evidence"`` memory weighs each step (not in the paper):
            ``"learned"`` (default), the confidence ``c_t`` of a 1x1 conv on the evidence;
            ``"uniform"``, ``c_t = 1`` on every pixel, so R_p is the plain mean of every step's
            evidence where the weight has followed the objects. The learned confidence grows ~6x
            over nine steps on the objects (``python -m densephys.diagnose``), so the last steps
            dominate; the uniform one cannot weigh a step more than another.
        evidence_by_kind: the ``"evidence"`` memory's channels in two halves (not in the paper):
            the first half takes evidence only after a push (slide or slow push), the second only
            after a collision; the first step of a sequence (no interaction yet) feeds both. In the
            default memory a slide overwrites the mass a collision showed (read 0.5-2.0 bins worse
            after a slide). Measured at 2 seeds (docs/notebook.md, lever ``kind``): mass D_err
            7.30 -> 6.60, friction 7.24 -> 7.69; not the default. Reads the last action's type from
            the state, so it needs ``push_input`` or ``previous_action``, and an even number of
            split channels.
        evidence_shared_channels: with ``evidence_by_kind``, this many of the first channels are fed
            at every step as without it, and only the others are split in halves by kind (0:
            all of them are split).
        evidence_kinds: with ``evidence_by_kind``, what a kind is: ``"type"`` (two groups, pushes and
            collisions) or ``"speed"`` (``NUM_SPEEDS + 1`` groups: the slides at each speed, and
            the collisions; a slow push, which has no speed, feeds only the shared channels), each
            kind's motion apart as the exact-motion oracle reads it (pooling the slides' speeds costs
            the oracle 2.0 friction bins). Measured at 2 seeds (lever ``kindspeed``): friction 8.02
            against ``"type"``'s 7.69, mass 6.88; the finer the split, the worse friction; not the
            default. Needs ``channels - evidence_shared_channels`` divisible by the number of groups.
        evidence_average: with ``memory="evidence"``, R_p is the running mean over the steps of the
            evidence memory's mean ``A_t`` (``S_t = S_{t-1} + (A_t - S_{t-1}) / (t + 1)``, moved with the
            objects as ``A`` is), and the predictor reads it; the evidence still reads ``A`` (not in
            the paper). It is the probe's "steps averaged" read-out made part of the network: every
            run so far reads 0.3-0.7 ridge bins better from R_p averaged over the steps than from
            its last step.
        gate_reads_memory: the aggregator's gate also reads the memory, ``S(g(R_v) + h(M))``
            with ``h`` a 1x1 conv (not in the paper, whose gate reads ``R_v`` alone): as a GRU's
            update gate, it can then keep the memory where the memory holds something, instead
            of deciding from the current image alone where to overwrite it.
        object_weight: weight of the object pixels (segmentation at t > 0) in the flow loss,
            the background's being 1; the loss is the weighted mean of the squared flow error.
            1.0 is the paper's plain MSE (the default). Larger values are a remedy for the
            zero-flow plateau at the start of training, where predicting no motion is a good
            fit of the ~95% background pixels.
        object_mean_weight: extra weight of each object's *mean* flow error in the loss (not in
            the paper; 0, the default, is the paper's loss). The squared error over an object's
            pixels is its mean error squared times its pixel count plus the spread around that
            mean (edges, rotation); the interaction's outcome that the properties set (how far
            the object slid, how fast the collision pushed it) lies in the mean, the spread is
            mostly the shape. The loss adds ``object_mean_weight`` times that mean part,
            ``sum_k n_k |mean_k(pred - target)|^2`` over the objects of the segmentation at t,
            normalised as the plain MSE is (per pixel and flow channel), so that 1 doubles the
            mean part's weight. Needs ``keys.SEGMENTATION`` in the batch.
        property_head_weight: **the supervised upper bound, not self-supervised** (never a default):
            with a weight > 0 a linear head reads each object's mean R_p (over its cells in the
            segmentation at t; standardised per channel over the batch's objects by a BatchNorm1d
            without affine, as the probe's decoders standardise theirs) at every step and the loss
            adds this weight times the 30-way
            cross-entropies of its friction and mass bins (the labels of
            ``Sequences.training_input(labels=True)``). It says what this network and budget could
            hold if told the properties; the probe still reads R_p with its own decoders.
        property_bins: bins of each property's labels for that head (the label grid's,
            ``densephys.envs.properties.NUM_BINS``; models do not import the envs).
    """

    channels: int = 32
    encoder_kernels: tuple[int, ...] = (11, 5, 3, 3)
    downsample: int = 1
    num_res_blocks: int = 50
    action_dim: int = ACTION_VECTOR_DIM
    action_hidden: tuple[int, ...] = (64, 128, 256, 256, 256, 512)
    kernel_size: int = 5
    predictor_channels: tuple[int, ...] = (32, 32, 32)
    memory: Literal["paper", "warp", "warp_both", "warp_mean", "evidence"] = "paper"
    depth_scale: float = 0.05
    image_size: tuple[int, int] = (160, 160)
    channels_last: bool = False
    norm: Literal["batch", "group", "none"] = "batch"
    norm_groups: int = 8
    object_weight: float = 1.0
    previous_depth: bool = False
    observed_flow: bool = False
    observed_length: bool = False
    expected_flow: bool = False
    previous_action: bool = False
    push_input: bool = False
    memory_motion: Literal["predicted", "observed"] = "predicted"
    evidence_confidence: Literal["learned", "uniform"] = "learned"
    evidence_by_kind: bool = False
    evidence_shared_channels: int = 0
    evidence_kinds: Literal["type", "speed"] = "type"
    evidence_average: bool = False
    predictor_view: bool = False
    predictor_depth: bool = False
    flow_head: Literal["bilinear", "subpixel"] = "bilinear"
    gate_reads_memory: bool = False
    object_mean_weight: float = 0.0
    property_head_weight: float = 0.0
    property_bins: int = 30

    @property
    def encoder_in_channels(self) -> int:
        """Input channels of the image encoder: the depth, plus the previous depth, the two
        observed-flow channels and their length, the two expected-flow and the push's channels
        where enabled."""
        return (1 + int(self.previous_depth) + 2 * int(self.observed_flow) + int(self.observed_length)
                + 2 * int(self.expected_flow) + len(PUSH_INDICES) * int(self.push_input))

    @property
    def flow_cells(self) -> int:
        """Flows the motion predictor gives per feature cell: ``downsample**2`` with the sub-pixel head, else 1."""
        return self.downsample**2 if self.flow_head == "subpixel" else 1

    @property
    def carries_action(self) -> bool:
        """Whether the state carries the last action (``previous_action`` or ``push_input``)."""
        return self.previous_action or self.push_input

    def __post_init__(self) -> None:
        # hydra / yaml give lists: store tuples so the config stays hashable and frozen
        for name in ("encoder_kernels", "action_hidden", "predictor_channels", "image_size"):
            value = getattr(self, name)
            if isinstance(value, (list, tuple)):
                object.__setattr__(self, name, tuple(value))
        for name in ("channels", "downsample", "action_dim", "kernel_size", "norm_groups", "property_bins"):
            _check_int(name, getattr(self, name), minimum=1)
        _check_int("num_res_blocks", self.num_res_blocks, minimum=0)
        _check_int_tuple("encoder_kernels", self.encoder_kernels, odd=True, min_len=1)
        _check_int_tuple("action_hidden", self.action_hidden, odd=False, min_len=0)
        _check_int_tuple("predictor_channels", self.predictor_channels, odd=False, min_len=0)
        _check_int_tuple("image_size", self.image_size, odd=False, min_len=2, max_len=2)
        if self.kernel_size % 2 == 0:
            raise ValueError(
                f"DensePhysNetConfig.kernel_size must be odd (so 'same' padding is symmetric), "
                f"got {self.kernel_size!r}"
            )
        if self.memory not in MEMORY_MODES:
            raise ValueError(
                f"DensePhysNetConfig.memory must be one of {MEMORY_MODES}, got {self.memory!r}"
            )
        if (
            isinstance(self.depth_scale, bool)
            or not isinstance(self.depth_scale, (int, float))
            or not math.isfinite(self.depth_scale)
            or self.depth_scale <= 0
        ):
            raise ValueError(
                f"DensePhysNetConfig.depth_scale must be a positive finite number of metres, "
                f"got {self.depth_scale!r}"
            )
        if self.norm not in NORMS:
            raise ValueError(f"DensePhysNetConfig.norm must be one of {NORMS}, got {self.norm!r}")
        if self.norm == "group":
            widths = (self.channels, *self.predictor_channels)
            bad = [w for w in widths if w % self.norm_groups]
            if bad:
                raise ValueError(
                    f"DensePhysNetConfig.norm_groups must divide every normalised width "
                    f"(channels and predictor_channels {widths}), got {self.norm_groups!r}"
                )
        self._check_options()

    def _check_options(self) -> None:
        """The loss weights and the options beyond the paper (part of ``__post_init__``)."""
        if (isinstance(self.object_weight, bool) or not isinstance(self.object_weight, (int, float))
                or not math.isfinite(self.object_weight) or self.object_weight <= 0):
            raise ValueError(
                f"DensePhysNetConfig.object_weight must be a positive finite number, got {self.object_weight!r}"
            )
        for name in ("object_mean_weight", "property_head_weight"):
            value = getattr(self, name)
            if (isinstance(value, bool) or not isinstance(value, (int, float))
                    or not math.isfinite(value) or value < 0):
                raise ValueError(f"DensePhysNetConfig.{name} must be a finite number >= 0, got {value!r}")
        for name in ("previous_depth", "observed_flow", "observed_length", "expected_flow", "previous_action", "push_input",
                     "predictor_view", "predictor_depth", "gate_reads_memory", "evidence_by_kind", "evidence_average"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"DensePhysNetConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if self.push_input and self.action_dim != ACTION_VECTOR_DIM:
            raise ValueError(f"DensePhysNetConfig.push_input reads the action vector's type and speed one-hots, "
                             f"so it needs action_dim={ACTION_VECTOR_DIM}, got action_dim={self.action_dim}")
        for name in ("previous_depth", "expected_flow"):
            if getattr(self, name) and any(v % self.downsample for v in self.image_size):
                raise ValueError(
                    f"DensePhysNetConfig.{name} needs image_size divisible by downsample "
                    f"({self.downsample}), got {self.image_size!r}"
                )
        if self.memory_motion not in ("predicted", "observed"):
            raise ValueError(f"DensePhysNetConfig.memory_motion must be 'predicted' or 'observed', "
                             f"got {self.memory_motion!r}")
        if self.memory_motion == "observed" and (self.memory not in ("warp", "warp_both", "evidence")
                                                 or not self.observed_flow):
            raise ValueError(
                "DensePhysNetConfig.memory_motion='observed' moves a warped memory by the observed flow input: it "
                f"needs memory in ('warp', 'warp_both', 'evidence') and observed_flow=True, got "
                f"memory={self.memory!r}, observed_flow={self.observed_flow!r}")
        if self.flow_head not in FLOW_HEADS:
            raise ValueError(f"DensePhysNetConfig.flow_head must be one of {FLOW_HEADS}, got {self.flow_head!r}")
        if self.evidence_confidence not in ("learned", "uniform"):
            raise ValueError(f"DensePhysNetConfig.evidence_confidence must be 'learned' or 'uniform', "
                             f"got {self.evidence_confidence!r}")
        if self.evidence_confidence == "uniform" and self.memory != "evidence":
            raise ValueError("DensePhysNetConfig.evidence_confidence='uniform' weighs the evidence memory's steps: "
                             f"it needs memory='evidence', got memory={self.memory!r}")
        self._check_evidence_by_kind()
        if self.evidence_average and self.memory != "evidence":
            raise ValueError("DensePhysNetConfig.evidence_average=True averages the evidence memory's mean over the "
                             f"steps: it needs memory='evidence', got memory={self.memory!r}")
        if self.observed_length and not self.observed_flow:
            raise ValueError("DensePhysNetConfig.observed_length=True is the length of the observed motion: it needs "
                             "observed_flow=True, got observed_flow=False")
        if self.expected_flow and not self.observed_flow:
            raise ValueError(
                "DensePhysNetConfig.expected_flow=True needs observed_flow=True (the expected "
                "motion is placed, and read, beside the observed one), got observed_flow=False"
            )
        if not isinstance(self.channels_last, bool):
            raise ValueError(
                f"DensePhysNetConfig.channels_last must be a bool, got {self.channels_last!r}"
            )

    @property
    def evidence_groups(self) -> int:
        """How many groups ``evidence_by_kind`` splits the non-shared channels into."""
        return NUM_SPEEDS + 1 if self.evidence_kinds == "speed" else 2

    def _check_evidence_by_kind(self) -> None:
        shared = self.evidence_shared_channels
        if isinstance(shared, bool) or not isinstance(shared, int) or not 0 <= shared < self.channels:
            raise ValueError(f"DensePhysNetConfig.evidence_shared_channels must be an int in [0, channels="
                             f"{self.channels}), got {shared!r}")
        if self.evidence_kinds not in ("type", "speed"):
            raise ValueError(f"DensePhysNetConfig.evidence_kinds must be 'type' or 'speed', got {self.evidence_kinds!r}")
        for name, off in (("evidence_shared_channels", 0), ("evidence_kinds", "type")):
            if getattr(self, name) != off and not self.evidence_by_kind:
                raise ValueError(f"DensePhysNetConfig.{name}={getattr(self, name)!r} shapes evidence_by_kind's "
                                 "split: it needs evidence_by_kind=True")
        groups = self.evidence_groups
        if self.evidence_by_kind and (self.memory != "evidence" or not self.carries_action
                                      or (self.channels - shared) % groups):
            raise ValueError(
                "DensePhysNetConfig.evidence_by_kind=True splits the evidence memory's channels by the last "
                "interaction's kind: it needs memory='evidence', push_input or previous_action (the last action "
                f"in the state) and split channels (channels - evidence_shared_channels) divisible by {groups} "
                f"(evidence_kinds={self.evidence_kinds!r}), got memory={self.memory!r}, push_input="
                f"{self.push_input!r}, previous_action={self.previous_action!r}, channels={self.channels!r}, "
                f"evidence_shared_channels={shared!r}")

    def feature_size(self, height: int | None = None, width: int | None = None) -> tuple[int, int]:
        """Feature-map size ``(H', W')`` for an image of ``height x width`` (default: image_size)."""
        h = self.image_size[0] if height is None else height
        w = self.image_size[1] if width is None else width
        return -(-h // self.downsample), -(-w // self.downsample)


def _check_int(name: str, value: object, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"DensePhysNetConfig.{name} must be an int >= {minimum}, got {value!r}")


def _check_int_tuple(
    name: str, value: object, odd: bool, min_len: int, max_len: int | None = None
) -> None:
    what = "odd positive ints" if odd else "positive ints"
    length = f"at least {min_len}" if max_len is None else f"exactly {min_len}"
    ok = isinstance(value, tuple) and min_len <= len(value) <= (max_len or len(value))
    ok = ok and all(
        isinstance(v, int) and not isinstance(v, bool) and v > 0 and (not odd or v % 2 == 1)
        for v in value  # type: ignore[union-attr]
    )
    if not ok:
        raise ValueError(
            f"DensePhysNetConfig.{name} must be a tuple of {length} {what}, got {value!r}"
        )


# --------------------------------------------------------------------------------------------
# functional pieces
# --------------------------------------------------------------------------------------------


def normalize_depth(depth: torch.Tensor, scale: float) -> torch.Tensor:
    """Height above the background, from a depth image in metres.

    Each image's background depth is the median of its valid pixels (depth > 0 and finite; the
    table fills most of the view, so this is the table's depth near the centre). The output is
    ``(median - depth) / scale``: 0 on the table, positive on objects (closer to the camera than
    the table), in units of ``scale`` metres (default 5 cm, so an object a few cm tall is ~1).
    Pixels without a hit (depth 0) map to 0, i.e. they are treated as background. An image with
    no valid pixel maps to zeros.

    Args:
        depth: ``[N, 1, H, W]`` depth in metres along the camera axis, 0 where nothing is hit.
        scale: metres per output unit.

    Returns:
        ``[N, 1, H, W]`` normalised depth, same dtype and memory format as ``depth``.
    """
    valid = (depth > 0) & torch.isfinite(depth)
    flat = torch.where(valid, depth, torch.nan).flatten(1)  # [N, H*W]
    median = torch.nanmedian(flat, dim=1).values.nan_to_num(0.0)  # [N]
    height = (median.view(-1, 1, 1, 1) - depth) / scale  # [N, 1, H, W]
    return torch.where(valid, height, torch.zeros_like(height))


def cross_convolution(features: torch.Tensor, kernels: torch.Tensor) -> torch.Tensor:
    """Convolve each channel of each sample with its own kernel ('same' padding, stride 1).

    Implemented as one grouped convolution with the batch folded into the channels, so it works
    for any batch size (1 included) in one call.

    Args:
        features: ``[N, C, H, W]``.
        kernels: ``[N, C, k, k]`` with ``k`` odd.

    Returns:
        ``[N, C, H, W]``: ``out[n, c] = conv2d(features[n, c], kernels[n, c])`` (cross-correlation,
        as :func:`torch.nn.functional.conv2d`).
    """
    n, c, h, w = features.shape
    if kernels.shape[:2] != (n, c) or kernels.shape[-1] != kernels.shape[-2]:
        raise ValueError(
            f"cross_convolution: kernels must be [N, C, k, k] = [{n}, {c}, k, k], "
            f"got {tuple(kernels.shape)}"
        )
    k = kernels.shape[-1]
    dtype = features.dtype
    # float32 whatever the caller's dtype, and channels_last where a gradient will be taken.
    # Measured on the 2-core Xeon (32 x 32x32 features, k = 5, one thread): forward + backward of
    # 16 samples 12.8 ms channels_last, 18.2 ms contiguous, 20-45 ms in bfloat16 (oneDNN's
    # depthwise weight gradient); forward alone of 64 samples (a planner's candidates) 57 ms
    # channels_last, 12 ms contiguous.
    grad = torch.is_grad_enabled() and (features.requires_grad or kernels.requires_grad)
    fmt_in = torch.channels_last if grad else torch.contiguous_format
    with torch.autocast(features.device.type, enabled=False):
        out = F.conv2d(
            features.float().reshape(1, n * c, h, w).contiguous(memory_format=fmt_in),
            kernels.float().reshape(n * c, 1, k, k),  # [N*C, 1, k, k]
            padding=k // 2,
            groups=n * c,
        )  # [1, N*C, H, W]
    fmt = torch.channels_last if features.is_contiguous(memory_format=torch.channels_last) and not \
        features.is_contiguous() else torch.contiguous_format
    return out.reshape(n, c, h, w).to(dtype).contiguous(memory_format=fmt)  # the features' dtype and format


def feature_flow(flow: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``[N, 2, H, W]`` flow in input pixels -> ``[N, 2, h, w]`` in feature pixels (``H / h`` input
    pixels each): per feature cell the mean flow of its moving input pixels (0 where none moves),
    so a cell an object's edge crosses moves as the object does."""
    flow = flow.float()
    h, w = int(size[0]), int(size[1])
    if flow.shape[-2:] == (h, w):
        return flow
    moving = (flow.abs().sum(1, keepdim=True) > 0).float()
    summed = F.adaptive_avg_pool2d(flow * moving, (h, w))
    share = F.adaptive_avg_pool2d(moving, (h, w))
    mean = torch.where(share > 0, summed / share.clamp_min(1e-12), torch.zeros_like(summed))
    return mean * mean.new_tensor([w / flow.shape[-1], h / flow.shape[-2]]).view(1, 2, 1, 1)


def forward_splat(features: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """Forward-warp ``features`` by ``flow`` with bilinear softmax splatting.

    Every source pixel ``p`` is moved to ``p + flow(p)`` and its features are distributed over
    the four surrounding target pixels with bilinear weights, each multiplied by the importance
    ``exp(min(|flow(p)|, 20))`` so that moving pixels win over the static ones they land on (a
    moving object occludes the table it slides over). Each target pixel is the weighted mean of
    what lands on it; a pixel nothing lands on (where an object moved away from) is 0.
    Contributions landing outside the image are dropped.

    The weights depend only on ``flow`` and are not differentiated (``flow`` is detached); the
    output is linear in, and differentiable with respect to, ``features``.

    Args:
        features: ``[N, C, H, W]``.
        flow: ``[N, 2, H, W]`` displacement in pixels of the same grid (channel 0 along columns
            / x, channel 1 along rows / y).

    Returns:
        ``[N, C, H, W]`` warped features.
    """
    n, c, h, w = features.shape
    out_dtype = features.dtype
    # positions and weights in float32 whatever the features' dtype: pixel indices up to H*W are
    # not exact in bfloat16 (8 bits of mantissa)
    features = features.float()
    # a non-finite flow (a diverging model) moves nothing, and a huge one lands outside: either way
    # the indices below stay valid, and the non-finite values reach the loss, whose guard stops the run
    limit = float(2 * (h + w))
    flow = torch.nan_to_num(flow.detach().float(), nan=0.0, posinf=limit, neginf=-limit).clamp(-limit, limit)
    rows = torch.arange(h, device=features.device, dtype=torch.float32).view(1, h, 1)
    cols = torch.arange(w, device=features.device, dtype=torch.float32).view(1, 1, w)
    tx = cols + flow[:, 0]  # [N, H, W] target column
    ty = rows + flow[:, 1]  # [N, H, W] target row
    # hypot, not flow.norm(dim=1): the reduction over a 2-long strided dim took ~100x longer on CPU
    importance = torch.exp(torch.hypot(flow[:, 0], flow[:, 1]).clamp(max=_SPLAT_MAX_IMPORTANCE))  # [N, H, W]
    x0 = torch.floor(tx)
    y0 = torch.floor(ty)
    fx = tx - x0
    fy = ty - y0
    src = features.reshape(n, c, h * w)  # [N, C, H*W]
    num = torch.zeros_like(src)  # [N, C, H*W]
    den = src.new_zeros(n, 1, h * w)  # [N, 1, H*W]
    for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        xi = x0 + dx
        yi = y0 + dy
        bilinear = (fx if dx else 1 - fx) * (fy if dy else 1 - fy)  # [N, H, W]
        inside = (xi >= 0) & (xi <= w - 1) & (yi >= 0) & (yi <= h - 1)
        weight = torch.where(inside, bilinear * importance, 0.0).reshape(n, 1, h * w)
        index = (yi.clamp(0, h - 1) * w + xi.clamp(0, w - 1)).long().reshape(n, 1, h * w)
        num = num.scatter_add(2, index.expand(n, c, h * w), src * weight)
        den = den.scatter_add(2, index, weight)
    return (num / den.clamp_min(_SPLAT_EPS)).view(n, c, h, w).to(out_dtype)


def flops_per_frame(cfg: DensePhysNetConfig, height: int, width: int) -> int:
    """Multiply-accumulates (MACs) of one forward step of one frame, computed analytically.

    Counts the weights of every convolution and linear layer applied at every output position
    (the cross-convolution included); batch norm, activations, the gate's element-wise products,
    depth normalisation, warping and the flow upsampling are not counted (they are O(C H' W')
    and a few percent at most). Despite the name this is a MAC count: FLOPs ~= 2 x MACs.

    Args:
        cfg: model configuration.
        height: image height in pixels.
        width: image width in pixels.

    Returns:
        MACs per frame (int).
    """
    h, w = cfg.feature_size(height, width)
    hw = h * w
    c = cfg.channels
    macs = 0
    c_in = cfg.encoder_in_channels
    for k in cfg.encoder_kernels:  # image encoder
        macs += c_in * c * k * k * hw
        c_in = c
    macs += 2 * c * c * hw  # gate: f and g, 1x1
    if cfg.memory in ("warp_both", "warp_mean", "evidence"):
        macs += (2 * c + (cfg.memory == "warp_mean")) * c * hw  # the memory's 1x1 map from 2C (+ 1) to C
    if cfg.memory == "evidence" and cfg.evidence_confidence == "learned":
        macs += c * c * hw  # the confidence's 1x1
    if cfg.gate_reads_memory:
        macs += c * c * hw  # the gate's 1x1 on the memory
    if cfg.predictor_view:
        macs += c * c * hw  # the view's 1x1 into the motion half
    if cfg.predictor_depth:
        macs += cfg.downsample**2 * c * hw  # the outline's 1x1 from this frame's packed depth
    if cfg.previous_action:
        macs += cfg.action_dim * 64 + 64 * 2 * c + c * hw  # the FiLM MLP and its scale of R_v
    macs += cfg.num_res_blocks * 2 * c * c * 9 * hw  # residual blocks
    dims = (cfg.action_dim, *cfg.action_hidden, c * cfg.kernel_size**2)
    macs += sum(a * b for a, b in zip(dims[:-1], dims[1:]))  # action encoder
    macs += c * cfg.kernel_size**2 * hw  # cross-convolution (depthwise)
    c_in = c
    for c_out in (*cfg.predictor_channels, 2 * cfg.flow_cells):  # motion predictor
        macs += c_in * c_out * 9 * hw
        c_in = c_out
    return int(macs)


# --------------------------------------------------------------------------------------------
# sub-networks
# --------------------------------------------------------------------------------------------


def _norm_layer(channels: int, norm: str = "batch", groups: int = 8) -> nn.Module:
    """BatchNorm2d, GroupNorm or nothing over ``channels`` (see ``DensePhysNetConfig.norm``)."""
    if norm == "group":
        return nn.GroupNorm(groups, channels)
    if norm == "none":
        return nn.Identity()
    return nn.BatchNorm2d(channels)


@torch.no_grad()
def _start_as_nearest(conv: nn.Conv2d, cells: int) -> None:
    """Make a sub-pixel head's ``cells`` outputs per flow channel copies of its first, so that it starts
    as nearest-neighbour upsampling (nothing to do for ``cells == 1``)."""
    if cells > 1:
        conv.weight.copy_(conv.weight[::cells].repeat_interleave(cells, 0))
        conv.bias.copy_(conv.bias[::cells].repeat_interleave(cells, 0))


def _conv_stack(
    widths: tuple[int, ...],
    kernels: tuple[int, ...],
    first_stride: int = 1,
    norm: str = "batch",
    groups: int = 8,
) -> nn.Sequential:
    """Convs ``widths[i] -> widths[i+1]`` ('same' padding) with norm + ReLU between them."""
    layers: list[nn.Module] = []
    n = len(kernels)
    for i, k in enumerate(kernels):
        last = i == n - 1
        layers.append(
            nn.Conv2d(
                widths[i],
                widths[i + 1],
                k,
                stride=first_stride if i == 0 else 1,
                padding=k // 2,
                bias=last or norm == "none",  # a norm follows every conv but the last
            )
        )
        if not last:
            layers += [_norm_layer(widths[i + 1], norm, groups), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class ResidualBlock(nn.Module):
    """ResNet basic block ``relu(x + bn(conv(relu(bn(conv(x))))))``, 3x3 convs, C channels.

    The second BN's scale starts at zero so each block starts as the identity (then ReLU), which
    keeps a 50-block stack trainable from the first step; with ``norm="none"`` the second conv's
    weight and bias start at zero instead (and the convs have biases).
    """

    def __init__(self, channels: int, norm: str = "batch", groups: int = 8) -> None:
        super().__init__()
        bias = norm == "none"
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1, bias=bias)
        self.bn1 = _norm_layer(channels, norm, groups)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=bias)
        self.bn2 = _norm_layer(channels, norm, groups)
        if norm == "none":
            nn.init.zeros_(self.conv2.weight)
            nn.init.zeros_(self.conv2.bias)
        else:
            nn.init.zeros_(self.bn2.weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[N, C, H, W] -> [N, C, H, W]``."""
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        return F.relu(x + self.bn2(self.conv2(y)))


class Aggregator(nn.Module):
    """Gate ``C = S(g(R_v)) f(R_v) + (1 - S(g(R_v))) M`` then residual blocks -> R_p; with
    ``gate_reads_memory`` the gate is ``S(g(R_v) + h(M))``."""

    def __init__(self, channels: int, num_res_blocks: int, norm: str = "batch", groups: int = 8,
                 memory_channels: int | None = None, gate_reads_memory: bool = False) -> None:
        super().__init__()
        self.f = nn.Conv2d(channels, channels, 1)
        self.g = nn.Conv2d(channels, channels, 1)
        self.h = nn.Conv2d(channels, channels, 1, bias=False) if gate_reads_memory else None
        # a memory of other width is mapped to ``channels`` first (memory="warp_both", "warp_mean")
        mc = channels if memory_channels is None else memory_channels
        self.m = nn.Conv2d(mc, channels, 1) if mc != channels else None
        self.blocks = nn.Sequential(
            *(ResidualBlock(channels, norm, groups) for _ in range(num_res_blocks))
        )

    def forward(self, r_v: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        """``R_v`` ``[N, C, H', W']`` and memory ``[N, C or memory_channels, H', W']`` -> ``R_p``
        ``[N, C, H', W']``."""
        if self.m is not None:
            memory = self.m(memory)
        logits = self.g(r_v)
        if self.h is not None:
            logits = logits + self.h(memory)
        gate = torch.sigmoid(logits)
        combined = gate * self.f(r_v) + (1 - gate) * memory
        return self.blocks(combined)


class ActionEncoder(nn.Module):
    """MLP (ReLU between layers) from the action vector to ``C`` kernels of ``k x k``."""

    def __init__(self, action_dim: int, hidden: tuple[int, ...], channels: int, kernel_size: int):
        super().__init__()
        dims = (action_dim, *hidden, channels * kernel_size**2)
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
            layers.append(nn.Linear(a, b))
            if i < len(dims) - 2:
                layers.append(nn.ReLU(inplace=True))
        self.mlp = nn.Sequential(*layers)
        self.channels = channels
        self.kernel_size = kernel_size

    def forward(self, action: torch.Tensor) -> torch.Tensor:
        """``[N, action_dim]`` -> kernels ``[N, C, k, k]``."""
        k = self.kernel_size
        return self.mlp(action).view(-1, self.channels, k, k)


def object_mean_error(pred: torch.Tensor, target: torch.Tensor, segmentation: torch.Tensor) -> torch.Tensor:
    """The objects' mean-flow part of the squared error, per pixel and flow channel:
    ``sum_k n_k |mean_k(pred - target)|^2 / (frames * 2 * H * W)`` over the objects ``k`` of
    ``segmentation`` (ids > 0; ``n_k`` their pixel counts), in float32.

    The squared error over an object's pixels is this term plus the spread of the error around
    its mean, so it is at most the plain MSE's share of the object pixels (see
    ``DensePhysNetConfig.object_mean_weight``).

    Args:
        pred, target: ``[..., 2, H, W]`` flow.
        segmentation: ``[..., H, W]`` integer ids (0 background), broadcastable to ``pred``'s
            leading dims.
    """
    diff = pred.float() - target.to(device=pred.device, dtype=torch.float32)
    lead = diff.shape[:-3]
    ids = segmentation.to(device=pred.device).long().expand(*lead, *diff.shape[-2:])
    n = int(ids.max()) + 1 if ids.numel() else 1
    onehot = F.one_hot(ids, n)[..., 1:].to(diff.dtype)  # [..., H, W, n-1], the objects only
    sums = torch.einsum("...chw,...hwk->...ck", diff, onehot)  # [..., 2, n-1]
    counts = onehot.sum((-3, -2)).unsqueeze(-2)  # [..., 1, n-1]
    part = (sums.square() / counts.clamp_min(1)).sum()
    return part / diff.numel()


# --------------------------------------------------------------------------------------------
# the module
# --------------------------------------------------------------------------------------------


class DensePhysNetOutput(NamedTuple):
    """Tensors of one step (``N`` frames).

    Attributes:
        flow: ``[N, 2, H, W]`` predicted flow in input pixels.
        r_v: ``[N, C, H', W']`` visual representation.
        r_p: ``[N, C, H', W']`` physical representation.
        r_a: ``[N, C, H', W']`` action-state representation.
        next_state: ``[N, C, H', W']`` memory for the next step (R_a, warped in "warp" mode;
            ``[N, 2C, H', W']`` R_p and R_a, warped, in "warp_both" mode; ``[N, 2C + 1, H', W']``
            the running mean of R_p and R_a, warped, and the step count in "warp_mean" mode).
        r_m: ``[N, C, H', W']`` the memory's own state after this step, in this step's frame
            (before it is moved to the next one): the running mean ``A_t`` of R_p in
            "warp_mean" mode, R_p in "warp_both" mode, R_a otherwise. The probe decodes it as
            ``R_m`` beside ``R_p``: what the memory keeps, whether or not R_p reads it back.
    """

    flow: torch.Tensor
    r_v: torch.Tensor
    r_p: torch.Tensor
    r_a: torch.Tensor
    next_state: torch.Tensor
    r_m: torch.Tensor


def _zero_conv(cin: int, cout: int) -> nn.Conv2d:
    """A 1x1 conv from ``cin`` to ``cout`` channels whose weight and bias start at zero."""
    conv = nn.Conv2d(cin, cout, 1)
    nn.init.zeros_(conv.weight)
    nn.init.zeros_(conv.bias)
    return conv


class DensePhysNet(TensorDictModuleBase):
    """DensePhysNet as a recurrent tensordict module (see the module docstring).

    Keys read (shapes after the tensordict's batch shape ``*B``):

    - ``keys.DEPTH`` ``[1, H, W]`` float, metres (0 where nothing is hit); normalised inside
      with :func:`normalize_depth`.
    - ``keys.ACTION_VECTOR`` ``[action_dim]`` float (:func:`densephys.actions.encode_action`).
    - ``keys.IS_INIT`` ``[1]`` bool, optional (False if absent): True zeroes the memory.
    - ``keys.MODEL_STATE`` ``[C, H', W']`` float, optional (zeros if absent): the memory written
      by the previous step. In sequence mode only time index 0 is read.
    - ``keys.FLOW`` ``[2, H, W]`` float, optional, read only with ``config.observed_flow``: the
      observed motion of the last interaction in pixels (what the env observes after a step; zeros
      at a sequence start). A dataset's :meth:`~densephys.data.sequences.Sequences.model_input`
      gives it.

    Keys written: ``keys.PRED_FLOW`` ``[2, H, W]`` (pixels), ``keys.R_V``, ``keys.R_P``,
    ``keys.R_A`` ``[C, H', W']`` and ``("next", keys.MODEL_STATE)`` ``[C, H', W']``.

    Inputs are moved to the module's device and dtype; with ``channels_last`` they are also
    converted to that memory format.

    Args:
        config: a :class:`DensePhysNetConfig` (default: the paper's).
        default_recurrent_mode: the mode when neither :meth:`set_recurrent_mode` nor torchrl's
            ``set_recurrent_mode`` context says otherwise; False is step mode.
        **overrides: config fields replacing those of ``config``
            (``DensePhysNet(channels=8, num_res_blocks=2)``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from densephys import keys
        >>> net = DensePhysNet(channels=8, num_res_blocks=2, image_size=(32, 32))
        >>> td = TensorDict({keys.DEPTH: torch.rand(2, 1, 32, 32),
        ...                  keys.ACTION_VECTOR: torch.rand(2, 27),
        ...                  keys.IS_INIT: torch.ones(2, 1, dtype=torch.bool)}, [2])
        >>> net(td)[keys.R_P].shape
        torch.Size([2, 8, 32, 32])
    """

    in_keys = [keys.DEPTH, keys.ACTION_VECTOR, keys.IS_INIT, keys.MODEL_STATE]
    out_keys = [keys.PRED_FLOW, keys.R_V, keys.R_P, keys.R_A, keys.R_M, (keys.NEXT, keys.MODEL_STATE)]
    predicts_flow: bool = True
    """It writes ``keys.PRED_FLOW`` (see :mod:`densephys.models.registry`)."""
    reads_what_if: bool = True
    """Its :meth:`training_loss` supervises what-if actions (``train.what_if``) when the batch has them."""

    @property
    def reads_labels(self) -> bool:
        """Whether :meth:`training_loss` reads the property labels (``property_head_weight > 0``:
        the supervised upper bound); the pipeline then asks ``training_input(labels=True)``."""
        return self.property_head is not None

    def __init__(
        self,
        config: DensePhysNetConfig | None = None,
        *,
        default_recurrent_mode: bool = False,
        **overrides: object,
    ) -> None:
        super().__init__()
        cfg = config if config is not None else DensePhysNetConfig()
        if not isinstance(cfg, DensePhysNetConfig):
            raise ValueError(f"config must be a DensePhysNetConfig or None, got {type(cfg)!r}")
        if overrides:
            names = {f.name for f in dataclasses.fields(DensePhysNetConfig)}
            unknown = sorted(set(overrides) - names)
            if unknown:
                raise ValueError(
                    f"unknown DensePhysNetConfig field(s) {unknown}; expected some of {sorted(names)}"
                )
            cfg = dataclasses.replace(cfg, **overrides)  # type: ignore[arg-type]
        self.config = cfg
        if cfg.observed_flow:
            self.in_keys = [*self.in_keys, keys.FLOW]
        self._default_recurrent_mode = bool(default_recurrent_mode)
        self._recurrent_override: bool | None = None
        c = cfg.channels
        self.image_encoder = _conv_stack(
            (cfg.encoder_in_channels,) + (c,) * len(cfg.encoder_kernels),
            cfg.encoder_kernels,
            first_stride=cfg.downsample,
            norm=cfg.norm,
            groups=cfg.norm_groups,
        )
        read = 2 * c if cfg.memory == "evidence" else self.memory_channels  # the evidence reads [A, log1p W]
        self.aggregator = Aggregator(c, cfg.num_res_blocks, cfg.norm, cfg.norm_groups, read, cfg.gate_reads_memory)
        self.confidence = (nn.Conv2d(c, c, 1) if cfg.memory == "evidence" and cfg.evidence_confidence == "learned"
                           else None)
        self.property_head = None
        if cfg.property_head_weight > 0:  # standardised per channel over the batch's objects, as the probe's
            # decoders standardise their features: R_p varies little from object to object at init
            # (std ~0.02), and a plain linear head on it moved its logits by ~0.01 in 500 steps
            self.property_head = nn.Sequential(nn.BatchNorm1d(c, affine=False), nn.Linear(c, 2 * cfg.property_bins))
        self.action_film = None
        if cfg.previous_action:  # starts as the identity: R_v (1 + 0) + 0
            self.action_film = nn.Sequential(nn.Linear(cfg.action_dim, 64), nn.ReLU(inplace=True), nn.Linear(64, 2 * c))
            nn.init.zeros_(self.action_film[-1].weight)
            nn.init.zeros_(self.action_film[-1].bias)
        # the motion half's extra inputs start at zero: R_p + 0
        self.view = _zero_conv(c, c) if cfg.predictor_view else None
        self.outline = _zero_conv(cfg.downsample**2, c) if cfg.predictor_depth else None
        self.action_encoder = ActionEncoder(cfg.action_dim, cfg.action_hidden, c, cfg.kernel_size)
        widths = (c, *cfg.predictor_channels, 2 * cfg.flow_cells)
        self.motion_predictor = _conv_stack(
            widths, (3,) * (len(widths) - 1), norm=cfg.norm, groups=cfg.norm_groups
        )
        _start_as_nearest(self.motion_predictor[-1], cfg.flow_cells)
        if cfg.channels_last:
            self.to(memory_format=torch.channels_last)

    # ---- mode -----------------------------------------------------------------------------

    @property
    def recurrent_mode(self) -> bool:
        """Whether ``forward`` treats the last batch dim as time (see the module docstring)."""
        if self._recurrent_override is not None:
            return self._recurrent_override
        from torchrl.modules.tensordict_module.rnn import recurrent_mode

        mode = recurrent_mode()
        return self._default_recurrent_mode if mode is None else bool(mode)

    @contextlib.contextmanager
    def set_recurrent_mode(self, mode: bool = True) -> Iterator[DensePhysNet]:
        """Context manager setting this module's mode (True: sequence, False: step).

        Takes precedence over torchrl's global ``set_recurrent_mode``; restores the previous
        setting on exit.

        Example::

            with net.set_recurrent_mode(True):
                net(sequences)  # a [B, T] tensordict
        """
        previous = self._recurrent_override
        self._recurrent_override = bool(mode)
        try:
            yield self
        finally:
            self._recurrent_override = previous

    # ---- training -------------------------------------------------------------------------

    def training_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Squared error of the predicted flow of every step against ``("next", keys.FLOW)``:
        the paper's MSE, or with ``config.object_weight != 1`` the mean weighted by pixel (object
        pixels, ``keys.SEGMENTATION > 0`` at t, weigh ``object_weight``, the others 1).

        What-if supervision: where the batch holds ``keys.WHAT_IF_ACTION_VECTOR`` ``[B, T, K, A]``
        and ``keys.NEXT_WHAT_IF_FLOW`` ``[B, T, K, 2, H, W]``, the flows of K other actions from
        the same state are predicted from the same R_p (the memory moves on with the executed
        action only), and the loss is the sum of the K + 1 per-action losses.

        Args:
            tensordict: ``[B, T]`` whole sequences with :attr:`in_keys`, ``("next", keys.FLOW)``
                ``[2, H, W]`` and (when weighting) ``keys.SEGMENTATION``; run in sequence mode,
                the predicted flow is written into it (only the flow: stacking the
                representations of every step would cost copies the loss never reads).

        Returns:
            ``(loss, {"loss": loss detached, "mse": plain MSE of the executed action detached})``,
            with ``"what_if_mse"`` (the mean over the K what-ifs) when they are supervised.
        """
        candidates = tensordict.get(keys.WHAT_IF_ACTION_VECTOR, None)
        keep = ("flow", "r_p") if self.property_head is not None else ("flow",)
        out = self._forward_sequence(tensordict, keep=keep, candidates=candidates)
        weight = self._pixel_weight(tensordict)
        loss, mse = self._flow_loss(out.get(keys.PRED_FLOW), tensordict.get(keys.NEXT_FLOW), weight)
        stats = {"mse": mse}
        mean_weight = float(self.config.object_mean_weight)
        seg = tensordict.get(keys.SEGMENTATION) if mean_weight > 0 else None
        if seg is not None:
            mean_part = object_mean_error(out.get(keys.PRED_FLOW), tensordict.get(keys.NEXT_FLOW), seg)
            loss = loss + mean_weight * mean_part
            stats["object_mean_mse"] = mean_part.detach()
        if candidates is not None:
            pred, target = out.get(keys.PRED_WHAT_IF_FLOW), tensordict.get(keys.NEXT_WHAT_IF_FLOW)
            w = None if weight is None else weight.unsqueeze(-4)  # [B, T, 1, 1, H, W], over the K
            what_if, what_if_mse = self._flow_loss(pred, target, w, per=pred.shape[-4])
            if seg is not None:
                what_if = what_if + mean_weight * pred.shape[-4] * object_mean_error(pred, target, seg.unsqueeze(-3))
            loss = loss + what_if
            stats["what_if_mse"] = what_if_mse
        if self.property_head is not None:
            ce = self.property_loss(out.get(keys.R_P), tensordict)
            loss = loss + float(self.config.property_head_weight) * ce
            stats["property_ce"] = ce.detach()
        return loss, {"loss": loss.detach(), **stats}

    def property_loss(self, r_p: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
        """``property_head_weight > 0``: the mean 30-way cross-entropy of friction plus that of
        mass, over every object of every step, from the head on the object's mean ``R_p``
        ``[B, T, C, H', W']`` (:meth:`property_logits`)."""
        logits, friction, mass = self.property_logits(r_p, tensordict)
        if logits.shape[0] == 0:
            return r_p.sum() * 0.0
        bins = self.config.property_bins
        return F.cross_entropy(logits[:, :bins], friction) + F.cross_entropy(logits[:, bins:], mass)

    def property_logits(self, r_p: torch.Tensor, tensordict: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """The property head's logits ``[P, 2 * bins]`` (friction's, then mass's) and the friction
        and mass bins ``[P]`` of the ``P`` objects present in ``R_p`` ``[B, T, C, H', W']`` (each
        object's mean over its cells, weighted by the fraction of their pixels in its segmentation
        at t). The labels are ``(keys.PHYSICS, keys.FRICTION_BIN / MASS_BIN)`` ``[B, T, S]``; a
        missing key is refused, naming it."""
        if self.property_head is None:
            raise ValueError("property_logits needs model.property_head_weight > 0 (the supervised bound's head)")
        labels = {}
        for key in (keys.FRICTION_BIN, keys.MASS_BIN):
            value = tensordict.get((keys.PHYSICS, key), None)
            if value is None:
                raise KeyError(f"property_head_weight > 0 trains on labels, but the batch has no "
                               f"{(keys.PHYSICS, key)!r}: build it with Sequences.training_input(labels=True)")
            labels[key] = value.reshape(-1, value.shape[-1]).to(r_p.device)  # [N, S]
        feats = r_p.float().flatten(0, 1)  # [N, C, H', W']
        seg = tensordict.get(keys.SEGMENTATION).reshape(-1, *tensordict.get(keys.SEGMENTATION).shape[-2:])
        slots = labels[keys.FRICTION_BIN].shape[-1]
        onehot = F.one_hot(seg.to(feats.device).long(), slots + 1)[..., 1:].permute(0, 3, 1, 2).float()  # [N, S, H, W]
        cells = F.adaptive_avg_pool2d(onehot, feats.shape[-2:])  # [N, S, H', W'] fraction of each cell
        mass = cells.sum((-2, -1))  # [N, S]
        pooled = torch.einsum("nchw,nshw->nsc", feats, cells) / mass.clamp_min(1e-6).unsqueeze(-1)  # [N, S, C]
        present = (mass > 0) & (labels[keys.FRICTION_BIN] >= 0)
        if not bool(present.any()):
            return pooled.new_zeros(0, 2 * self.config.property_bins), *(v.new_zeros(0) for v in labels.values())
        return self.property_head(pooled[present]), labels[keys.FRICTION_BIN][present], labels[keys.MASS_BIN][present]

    def loss_weight(self, tensordict: TensorDictBase) -> float:
        """What :meth:`training_loss` divides by, up to a constant (the weight of a batch in a mean
        over several, for DDP's shards): the sequences, or the sum of the pixel weights."""
        weight = self._pixel_weight(tensordict)
        return float(tensordict.batch_size[0]) if weight is None else float(weight.double().sum())

    def _pixel_weight(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """``[B, T, 1, H, W]`` per-pixel loss weight (``object_weight`` on objects), None when 1."""
        w = float(self.config.object_weight)
        if w == 1.0:
            return None
        seg = tensordict.get(keys.SEGMENTATION)
        return 1.0 + (w - 1.0) * (seg > 0).to(torch.float32).unsqueeze(-3)

    @staticmethod
    def _flow_loss(pred, target, weight, per: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loss, plain MSE detached)`` of ``pred`` against ``target`` (``[..., 2, H, W]``): the
        sum over ``per`` actions (dim -4) of each one's (weighted) mean; the MSE is their mean."""
        pred = pred.float()  # the loss in float32, under autocast too
        sq = (pred - target.to(pred.dtype)).square()
        mse = sq.mean()
        if weight is None:
            return mse * per, mse.detach()
        weight = weight.to(sq.dtype)
        norm = weight.expand(*sq.shape[:-3], 1, *sq.shape[-2:]).sum() / per
        return (sq * weight).sum() / (norm * sq.shape[-3]), mse.detach()

    # ---- helpers --------------------------------------------------------------------------

    def state_shape(self, height: int | None = None, width: int | None = None) -> torch.Size:
        """Shape ``[C, H', W']`` of the state for images of ``height x width`` (default: config);
        ``downsample**2`` more channels with ``previous_depth``, ``2 * downsample**2`` with
        ``expected_flow`` and ``action_dim`` with ``previous_action`` or ``push_input`` (the memory
        first, then the previous depth, the expected flow and the previous action)."""
        cfg = self.config
        extra = cfg.downsample**2 * (int(cfg.previous_depth) + 2 * int(cfg.expected_flow))
        extra += cfg.action_dim * int(cfg.carries_action)
        return torch.Size((self.memory_channels + extra, *self.config.feature_size(height, width)))

    @property
    def memory_channels(self) -> int:
        """Channels of the memory part of the state: ``2C`` with ``memory="warp_both"`` or
        ``"evidence"``, ``2C + 1`` with ``"warp_mean"`` (the step count last), ``3C + 1`` with
        ``"evidence"`` and ``evidence_average`` (``[A, W, S, count]``), else ``C``."""
        memory, c = self.config.memory, self.config.channels
        if memory == "evidence" and self.config.evidence_average:
            return 3 * c + 1
        return c * (1 if memory in ("paper", "warp") else 2) + (memory == "warp_mean")

    @property
    def moved_channels(self) -> int:
        """The memory channels that move with the objects: all but a step count at the end."""
        cfg = self.config
        return self.memory_channels - int(cfg.memory == "warp_mean" or (cfg.memory == "evidence" and cfg.evidence_average))

    def make_tensordict_primer(self, height: int | None = None, width: int | None = None):
        """A torchrl ``TensorDictPrimer`` for ``keys.MODEL_STATE`` (zeros, ``[C, H', W']``).

        Append it to the environment so that collectors carry the state from ``("next", key)``
        to the root (``env.append_transform(net.make_tensordict_primer())``); add an
        ``InitTracker`` too, for ``is_init``.

        Args:
            height: image height (default: ``config.image_size[0]``).
            width: image width (default: ``config.image_size[1]``).
        """
        from torchrl.data import Unbounded
        from torchrl.envs import TensorDictPrimer

        return TensorDictPrimer(
            {keys.MODEL_STATE: Unbounded(shape=self.state_shape(height, width))},
            expand_specs=True,
        )

    def _param(self) -> torch.Tensor:
        return next(self.parameters())

    def _prepare_image(self, x: torch.Tensor, autocast_dtype: bool = False) -> torch.Tensor:
        """``x`` on the module's device, in its dtype (or, with ``autocast_dtype``, in autocast's
        when autocast is on) and memory format."""
        p = self._param()
        dtype = p.dtype
        if autocast_dtype and torch.is_autocast_enabled(p.device.type):
            dtype = torch.get_autocast_dtype(p.device.type)
        x = x.to(device=p.device, dtype=dtype)
        if self.config.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return x

    # ---- one step on tensors --------------------------------------------------------------

    def step(
        self,
        depth: torch.Tensor,
        action_vector: torch.Tensor,
        state: torch.Tensor | None = None,
        is_init: torch.Tensor | None = None,
        observed_flow: torch.Tensor | None = None,
    ) -> DensePhysNetOutput:
        """One interaction for ``N`` frames, on plain tensors.

        Args:
            depth: ``[N, 1, H, W]`` metres, 0 where nothing is hit.
            action_vector: ``[N, action_dim]``.
            state: ``[N, C, H', W']`` memory of the previous step, or None for zeros.
            is_init: ``[N]`` or ``[N, 1]`` bool, or None; True zeroes that sample's memory.
            observed_flow: ``[N, 2, H, W]`` pixels, the observed motion of the last interaction
                (read only with ``config.observed_flow``; None for zeros).

        Returns:
            :class:`DensePhysNetOutput`.
        """
        r_v, r_p, x, memory = self._physical(depth, state, is_init, observed_flow)
        r_a, flow_feat, flow = self._motion(self._motion_input(r_p, r_v, x), action_vector, depth.shape[-2:])
        r_m = r_a
        if self.config.memory_motion == "observed":  # moved at the next step, by its observed flow
            def move(m):
                return m
        else:
            def move(m):
                return forward_splat(m, flow_feat)  # flow detached inside
        if self.config.memory == "warp":
            next_state = move(r_a)
        elif self.config.memory == "warp_both":
            r_m = r_p
            next_state = move(torch.cat([r_p, r_a.to(r_p.dtype)], 1))
        elif self.config.memory == "warp_mean":
            r_m, count = self.running_mean(memory, r_p)
            next_state = torch.cat([forward_splat(torch.cat([r_m, r_a.to(r_p.dtype)], 1), flow_feat), count], 1)
        elif self.config.memory == "evidence":  # ``memory`` is [A_t, W_t(, S_t, t)] here (see _physical); R_p is A_t (S_t)
            r_m = r_p
            k = self.moved_channels
            next_state = torch.cat([move(memory[:, :k]), memory[:, k:].to(r_p.dtype)], 1) if k < memory.shape[1] \
                else move(memory)
        else:
            next_state = r_a
        packed = []
        if self.config.previous_depth:  # this frame's depth, packed, for the next step's encoder
            packed.append(F.pixel_unshuffle(x, self.config.downsample).to(next_state.dtype))
        if self.config.expected_flow:  # this step's prediction, packed, for the next step's encoder
            packed.append(F.pixel_unshuffle(flow.detach(), self.config.downsample).to(next_state.dtype))
        if self.config.carries_action:  # this step's action, broadcast, for the next step's R_v / encoder
            a = action_vector.to(device=next_state.device, dtype=next_state.dtype)
            packed.append(a[:, :, None, None].expand(-1, -1, *next_state.shape[-2:]))
        if packed:
            next_state = torch.cat([next_state, *packed], 1)
            if self.config.channels_last:
                next_state = next_state.contiguous(memory_format=torch.channels_last)
        return DensePhysNetOutput(flow, r_v, r_p, r_a, next_state, r_m)

    def running_mean(self, memory: torch.Tensor, r_p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``memory="warp_mean"``: the running mean of R_p over the steps so far, this one included,
        and the step count: ``(A_t [N, C, H', W'], t [N, 1, H', W'])``, in ``r_p``'s frame.

        ``memory`` is the memory part of the state this step read (``[N, 2C + 1, H', W']``: the
        mean of the earlier steps, warped to this frame, R_a, and the count; zeros after a
        reset); ``A_t = A_{t-1} + (R_p,t - A_{t-1}) / t``. The probe of ``scripts/probe_c_sweep.py
        --memory-mean`` reads ``A_t`` of the last step, where the objects are in the last frame.
        """
        if self.config.memory != "warp_mean":
            raise ValueError(f"running_mean needs model.memory='warp_mean', got {self.config.memory!r}")
        c = self.config.channels
        # the count of steps before this one (0 after a reset; clamped so that any state is safe)
        count = memory[:, 2 * c:2 * c + 1].to(r_p.dtype).clamp_min(0) + 1  # [N, 1, H', W']
        mean = memory[:, :c].to(r_p.dtype)
        return mean + (r_p - mean) / count, count

    @torch.no_grad()
    def step_candidates(
        self,
        depth: torch.Tensor,
        action_vectors: torch.Tensor,
        state: torch.Tensor | None = None,
        is_init: torch.Tensor | None = None,
        observed_flow: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Predicted flow of ``K`` candidate actions per frame, in one batched step.

        The visual and physical representations do not depend on the action, so they are
        computed once per frame; only the action encoder, the cross-convolution and the motion
        predictor run ``N x K`` times. The memory is not advanced (call :meth:`step` with the
        action taken for that).

        Args:
            depth: ``[N, 1, H, W]`` metres.
            action_vectors: ``[N, K, action_dim]``.
            state, is_init, observed_flow: as in :meth:`step`.

        Returns:
            ``[N, K, 2, H, W]`` flow in input pixels.
        """
        r_v, r_p, x, _ = self._physical(depth, state, is_init, observed_flow)
        return self._candidate_flows(r_p, action_vectors, depth.shape[-2:], r_v, x)

    def _candidate_flows(self, r_p: torch.Tensor, action_vectors: torch.Tensor, size,
                         r_v: torch.Tensor | None = None, x: torch.Tensor | None = None) -> torch.Tensor:
        """``[N, K, 2, H, W]`` flow of ``R_p`` ``[N, C, H', W']`` (and, with ``predictor_view``, this
        frame's ``R_v``; with ``predictor_depth``, its normalised depth ``x``) under each of ``K``
        actions ``[N, K, A]`` (one batched pass of the action half of a step)."""
        n, k = action_vectors.shape[:2]
        r_p = self._motion_input(r_p, r_v, x)
        r_p = r_p.unsqueeze(1).expand(n, k, *r_p.shape[1:]).reshape(n * k, *r_p.shape[1:])
        _, _, flow = self._motion(r_p, action_vectors.reshape(n * k, -1), size)
        return flow.reshape(n, k, *flow.shape[1:])

    def _physical(self, depth, state, is_init, observed_flow=None) -> tuple[torch.Tensor, ...]:
        """``(R_v, R_p, normalised depth, memory)`` of a frame and the state (the
        action-independent half of a step; the memory is the state's memory part, reset where
        ``is_init``; with ``memory="evidence"`` it is the updated ``[A_t, W_t]``, of which A_t is R_p)."""
        cfg = self.config
        p = self._param()
        depth = self._prepare_image(depth)
        n, _, h, w = depth.shape
        if state is None:
            state = depth.new_zeros(n, *self.state_shape(h, w))
        # the memory in the convs' dtype under autocast: a float32 memory would promote the gate
        # and every residual add to float32, and each conv would cast its input back
        state = self._prepare_image(state, autocast_dtype=True)
        reset = None
        if is_init is not None:
            reset = is_init.to(device=p.device, dtype=torch.bool).reshape(n, 1, 1, 1)
            state = torch.where(reset, torch.zeros_like(state), state)
        expected = self.state_shape(h, w)
        if state.shape[1:] != expected:
            raise ValueError(
                f"state has shape {tuple(state.shape[1:])} per sample, expected "
                f"{tuple(expected)} for {h}x{w} images"
            )
        x = normalize_depth(depth, cfg.depth_scale)  # [N, 1, H, W]
        c, d2 = self.memory_channels, cfg.downsample**2
        memory, inputs = state[:, :c], [x]
        if cfg.memory_motion == "observed" and observed_flow is not None:  # this step's observed motion moves it
            k = self.moved_channels
            moved = forward_splat(memory[:, :k], feature_flow(observed_flow.to(p.device), memory.shape[-2:]))
            memory = torch.cat([moved.to(state.dtype), memory[:, k:]], 1)
        carried = self.carried_action(state)  # [N, action_dim] the last action, or None
        if cfg.previous_depth:
            inputs.append(F.pixel_shuffle(state[:, c:c + d2], cfg.downsample).to(x.dtype))  # [N, 1, H, W]
            c += d2
        if cfg.observed_flow:
            expected = None
            if cfg.expected_flow:  # [N, 2, H, W] input pixels, the last step's prediction
                expected = F.pixel_shuffle(state[:, c:c + 2 * d2], cfg.downsample)
                c += 2 * d2
            motion = self._observed_motion(observed_flow, reset, x, expected)
            inputs.extend(motion)
            if cfg.observed_length:  # hypot, not norm(dim=1), as in forward_splat
                inputs.append(torch.hypot(motion[0][:, :1], motion[0][:, 1:]))
        if cfg.push_input:  # the last push's type and speed, on every pixel
            push = carried[:, list(PUSH_INDICES)].to(x.dtype)
            inputs.append(push[:, :, None, None].expand(-1, -1, h, w))
        encoder_in = torch.cat(inputs, 1) if len(inputs) > 1 else x
        if cfg.channels_last and len(inputs) > 1:
            encoder_in = encoder_in.contiguous(memory_format=torch.channels_last)
        r_v = self.image_encoder(encoder_in)  # [N, C, H', W']
        if cfg.previous_action:  # the push that caused the observed motion, feature-wise
            gamma, beta = self.action_film(carried.to(r_v.dtype)).chunk(2, 1)
            r_v = r_v * (1 + gamma[:, :, None, None]) + beta[:, :, None, None]
        if cfg.memory != "evidence":
            return r_v, self.aggregator(r_v, memory), x, memory
        r_p, state = self._accumulate(r_v, memory, self.evidence_mask(carried))
        return r_v, r_p, x, state

    def carried_action(self, state: torch.Tensor) -> torch.Tensor | None:
        """``[N, action_dim]`` the last action, as the state ``[N, *state_shape]`` carries it
        (``previous_action`` or ``push_input``; zeros at a sequence start), or None."""
        cfg = self.config
        if not cfg.carries_action:
            return None
        at = self.memory_channels + cfg.downsample**2 * (int(cfg.previous_depth) + 2 * int(cfg.expected_flow))
        return state[:, at:at + cfg.action_dim, 0, 0]

    def evidence_mask(self, carried: torch.Tensor | None) -> torch.Tensor | None:
        """``evidence_by_kind``: ``[N, C, 1, 1]`` 1 on the channels that take this step's evidence
        (the ``evidence_shared_channels`` first at every step; of the others, with ``evidence_kinds=
        "type"`` the first half after a push, the second after a collision; with ``"speed"`` one
        group per slide speed, then the collisions' group), every channel when no interaction came
        before, 0 on the others; None without ``evidence_by_kind``."""
        cfg = self.config
        if not cfg.evidence_by_kind:
            return None
        push = carried[:, list(PUSH_INDICES)].float()  # [N, types + speeds] the one-hot type and speed
        kind = push[:, :NUM_TYPES]
        collide = kind[:, COLLIDE:COLLIDE + 1]
        none = 1 - kind.sum(1, keepdim=True)  # no interaction yet
        if cfg.evidence_kinds == "speed":  # the speed one-hot is set on slides only
            groups = torch.cat([push[:, NUM_TYPES:], collide], 1)
        else:
            groups = torch.cat([1 - collide - none, collide], 1)
        shared, size = cfg.evidence_shared_channels, (cfg.channels - cfg.evidence_shared_channels) // cfg.evidence_groups
        mask = torch.cat([torch.ones_like(collide).expand(-1, shared),
                          (groups + none).repeat_interleave(size, 1)], 1)
        return mask.clamp(0, 1)[:, :, None, None]

    def _accumulate(self, r_v: torch.Tensor, memory: torch.Tensor,
                    mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``"evidence"`` memory's update: this step's evidence, weighed by its confidence (1 with
        ``evidence_confidence="uniform"``; times ``mask``, :meth:`evidence_mask`), into the mean ``A``
        and weight ``W`` of ``memory`` ``[N, 2C, H', W']``; returns ``(R_p = A_t, [A_t, W_t])``, or with
        ``evidence_average`` (``memory`` ``[N, 3C + 1, H', W']``) ``(R_p = S_t, [A_t, W_t, S_t, t + 1])``."""
        c = self.config.channels
        mean, weight = memory[:, :c], memory[:, c:2 * c].clamp_min(0)
        evidence = self.aggregator(r_v, torch.cat([mean, torch.log1p(weight)], 1))
        if self.confidence is None:  # evidence_confidence="uniform": every step weighs 1
            conf = torch.ones_like(evidence)
        else:
            conf = F.softplus(self.confidence(evidence)) + _MIN_CONFIDENCE
        if mask is not None:
            conf = conf * mask.to(conf.dtype)
        weight = weight + conf
        # a cell no step has fed yet (weight 0, masked) keeps its mean: 0 / eps, not 0 / 0
        mean = mean + conf / weight.clamp_min(_MIN_CONFIDENCE) * (evidence - mean)
        if not self.config.evidence_average:
            return mean, torch.cat([mean, weight], 1)
        # evidence_average: R_p = S_t, the running mean of A over the steps
        count = memory[:, 3 * c:3 * c + 1].clamp_min(0) + 1  # this step's number, 1 after a reset
        average = memory[:, 2 * c:3 * c] + (mean - memory[:, 2 * c:3 * c]) / count
        return average, torch.cat([mean, weight, average, count], 1)

    def _observed_motion(self, flow, reset, x, expected=None) -> list[torch.Tensor]:
        """The encoder's observed-flow channels ``[N, 2, H, W]`` in ``x``'s dtype (see
        ``DensePhysNetConfig.observed_flow``), and with ``expected`` (the last step's predicted flow,
        ``[N, 2, H, W]``) its two channels, splatted by the same observed flow
        (``DensePhysNetConfig.expected_flow``)."""
        n, _, h, w = x.shape
        if flow is None:
            flow = x.new_zeros(n, 2, h, w, dtype=torch.float32)
        flow = flow.to(device=x.device, dtype=torch.float32).reshape(n, 2, h, w)
        fields = [flow] if expected is None else [flow, expected.to(device=x.device, dtype=torch.float32)]
        if reset is not None:
            fields = [torch.where(reset, torch.zeros_like(f), f) for f in fields]
        moved = forward_splat(torch.cat(fields, 1), fields[0]) / (OBSERVED_FLOW_SCALE * w)
        return list(moved.to(x.dtype).split(2, 1))

    def _motion_input(self, r_p: torch.Tensor, r_v: torch.Tensor | None, x: torch.Tensor | None = None) -> torch.Tensor:
        """What the action half reads: ``R_p``, plus ``V(R_v)`` with ``predictor_view`` and plus
        ``O(unshuffle(x))`` (this frame's normalised depth ``x`` ``[N, 1, H, W]``, packed to R_p's cells)
        with ``predictor_depth``."""
        out = r_p
        if self.view is not None:
            if r_v is None:
                raise ValueError("DensePhysNetConfig.predictor_view=True: the motion half needs this frame's R_v, got None")
            out = out + self.view(r_v.to(r_p.dtype))
        if self.outline is not None:
            if x is None:
                raise ValueError("DensePhysNetConfig.predictor_depth=True: the motion half needs this frame's depth, got None")
            out = out + self.outline(F.pixel_unshuffle(x, self.config.downsample).to(r_p.dtype))
        return out

    def _motion(self, r_p, action_vector, size) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(R_a, flow in feature pixels, flow in input pixels)`` of ``R_p`` under an action."""
        p = self._param()
        h, w = size
        action_vector = action_vector.to(device=p.device, dtype=p.dtype)
        kernels = self.action_encoder(action_vector)  # [N, C, k, k]
        r_a = cross_convolution(r_p, kernels)  # [N, C, H', W']
        if self.config.channels_last:
            r_a = r_a.contiguous(memory_format=torch.channels_last)
        flow_feat = self.motion_predictor(r_a)  # [N, 2, H', W'] feature pixels (sub-pixel: 2 d^2 channels)
        hf, wf = flow_feat.shape[-2:]
        if self.config.flow_cells > 1:  # one flow per input pixel, in feature pixels; the cells' mean moves the memory
            d = self.config.downsample
            fine = F.pixel_shuffle(flow_feat, d)  # [N, 2, H' d, W' d]
            flow_feat = F.avg_pool2d(fine, d)
            flow = fine[..., :h, :w]
        elif (hf, wf) != (h, w):
            flow = F.interpolate(flow_feat, size=(h, w), mode="bilinear", align_corners=False)
        else:
            flow = flow_feat
        if (hf, wf) != (h, w):  # feature pixels -> input pixels: [N, 2, H, W]
            flow = flow * flow.new_tensor([w / wf, h / hf]).view(1, 2, 1, 1)
        return r_a, flow_feat, flow

    # ---- tensordict forward ---------------------------------------------------------------

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Run step or sequence mode (see :attr:`recurrent_mode`) and write the outputs.

        Args:
            tensordict: batch ``*B`` (step mode) or ``[*B, T]`` (sequence mode) with the keys in
                :attr:`in_keys`.

        Returns:
            The same tensordict, with :attr:`out_keys` written.
        """
        if self.recurrent_mode:
            return self._forward_sequence(tensordict)
        return self._forward_step(tensordict)

    def _read(self, td: TensorDictBase, lead: int):
        """Inputs with the ``lead`` leading batch dims flattened into one (None if absent)."""
        depth = td.get(keys.DEPTH)
        action = td.get(keys.ACTION_VECTOR)
        is_init = td.get(keys.IS_INIT, None)
        state = td.get(keys.MODEL_STATE, None)
        observed = td.get(keys.FLOW, None) if self.config.observed_flow else None

        def flat(x: torch.Tensor | None) -> torch.Tensor | None:
            return None if x is None else x.reshape(-1, *x.shape[lead:])

        return flat(depth), flat(action), flat(is_init), flat(state), flat(observed)

    _OUT_KEYS = {"flow": keys.PRED_FLOW, "r_v": keys.R_V, "r_p": keys.R_P, "r_a": keys.R_A, "r_m": keys.R_M,
                 "next_state": (keys.NEXT, keys.MODEL_STATE), "what_if_flow": keys.PRED_WHAT_IF_FLOW}

    def _write(self, td: TensorDictBase, out: DensePhysNetOutput | dict, batch: torch.Size) -> None:
        items = out._asdict().items() if isinstance(out, tuple) else out.items()
        for field, value in items:
            td.set(self._OUT_KEYS[field], value.reshape(*batch, *value.shape[1:]))

    def _forward_step(self, td: TensorDictBase) -> TensorDictBase:
        batch = td.batch_size
        depth, action, is_init, state, observed = self._read(td, len(batch))
        self._write(td, self.step(depth, action, state, is_init, observed), batch)
        return td

    def _forward_sequence(self, td: TensorDictBase, keep: tuple[str, ...] | None = None,
                          candidates: torch.Tensor | None = None) -> TensorDictBase:
        batch = td.batch_size
        if len(batch) == 0:
            raise ValueError(
                "DensePhysNet in sequence mode needs a tensordict with at least one batch dim "
                "(time, the last one); got batch size []"
            )
        steps = batch[-1]
        # [N, T, ...] with N the leading batch dims flattened (1 if the input is [T])
        depth = td.get(keys.DEPTH).reshape(-1, steps, *td.get(keys.DEPTH).shape[len(batch) :])
        action = td.get(keys.ACTION_VECTOR)
        action = action.reshape(-1, steps, *action.shape[len(batch) :])
        is_init = td.get(keys.IS_INIT, None)
        if is_init is not None:
            is_init = is_init.reshape(-1, steps)  # [N, T]
        state = td.get(keys.MODEL_STATE, None)
        if state is not None:
            state = state.reshape(-1, steps, *state.shape[len(batch) :])[:, 0]  # [N, C, H', W']
        observed = td.get(keys.FLOW, None) if self.config.observed_flow else None
        if observed is not None:
            observed = observed.reshape(-1, steps, *observed.shape[len(batch) :])  # [N, T, 2, H, W]
        if candidates is not None:
            candidates = candidates.reshape(-1, steps, *candidates.shape[len(batch) :])  # [N, T, K, A]
        outputs = []
        for t in range(steps):
            # contiguous slices: the same memory layout as a step-mode call, hence the same kernels
            # and the same numbers (a strided input takes other BLAS paths on some CPUs)
            out = self.step(
                depth[:, t].contiguous(), action[:, t].contiguous(), state,
                None if is_init is None else is_init[:, t],
                None if observed is None else observed[:, t].contiguous(),
            )
            # only what the caller reads (training: the flow), sparing the copies of the rest
            record = out._asdict() if keep is None else {f: getattr(out, f) for f in keep}
            if candidates is not None:  # [N, K, 2, H, W]: the what-ifs, from this step's R_p
                x = (None if self.outline is None
                     else normalize_depth(self._prepare_image(depth[:, t].contiguous()), self.config.depth_scale))
                record["what_if_flow"] = self._candidate_flows(out.r_p, candidates[:, t].contiguous(), depth.shape[-2:],
                                                               out.r_v, x)
            outputs.append(record)
            state = out.next_state
        self._write(td, {f: torch.stack([o[f] for o in outputs], 1).flatten(0, 1) for f in outputs[0]}, batch)
        return td
