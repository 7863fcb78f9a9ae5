"""Training-speed benchmark of DensePhysNet: ``python -m densephys.bench model [key=value ...]``.

For each scale (default ``cpu`` and ``paper``; the model, resolution, batch size and sequence
length come from that scale's composed config) it times the main job's training step
(``training_loss`` on a batch of whole sequences, the memory carried between steps, then
backward and Adam; train mode), in float32 and under bfloat16 autocast (``amp=``), in both
memory formats, and prints frames/s beside this machine's ceiling for the same work:

    ceiling frames/s = conv GFLOP/s / (3 x 2 x MACs per frame)

where ``MACs per frame`` is :func:`densephys.models.flops_per_frame` (a MAC count; FLOPs = 2 x
MACs), the factor 3 counts forward + the two backward convolutions (input and weight
gradients), and ``conv GFLOP/s`` is what torch reaches here in float32, measured in the same
run, on one big 3x3 convolution (forward + backward: ``batch x 64 x 64 x 64 -> 64`` channels),
in the row's memory format. A bfloat16 row's ratio is against that float32 ceiling (it may pass
1 where the CPU has AMX).

The paper's model (160x160, 50 blocks, ~50 GMAC per frame) is timed on 1-step sequences (its
9-step activations would need ~190 GB at batch 32); on a CPU, where it takes seconds per frame,
its batch is capped too (``max_batch_cpu=``, default 2); on a GPU the config's batch is used.

The last line is the summary of the first scale in its configured memory format, float32::

    training: <frames/s> frames/s, <GFLOP/s> GFLOP/s, <ratio> of the conv ceiling (cpu scale, <n> threads)

Usage::

    python -m densephys.bench model                               # cpu and paper scales
    python -m densephys.bench model scales=cpu iters=5
    python -m densephys.bench model threads=[1,2] amp=off json=out.json
    python -m densephys.bench model profile=true scales=cpu   # where one training step's time goes
    python -m densephys.bench model layers=true scales=cpu    # GFLOP/s of each conv layer alone
    python -m densephys.bench model ddp=true scales=cpu       # 2 ranks x 1 thread vs 1 process x 2 threads
    python -m densephys.bench model scales=cpu variants="[model.push_input=true model.memory=evidence]"  # a lever's cost

``ddp=true`` times the main job's training step of the first scale (its batch, sequence length
and model, float32) three ways on the CPU: one process on 1 thread, one process on ``ranks``
threads, and ``ranks`` processes of 1 thread each under DDP (gloo, spawned here as torchrun
would start them: each rank trains ``batch / ranks`` sequences of the global batch and DDP
averages the gradients, :mod:`densephys.training.distributed`). Frames/s count the global
batch; the last line is the scaling of the ranks against the one process with as many threads.

Every option is a field of :class:`ModelOptions` (``python -m densephys.bench model --help``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from typing import Any

import torch

from densephys.io import write_json

__all__ = ["ModelOptions", "model_benchmark", "time_train_step", "conv_gflops", "compose_scale", "profile_train_step",
           "bench_layers", "layer_shapes", "bench_scale", "summary_line", "ddp_scaling", "time_ddp_step", "variant_cost"]


def compose_scale(scale: str, overrides: list[str] | None = None):
    """The composed main-job config of ``scale``."""
    from densephys.compose import compose

    return compose("config", [f"scale={scale}", *(overrides or [])])


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def _timeit(fn, iters: int, warmup: int, device: torch.device) -> float:
    """Median seconds of ``fn()`` over ``iters`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    _sync(device)
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t0)
    times.sort()
    return times[len(times) // 2]


def conv_gflops(batch: int, channels: int, height: int, width: int, device: torch.device,
                channels_last: bool, iters: int = 5, warmup: int = 2) -> float:
    """GFLOP/s of a ``channels -> channels`` 3x3 conv, forward + backward (input and weight grads)."""
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    conv = torch.nn.Conv2d(channels, channels, 3, padding=1, bias=False).to(device, memory_format=fmt)
    x = torch.randn(batch, channels, height, width, device=device).contiguous(memory_format=fmt)
    x.requires_grad_(True)

    def step():
        conv.weight.grad = None
        x.grad = None
        conv(x).sum().backward()

    t = _timeit(step, iters, warmup, device)
    flops = 3 * 2 * batch * channels * channels * 9 * height * width
    return flops / t / 1e9


def synthetic_sequences(batch: int, steps: int, res: int, device: torch.device | str = "cpu", what_if: int = 0):
    """A ``[batch, steps]`` tensordict shaped like the training data (depth, action vector,
    is_init, segmentation, next flow; with ``what_if = K``, K what-if actions and their flows),
    random but plausible (a table at 0.7 m)."""
    from tensordict import TensorDict

    from densephys import keys
    from densephys.actions import ACTION_VECTOR_DIM

    seg = torch.zeros(batch, steps, res, res, dtype=torch.uint8)
    seg[..., res // 3: res // 2, res // 3: res // 2] = 1
    is_init = torch.zeros(batch, steps, 1, dtype=torch.bool)
    is_init[:, 0] = True
    td = TensorDict({keys.DEPTH: 0.7 - 0.03 * torch.rand(batch, steps, 1, res, res),
                     keys.ACTION_VECTOR: torch.rand(batch, steps, ACTION_VECTOR_DIM), keys.IS_INIT: is_init,
                     keys.SEGMENTATION: seg, keys.NEXT: {keys.FLOW: torch.randn(batch, steps, 2, res, res)}},
                    [batch, steps], device=device)
    if what_if:
        td.set(keys.WHAT_IF_ACTION_VECTOR, torch.rand(batch, steps, what_if, ACTION_VECTOR_DIM, device=device))
        td.set(keys.NEXT_WHAT_IF_FLOW, torch.randn(batch, steps, what_if, 2, res, res, device=device))
    return td


def time_train_step(mcfg, height: int, width: int, batch: int, device: torch.device,
                    iters: int = 5, warmup: int = 2, steps: int = 1, amp: bool = False, what_if: int = 0) -> float:
    """Seconds of one training step of the main job (``training_loss`` on ``batch`` sequences of
    ``steps`` interactions, the memory carried between them, then backward and Adam), with the
    forward under bfloat16 autocast if ``amp`` and ``what_if`` what-if actions per step in the
    loss. Frames per step: ``batch x steps``."""
    from densephys.models import DensePhysNet

    if height != width:
        raise ValueError(f"time_train_step: square images only, got {height}x{width}")
    torch.manual_seed(0)
    net = DensePhysNet(mcfg).to(device)
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, betas=(0.9, 0.95))
    td = synthetic_sequences(batch, steps, height, device, what_if)

    def step():
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
            loss, _ = net.training_loss(td.clone())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return _timeit(step, iters, warmup, device)


_PARTS = ("image_encoder", "aggregator", "action_encoder", "motion_predictor")


def _op_category(name: str) -> str:
    """The category of a profiled op (backward ops are named by what they differentiate)."""
    n = name.lower()
    if "convolution" in n or "conv2d" in n or "mkldnn_conv" in n:
        return "conv (incl. backward)"
    if "group_norm" in n or "batch_norm" in n:
        return "norm (incl. backward)"
    if "scatter" in n or "gather" in n:
        return "scatter / gather (splat)"
    if "copy_" in n or "contiguous" in n or "to_copy" in n or "clone" in n:
        return "copies"
    if "adam" in n or "_foreach" in n or "lerp" in n or "addcdiv" in n:
        return "optimizer"
    return "other"


@contextlib.contextmanager
def _part_ranges(net):
    """Profiler ranges ``part::<name>`` around the model's sub-modules, its cross-convolution and
    its memory's forward splat while the block runs."""
    from torch.profiler import record_function

    from densephys.models import densephysnet as dpn

    hooks = []
    for name in _PARTS:
        def pre(m, inp, name=name):
            m._densephys_range = r = record_function(f"part::{name}")
            r.__enter__()

        def post(m, inp, out):
            m._densephys_range.__exit__(None, None, None)

        mod = getattr(net, name)
        hooks += [mod.register_forward_pre_hook(pre), mod.register_forward_hook(post)]
    originals = {f: getattr(dpn, f) for f in ("cross_convolution", "forward_splat")}

    def wrap(fn, label):
        def inner(*a, **k):
            with record_function(f"part::{label}"):
                return fn(*a, **k)
        return inner

    for f, fn in originals.items():
        setattr(dpn, f, wrap(fn, f))
    try:
        yield
    finally:
        for h in hooks:
            h.remove()
        for f, fn in originals.items():
            setattr(dpn, f, fn)


def _print_profile(out: dict, parts: dict, cats: dict, other: dict) -> None:
    wall, frames = out["step_ms"] / 1e3, out["batch"] * out["steps"]
    scale, b, t, res = out["scale"], out["batch"], out["steps"], out["resolution"]
    print(f"\nprofile of one training step, scale {scale}: batch {b} x {t} steps at {res}x{res}, "
          f"{out['threads']} threads: {1e3 * wall:.0f} ms ({frames / wall:.1f} frames/s, with the profiler's overhead)")
    total_fwd = parts.get("loss+forward", 0.0)
    print("| part (forward, inclusive) | ms per step | share of forward |\n|---|---|---|")
    for k in (*_PARTS, "cross_convolution", "forward_splat"):
        if k in parts:
            print(f"| {k} | {parts[k]:.0f} | {parts[k] / max(total_fwd, 1e-9):.0%} |")
    print(f"| **forward + loss** | {total_fwd:.0f} | |\n| **backward** | {parts.get('backward', 0):.0f} | |\n"
          f"| **optimizer** | {parts.get('optimizer', 0):.0f} | |")
    tot = sum(cats.values())
    print("\n| op category (self time, whole step) | ms per step | share |\n|---|---|---|")
    for k, v in sorted(cats.items(), key=lambda kv: -kv[1]):
        print(f"| {k} | {v:.0f} | {v / max(tot, 1e-9):.0%} |")
    top = sorted(other.items(), key=lambda kv: -kv[1])[:8]
    out["other_top_ms"] = dict(top)
    print("\nlargest ops in 'other': " + ", ".join(f"{k} {v:.0f} ms" for k, v in top))


def profile_train_step(scale: str = "cpu", iters: int = 3, batch: int | None = None) -> dict[str, Any]:
    """Where one training step of the main job goes: ``model.training_loss`` on a ``[B, T]``
    batch of synthetic sequences (the scale's batch, steps and resolution; the memory, its
    warp and backpropagation through time included), backward and Adam, under
    ``torch.profiler``. Returns (and prints) milliseconds per step by forward part (the model's
    sub-modules, the cross-convolution, the memory's forward splat, the loss), and self CPU time
    by op category over the whole step (forward + backward + optimizer)."""
    from torch.profiler import ProfilerActivity, profile, record_function

    from densephys.config import model_config_from, train_config_from
    from densephys.data.splits import steps_per_sequence
    from densephys.models import DensePhysNet

    cfg = compose_scale(scale)
    mcfg = model_config_from(cfg.model)
    b = batch or train_config_from(cfg.train).batch_size
    t = steps_per_sequence(cfg)
    res = int(cfg.env.task.resolution)
    torch.manual_seed(0)
    net = DensePhysNet(mcfg)
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    td = synthetic_sequences(b, t, res)
    def step():
        with record_function("part::loss+forward"):
            loss, _ = net.training_loss(td.clone())
        opt.zero_grad(set_to_none=True)
        with record_function("part::backward"):
            loss.backward()
        with record_function("part::optimizer"):
            opt.step()

    with _part_ranges(net):
        step()  # warm-up
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            t0 = time.perf_counter()
            for _ in range(iters):
                step()
            wall = (time.perf_counter() - t0) / iters
    parts, cats, other = {}, {}, {}
    for e in prof.key_averages():
        if e.key.startswith("part::"):
            parts[e.key[6:]] = e.cpu_time_total / 1e3 / iters
        else:
            c = _op_category(e.key)
            cats[c] = cats.get(c, 0.0) + e.self_cpu_time_total / 1e3 / iters
            if c == "other":
                other[e.key] = e.self_cpu_time_total / 1e3 / iters
    frames = b * t
    out = {"scale": scale, "batch": b, "steps": t, "resolution": res, "threads": torch.get_num_threads(),
           "step_ms": 1e3 * wall, "frames_per_s": frames / wall, "parts_ms": parts, "categories_ms": cats}
    _print_profile(out, parts, cats, other)
    return out


def bench_scale(scale: str, device: torch.device, iters: int, max_batch_cpu: int,
                batch_override: int | None, conv_ref: dict[bool, float],
                amps: tuple[bool, ...] = (False,)) -> list[dict[str, Any]]:
    """Rows of figures of one scale's training step, for both memory formats and each of
    ``amps`` (bfloat16 autocast off / on). The step is the main job's: whole sequences of the
    scale's length, except where one frame costs over 2 GMAC (the paper's model): there
    sequences are 1 step long (9 steps of its activations would not fit a GPU at batch 32) and,
    on a CPU, the batch is capped at ``max_batch_cpu``."""
    from densephys.config import model_config_from, train_config_from
    from densephys.data.splits import steps_per_sequence
    from densephys.models import flops_per_frame

    cfg = compose_scale(scale)
    mcfg = model_config_from(cfg.model)
    tcfg = train_config_from(cfg.train)
    res = int(cfg.env.task.resolution)
    batch = batch_override or tcfg.batch_size
    steps = steps_per_sequence(cfg)
    macs = flops_per_frame(mcfg, res, res)
    note = ""
    if macs > 2e9:  # the paper's model: 9 steps of backpropagation through time need ~190 GB at batch 32
        steps = 1
        note = "1-step sequences"
        if device.type == "cpu" and batch > max_batch_cpu:
            batch = max_batch_cpu
            note = f"CPU: batch {batch}, 1-step sequences"
    hf, wf = mcfg.feature_size(res, res)
    heavy = macs * batch * steps > 2e10 and device.type == "cpu"
    rows = []
    for amp in amps:
        for cl in (False, True):
            m = dataclasses.replace(mcfg, channels_last=cl, image_size=(res, res))
            t = time_train_step(m, res, res, batch, device, iters=1 if heavy else iters, warmup=1, steps=steps,
                                amp=amp)
            fps = batch * steps / t
            ceiling = conv_ref[cl] * 1e9 / (3 * 2 * macs)
            rows.append({
                "scale": scale, "resolution": res, "features": f"{hf}x{wf}", "channels": mcfg.channels,
                "res_blocks": mcfg.num_res_blocks, "batch": batch, "steps": steps, "channels_last": cl,
                "amp": "bf16" if amp else "off", "default_format": cl == mcfg.channels_last,
                "gmac_per_frame": macs / 1e9, "step_s": t, "frames_per_s": fps,
                "achieved_gflops": fps * 3 * 2 * macs / 1e9,
                "ceiling_frames_per_s": ceiling, "fraction_of_ceiling": fps / ceiling,
                "note": note,
            })
    return rows


def layer_shapes(mcfg, res: int) -> list[tuple[str, int, int, int, int, int, bool, int]]:
    """``(name, c_in, c_out, kernel, stride, input size, input needs a gradient, count)`` of each
    distinct convolution of DensePhysNet at ``res`` x ``res`` (the cross-convolution aside), with
    how often the model applies it per frame."""
    c, hf = mcfg.channels, mcfg.feature_size(res, res)[0]
    layers = []
    c_in, size = mcfg.encoder_in_channels, res  # the depth, and the previous depth / observed flow where enabled
    for i, k in enumerate(mcfg.encoder_kernels):
        stride = mcfg.downsample if i == 0 else 1
        layers.append((f"encoder {k}x{k} {c_in}->{c}" + (f" /{stride}" if stride > 1 else ""), c_in, c, k, stride,
                       size, i > 0))
        c_in, size = c, hf
    if mcfg.memory in ("warp_both", "warp_mean", "evidence"):  # the memory's map to C: from R_p (or its mean),
        mc = 2 * c + (mcfg.memory == "warp_mean")  # R_a (and the count); evidence: from its mean and log(1 + weight)
        layers.append((f"memory 1x1 {mc}->{c}", mc, c, 1, 1, hf, True))
    if mcfg.memory == "evidence":
        layers.append((f"confidence 1x1 {c}->{c}", c, c, 1, 1, hf, True))
    layers += [(f"gate 1x1 {c}->{c}", c, c, 1, 1, hf, True)] * (3 if mcfg.gate_reads_memory else 2)
    layers += [(f"residual 3x3 {c}->{c}", c, c, 3, 1, hf, True)] * (2 * mcfg.num_res_blocks)
    c_in = c
    for c_out in (*mcfg.predictor_channels, 2 * mcfg.flow_cells):  # the flow head: 2 per cell, 2 per pixel (sub-pixel)
        layers.append((f"predictor 3x3 {c_in}->{c_out}", c_in, c_out, 3, 1, hf, True))
        c_in = c_out
    counts: dict[tuple, int] = {}
    for layer in layers:
        counts[layer] = counts.get(layer, 0) + 1
    return [(*layer, n) for layer, n in counts.items()]


def bench_layers(scale: str, device: torch.device, iters: int = 10, batch: int | None = None,
                 amp: bool = False) -> list[dict[str, Any]]:
    """GFLOP/s of each of the scale's model's conv layers alone (forward + backward; the input
    gradient where the model needs it), in its configured memory format, at its batch."""
    from densephys.config import model_config_from, train_config_from

    cfg = compose_scale(scale)
    mcfg = model_config_from(cfg.model)
    b = batch or train_config_from(cfg.train).batch_size
    res = int(cfg.env.task.resolution)
    fmt = torch.channels_last if mcfg.channels_last else torch.contiguous_format
    out = []
    for name, c_in, c_out, k, stride, size, grad_in, count in layer_shapes(mcfg, res):
        conv = torch.nn.Conv2d(c_in, c_out, k, stride=stride, padding=k // 2, bias=False).to(device, memory_format=fmt)
        x = torch.randn(b, c_in, size, size, device=device).contiguous(memory_format=fmt).requires_grad_(grad_in)

        def step():
            conv.weight.grad = None
            x.grad = None
            with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
                y = conv(x)
            y.float().sum().backward()

        t = _timeit(step, iters, 2, device)
        size_out = -(-size // stride)
        macs = b * c_in * c_out * k * k * size_out * size_out
        out.append({"layer": name, "ms": 1e3 * t, "gflops": (3 if grad_in else 2) * 2 * macs / t / 1e9,
                    "mmac_per_frame": macs / b / 1e6, "count": count})
    return out


def summary_line(row: dict[str, Any], threads: int) -> str:
    """``training: <frames/s> frames/s, <GFLOP/s> GFLOP/s, <ratio> of the conv ceiling (<scale> scale, <n> threads)``."""
    amp = ", bf16 autocast" if row["amp"] == "bf16" else ""
    return (f"training: {row['frames_per_s']:.1f} frames/s, {row['achieved_gflops']:.1f} GFLOP/s, "
            f"{row['fraction_of_ceiling']:.2f} of the conv ceiling ({row['scale']} scale, {threads} threads{amp})")


@dataclasses.dataclass
class ModelOptions:
    """Options of ``python -m densephys.bench model`` (``key=value``; lists as ``key=[a,b]`` or one value)."""

    scales: list[str] = dataclasses.field(default_factory=lambda: ["cpu", "paper"],
                                          metadata={"help": "scale configs to benchmark"})
    threads: list[int] | None = dataclasses.field(default=None, metadata={
        "help": "torch thread counts to try (default: torch's current)"})
    iters: int = dataclasses.field(default=5, metadata={"help": "timed iterations (median)"})
    batch_size: int | None = dataclasses.field(default=None, metadata={"help": "override the configs' batch size"})
    max_batch_cpu: int = dataclasses.field(default=2, metadata={"help": "cap of the paper model's batch on a CPU"})
    device: str = dataclasses.field(default="auto", metadata={"choices": ("auto", "cpu", "cuda")})
    ref_batch: int = dataclasses.field(default=16, metadata={"help": "batch of the big reference conv"})
    json: str | None = dataclasses.field(default=None, metadata={"help": "also write the results to this JSON file"})
    amp: list[str] = dataclasses.field(default_factory=lambda: ["off", "bf16"], metadata={
        "choices": ("off", "bf16"),
        "help": "float32 (off) and/or bfloat16 autocast (bf16; skipped on a CPU without it)"})
    layers: bool = dataclasses.field(default=False, metadata={
        "help": "time each conv layer of the first scale's model alone instead (GFLOP/s per layer)"})
    profile: bool = dataclasses.field(default=False, metadata={
        "help": "profile one training step of the first scale's main job (torch.profiler) instead"})
    ddp: bool = dataclasses.field(default=False, metadata={
        "help": "time `ranks` DDP processes x 1 thread against 1 process x `ranks` threads instead (CPU, gloo)"})
    ranks: int = dataclasses.field(default=2, metadata={"help": "processes of the ddp=true comparison"})
    what_if: list[int] = dataclasses.field(default_factory=list, metadata={
        "help": "time the training step of the first scale with these what-if counts against none (e.g. [1,3])"})
    variants: list[str] = dataclasses.field(default_factory=list, metadata={
        "help": "time the training step of the first scale with each of these override sets (space-separated "
                "config overrides, e.g. ['model.push_input=true model.memory=evidence']) against the scale's own, "
                "alternating in one run: the ratios give equal-wall-time epochs of a lever"})


def _write_json(path: str | None, res: Any) -> None:
    if path:
        write_json(path, res)


def _bench_device(o: ModelOptions) -> torch.device:
    return torch.device("cuda" if (o.device == "auto" and torch.cuda.is_available()) else
                        ("cpu" if o.device == "auto" else o.device))


def _profile(o: ModelOptions) -> dict[str, Any]:
    """``profile=true``: where one training step of the first scale goes."""
    if o.threads:
        torch.set_num_threads(o.threads[0])
    res = profile_train_step(o.scales[0], iters=max(1, min(o.iters, 3)), batch=o.batch_size)
    _write_json(o.json, res)
    return res


def _layers(o: ModelOptions, device: torch.device) -> dict[str, Any]:
    """``layers=true``: GFLOP/s of each conv layer of the first scale's model alone, per ``amp``."""
    if o.threads:
        torch.set_num_threads(o.threads[0])
    res = {}
    for a in o.amp:
        rows = bench_layers(o.scales[0], device, iters=o.iters, batch=o.batch_size, amp=a == "bf16")
        print(f"\nconv layers of the {o.scales[0]} model alone, {torch.get_num_threads()} threads, {a}:")
        for r in rows:
            print(f"  {r['layer']:28} x{r['count']:<3} {r['ms']:7.2f} ms each  {r['gflops']:6.1f} GFLOP/s  "
                  f"({r['mmac_per_frame']:.1f} MMAC/frame each)")
        res[a] = rows
    _write_json(o.json, res)
    return res


def _print_rows(rows: list[dict[str, Any]]) -> None:
    hdr = (f"{'scale':6} {'res':>4} {'feat':>7} {'C':>3} {'blk':>3} {'batch':>5} {'T':>2} {'fmt':>6} {'amp':>4} "
           f"{'GMAC/fr':>8} {'frames/s':>9} {'GFLOP/s':>8} {'ceil fr/s':>9} {'of ceil':>7}")
    print(hdr)
    for r in rows:
        print(f"{r['scale']:6} {r['resolution']:>4} {r['features']:>7} {r['channels']:>3} {r['res_blocks']:>3} "
              f"{r['batch']:>5} {r['steps']:>2} {'cl' if r['channels_last'] else 'nchw':>6} {r['amp']:>4} "
              f"{r['gmac_per_frame']:>8.3f} {r['frames_per_s']:>9.2f} {r['achieved_gflops']:>8.1f} "
              f"{r['ceiling_frames_per_s']:>9.2f} {r['fraction_of_ceiling']:>7.2f} {r['note']}", flush=True)


def _bench_threads(o: ModelOptions, device: torch.device, threads: int,
                   amps: tuple[bool, ...]) -> tuple[dict, list[str]]:
    """The reference conv and every scale's rows at ``threads`` torch threads; returns the run's
    record and its summary lines (of the first scale in its configured memory format)."""
    torch.set_num_threads(threads)
    ref = {cl: conv_gflops(o.ref_batch, 64, 64, 64, device, cl, iters=o.iters) for cl in (False, True)}
    print(f"\n{device}, {threads} threads: big 3x3 conv fwd+bwd ({o.ref_batch}x64x64x64): "
          f"{ref[False]:.1f} GFLOP/s contiguous, {ref[True]:.1f} GFLOP/s channels_last", flush=True)
    rows = []
    for scale in o.scales:
        rows += bench_scale(scale, device, o.iters, o.max_batch_cpu, o.batch_size, ref, amps)
    _print_rows(rows)
    run = {"threads": threads, "conv_gflops": {"contiguous": ref[False], "channels_last": ref[True]}, "rows": rows}
    first = [r for r in rows if r["scale"] == o.scales[0] and r["default_format"]]
    return run, [summary_line(r, threads) for r in sorted(first, key=lambda r: r["amp"] == "off")]


def model_benchmark(o: ModelOptions) -> dict[str, Any]:
    """``python -m densephys.bench model``: the table of each scale at each thread count and the
    summary lines (see the module docs), or the profile / the conv layers (``profile``, ``layers``)."""
    if o.profile:
        return _profile(o)
    if o.ddp:
        res = ddp_scaling(o.scales[0], ranks=o.ranks, iters=o.iters, batch=o.batch_size)
        _write_json(o.json, res)
        return res
    if o.what_if:
        torch.set_num_threads((o.threads or [torch.get_num_threads()])[0])
        res = what_if_cost(o.scales[0], o.what_if, iters=o.iters, batch=o.batch_size)
        _write_json(o.json, res)
        return res
    if o.variants:
        torch.set_num_threads((o.threads or [torch.get_num_threads()])[0])
        res = variant_cost(o.scales[0], o.variants, iters=o.iters, batch=o.batch_size)
        _write_json(o.json, res)
        return res
    device = _bench_device(o)
    if o.layers:
        return _layers(o, device)
    amps = tuple(a == "bf16" for a in o.amp)
    if True in amps and device.type == "cpu" and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        print("note: this CPU has no bfloat16 in oneDNN; amp=bf16 skipped")
        amps = tuple(a for a in amps if not a) or (False,)
    results: dict[str, Any] = {"device": str(device), "torch": torch.__version__, "runs": []}
    summaries = []
    for threads in o.threads or [torch.get_num_threads()]:
        run, lines = _bench_threads(o, device, threads, amps)
        results["runs"].append(run)
        summaries += lines
    print("\nframes/s: the main job's training step (whole sequences, the memory carried, loss, backward, Adam) "
          "per frame; ceiling = the big conv's GFLOP/s (float32, same memory format) / (6 x MACs per frame)."
          " The summary is of the first scale in its configured memory format; the last line is float32.")
    for line in summaries:
        print(line)
    results["summary"] = summaries
    _write_json(o.json, results)
    return results


def what_if_cost(scale: str = "cpu", counts=(3,), iters: int = 5, batch: int | None = None) -> dict[str, Any]:
    """Training frames/s of ``scale``'s model with K what-if actions per step in the loss, for K = 0
    and each of ``counts`` (the executed frames; one thread per torch's setting). Prints a line per K."""
    from densephys.config import model_config_from
    from densephys.data.splits import steps_per_sequence

    cfg = compose_scale(scale)
    mcfg = model_config_from(cfg.model)
    res, b, steps = int(cfg.env.task.resolution), batch or int(cfg.train.batch_size), steps_per_sequence(cfg)
    out = {}
    for k in (0, *counts):
        seconds = time_train_step(mcfg, res, res, b, torch.device("cpu"), iters=iters, steps=steps, what_if=k)
        out[k] = b * steps / seconds
        print(f"what-if K={k}: {out[k]:.1f} training frames/s ({out[0] / out[k]:.2f}x the time of K=0; "
              f"scale={scale}, batch {b} x {steps} steps, {torch.get_num_threads()} thread(s))", flush=True)
    return {"scale": scale, "frames_per_s": out}


def variant_cost(scale: str = "cpu", variants=(), iters: int = 5, batch: int | None = None,
                 rounds: int = 3) -> dict[str, Any]:
    """Training frames/s of ``scale``'s model and of each override set in ``variants`` (a string of
    space-separated config overrides, e.g. ``"model.push_input=true model.memory=evidence"``), timed
    in turn over ``rounds`` rounds of ``iters`` steps each so that a shared machine's load falls on
    all alike; each config's figure is its median round. Prints a line per config with its time
    against the scale's own: a lever ``r`` times slower reaches equal wall time at ``epochs / r``."""
    from densephys.config import model_config_from
    from densephys.data.splits import steps_per_sequence

    base = compose_scale(scale)
    res, b, steps = int(base.env.task.resolution), batch or int(base.train.batch_size), steps_per_sequence(base)
    configs = {"(default)": model_config_from(base.model)}
    for v in variants:
        overrides = v.split()
        if not overrides or any("=" not in t for t in overrides):
            raise ValueError(f"variants: {v!r}: expected space-separated key=value config overrides")
        cfg = compose_scale(scale, overrides)
        if (int(cfg.env.task.resolution), steps_per_sequence(cfg)) != (res, steps):
            raise ValueError(f"variants: {v!r} changes the resolution or the sequence length; only model and "
                             "loss overrides are comparable here")
        configs[v] = model_config_from(cfg.model)
    seconds: dict[str, list[float]] = {name: [] for name in configs}
    for _ in range(rounds):
        for name, mcfg in configs.items():
            seconds[name].append(time_train_step(mcfg, res, res, b, torch.device("cpu"), iters=iters, steps=steps))
    fps = {name: b * steps / sorted(s)[len(s) // 2] for name, s in seconds.items()}
    ref = fps["(default)"]
    for name, f in fps.items():
        print(f"{name}: {f:.1f} training frames/s ({ref / f:.2f}x the time of the default; scale={scale}, "
              f"batch {b} x {steps} steps, {torch.get_num_threads()} thread(s), median of {rounds} rounds)", flush=True)
    return {"scale": scale, "frames_per_s": fps, "time_ratio": {name: ref / f for name, f in fps.items()}}


# --------------------------------------------------------------------------------------------
# ddp=true: ranks x 1 thread against 1 process x ranks threads
# --------------------------------------------------------------------------------------------


def time_ddp_step(mcfg, res: int, batch: int, steps: int, ranks, iters: int = 5, warmup: int = 2) -> float:
    """Seconds of one training step of the main job on this rank's ``batch`` sequences under DDP
    (:class:`~densephys.training.distributed.Replicas`: the loss, its all-reduced share, backward
    with the gradients averaged, Adam); the process group must be joined."""
    from densephys.models import DensePhysNet
    from densephys.training.distributed import Replicas

    device = torch.device("cpu")
    torch.manual_seed(0)
    net = DensePhysNet(mcfg).train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, betas=(0.9, 0.95))
    replicas = Replicas(net, ranks, device)
    td = synthetic_sequences(batch, steps, res, device)

    def step():
        part = td.clone()
        loss, stats = replicas.training_loss(part)
        loss, _, _ = replicas.reduce(loss, stats, part, True)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return _timeit(step, iters, warmup, device)


def _ddp_worker(rank: int, world: int, store: str, out: str, mcfg, res: int, batch: int, steps: int,
                iters: int) -> None:
    """One spawned rank of :func:`ddp_scaling`: 1 thread, gloo; rank 0 writes the median step time."""
    import torch.distributed as dist

    from densephys.training.distributed import Ranks

    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=world)
    try:
        t = time_ddp_step(mcfg, res, batch // world, steps, Ranks(rank=rank, world_size=world, backend="gloo"),
                          iters=iters)
        times = [None] * world
        dist.all_gather_object(times, t)
        if rank == 0:
            write_json(out, {"step_s": max(times)})
    finally:
        dist.destroy_process_group()


def ddp_scaling(scale: str = "cpu", ranks: int = 2, iters: int = 5, batch: int | None = None) -> dict[str, Any]:
    """Frames/s of the ``scale``'s training step (float32, its configured memory format) on 1
    process x 1 thread, 1 process x ``ranks`` threads and ``ranks`` DDP processes x 1 thread
    (gloo, spawned); prints the three and the scaling. Returns the figures."""
    import tempfile

    import torch.multiprocessing as mp

    from densephys.config import model_config_from, train_config_from
    from densephys.data.splits import steps_per_sequence
    from densephys.io import read_json
    from densephys.training.distributed import per_rank_batch

    cfg = compose_scale(scale)
    res, steps = int(cfg.env.task.resolution), steps_per_sequence(cfg)
    mcfg = dataclasses.replace(model_config_from(cfg.model), image_size=(res, res))
    batch = batch or train_config_from(cfg.train).batch_size
    per_rank_batch(batch, ranks)
    frames = batch * steps
    before = torch.get_num_threads()
    one = {}
    for threads in (1, ranks):
        torch.set_num_threads(threads)
        one[threads] = time_train_step(mcfg, res, res, batch, torch.device("cpu"), iters=iters, steps=steps)
    torch.set_num_threads(before)
    with tempfile.TemporaryDirectory() as tmp:
        out = f"{tmp}/ddp.json"
        mp.spawn(_ddp_worker, args=(ranks, f"{tmp}/store", out, mcfg, res, batch, steps, iters), nprocs=ranks,
                 join=True)
        t_ddp = read_json(out)["step_s"]
    fps = {"1x1": frames / one[1], f"1x{ranks}": frames / one[ranks], f"{ranks}x1": frames / t_ddp}
    result = {"scale": scale, "batch": batch, "steps": steps, "ranks": ranks, "resolution": res,
              "frames_per_s": fps, "scaling_vs_threads": fps[f"{ranks}x1"] / fps[f"1x{ranks}"],
              "scaling_vs_one_thread": fps[f"{ranks}x1"] / fps["1x1"]}
    print(f"\nDDP on the CPU ({scale} scale: global batch {batch} of {steps}-step sequences at {res}x{res}, float32; "
          f"median of {iters} steps):")
    print(f"  1 process  x 1 thread : {fps['1x1']:8.1f} frames/s")
    print(f"  1 process  x {ranks} threads: {fps[f'1x{ranks}']:8.1f} frames/s ({fps[f'1x{ranks}'] / fps['1x1']:.2f}x one thread)")
    print(f"  {ranks} ranks    x 1 thread : {fps[f'{ranks}x1']:8.1f} frames/s ({result['scaling_vs_one_thread']:.2f}x one "
          f"thread; batch {batch // ranks} per rank, gloo)")
    print(f"ddp scaling: {ranks} ranks x 1 thread = {result['scaling_vs_threads']:.2f} x the frames/s of 1 process x "
          f"{ranks} threads ({scale} scale)")
    return result
