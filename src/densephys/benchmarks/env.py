"""The simulator and data benchmarks of ``python -m densephys.bench`` (``env``, ``physics``,
``planner``, ``data``): each a function that prints its figures and returns them, and the
options of its command line (``EnvOptions`` ...).

``physics``: what the interactions reveal (:mod:`densephys.envs.calibration`): launch speeds,
distances and their slopes on friction and mass, over the training shapes.

``env``: interactions per second of one process (the balanced-random policy on the
slide+collide env, one object) at each resolution, split into physics, rendering, flow and
overhead (policy, tensordict, torchrl), beside the floor for the same work: the bare SAPIEN step
time (a scene with a table and one of our convex objects sliding, nothing else) times the physics
steps taken, plus
one bare SAPIEN render (depth + segmentation) per interaction. "physics ms" is the time of the
interaction loop, "(PhysX part)" the time spent inside PhysX steps of our scene (the rest is the
Python driving the pusher / striker and the rest checks); times are per interaction, renders
per frame. It then times a whole collection (``densephys.data.collect``, 2000 sequences by
default) with 1 and with 2 worker processes, and ends with the summary line
``collection: <n> interactions/s per process, <ratio>x the floor (64x64); 2 workers <s>x one``.

``planner``: milliseconds per planned slide (64 candidates in one batched step) of DensePhysNet's
slide-to-target planner at the cpu scale, and of the simulated reference (64 SAPIEN slides).

``data``: peak memory of one epoch of the streamed data path (:func:`bench_data`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np


def bare_step_seconds(n: int = 2000) -> float:
    """Seconds per ``scene.step()`` of a bare SAPIEN scene doing the same kind of work: a plane and
    one of our convex-mesh objects sliding on it (same timestep and solver iterations as the task)."""
    import sapien

    from densephys.envs.config import TaskConfig
    from densephys.envs.shapes import make_shape, mesh_file

    scene = sapien.Scene()
    scene.set_timestep(1 / TaskConfig().sim_freq)
    scene.add_ground(0.0, render=False)
    b = scene.create_actor_builder()
    b.add_convex_collision_from_file(mesh_file(make_shape(0)))
    obj = b.build()
    body = obj.find_component_by_type(sapien.physx.PhysxRigidDynamicComponent)
    times = []
    for rep in range(3):
        obj.set_pose(sapien.Pose([0, 0, 0.0]))
        total = 0.0
        for i in range(n // 20):  # kept sliding (awake), as in an interaction: a resting body sleeps
            body.set_linear_velocity([0.5, 0, 0])
            t = time.perf_counter()
            for _ in range(20):
                scene.step()
            total += time.perf_counter() - t
        times.append(total / (20 * (n // 20)))
    return float(np.min(times))


def bare_render_seconds(resolution: int, n: int = 30) -> float:
    """Seconds per depth + segmentation frame of a bare SAPIEN scene (after the first frame)."""
    import sapien

    scene = sapien.Scene()
    scene.add_ground(0.0)
    b = scene.create_actor_builder()
    b.add_box_collision(half_size=[0.03] * 3)
    b.add_box_visual(half_size=[0.03] * 3)
    b.build().set_pose(sapien.Pose([0, 0, 0.03]))
    cam = scene.add_camera(name="cam", width=resolution, height=resolution, fovy=0.5, near=0.05, far=2.0)
    cam.entity.set_pose(sapien.Pose([0, 0, 0.7], [0.7071068, 0, 0.7071068, 0]))

    def grab():
        scene.update_render()
        cam.take_picture()
        cam.get_picture("Position")
        cam.get_picture("Segmentation")

    grab()
    times = []
    for _ in range(n):
        scene.step()
        t = time.perf_counter()
        grab()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def _timed_rollouts(env, policy, sequences: int, steps: int) -> float:
    """Wall seconds of ``sequences`` seeded rollouts of ``steps`` after one warm-up rollout (shader
    compilation); ``env.timings`` and the task's PhysX seconds then hold those rollouts' alone."""
    env.rollout(steps, policy)
    env.timings.clear()
    env.task.physx_seconds = 0.0
    t0 = time.perf_counter()
    for s in range(sequences):
        env.set_seed(1000 + s)
        policy.set_seed(1000 + s)
        env.rollout(steps, policy)
    return time.perf_counter() - t0


def bench_env(resolutions=(64, 160), sequences: int = 20, steps: int = 9) -> list[dict]:
    """Run the env benchmark; returns one row of figures per resolution (and prints the table)."""
    import torch

    from densephys.envs import make_env
    from densephys.policies import BalancedRandomPolicy

    torch.set_num_threads(1)
    step_s = bare_step_seconds()
    rows = []
    for res in resolutions:
        env = make_env("slide_collide", resolution=res, seed=0)
        policy = BalancedRandomPolicy(env.config)
        wall = _timed_rollouts(env, policy, sequences, steps)
        tm = dict(env.timings)
        physx_s = env.task.physx_seconds
        render_s = bare_render_seconds(res)
        env.close()
        n = sequences * steps
        resets = sequences
        floor = step_s * tm["sim_steps"] + render_s * (n + resets)
        rows.append(dict(
            resolution=res, interactions=n, wall_s=wall, per_s=n / wall,
            physics_ms=1e3 * tm["physics"] / n, physx_ms=1e3 * physx_s / n, render_ms=1e3 * tm["render"] / (n + resets),
            flow_ms=1e3 * tm["flow"] / n, overhead_ms=1e3 * (wall - tm["physics"] - tm["render"] - tm["flow"]) / n,
            sim_steps=tm["sim_steps"] / n, floor_per_s=n / floor, bare_step_us=1e6 * step_s, bare_render_ms=1e3 * render_s,
        ))
    print("\n## env benchmark (one process, slide_collide, 1 object, balanced-random policy)\n")
    print(f"bare SAPIEN step: {rows[0]['bare_step_us']:.1f} us\n")
    print("| resolution | interactions/s | floor/s | floor / ours | physics ms (PhysX part) | render ms | flow ms "
          "| overhead ms | sim steps / interaction | floor physics ms | bare render ms |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['resolution']} | {r['per_s']:.1f} | {r['floor_per_s']:.1f} | {r['floor_per_s'] / r['per_s']:.2f}x "
              f"| {r['physics_ms']:.2f} ({r['physx_ms']:.2f}) | {r['render_ms']:.2f} | {r['flow_ms']:.2f} "
              f"| {r['overhead_ms']:.2f} | {r['sim_steps']:.0f} | {r['sim_steps'] * r['bare_step_us'] / 1e3:.2f} "
              f"| {r['bare_render_ms']:.2f} |")
    return rows


def bench_what_if(counts=(3,), resolution: int = 64, sequences: int = 10, steps: int = 9) -> dict[int, float]:
    """Collection cost of what-if supervision: executed interactions/s of one env process with
    ``K`` what-if actions per step (``what_if_actions``), for K = 0 and each of ``counts``; prints a
    line per K with its ratio to K = 0 and returns ``{K: interactions/s}``."""
    import torch

    from densephys.envs import make_env
    from densephys.policies import BalancedRandomPolicy

    torch.set_num_threads(1)
    out = {}
    for k in (0, *counts):
        env = make_env("slide_collide", resolution=resolution, seed=0, what_if_actions=k)
        policy = BalancedRandomPolicy(env.config)
        out[k] = sequences * steps / _timed_rollouts(env, policy, sequences, steps)
        what_if_ms = 1e3 * env.timings["what_if"] / (sequences * steps)
        env.close()
        print(f"what-if K={k}: {out[k]:.1f} interactions/s ({out[0] / out[k]:.2f}x the time of K=0; "
              f"{what_if_ms:.1f} ms of what-ifs per step)", flush=True)
    return out


def bench_workers(sequences: int = 2000, workers=(1, 2), resolution: int = 64, steps: int = 9,
                  folder: str | None = None) -> dict[int, float]:
    """Wall seconds of :func:`densephys.data.collect` of ``sequences`` slide+collide sequences at
    ``resolution`` with each number of ``workers`` (env processes), each into a fresh folder
    (removed afterwards unless ``folder`` is given), start-up and shader compilation included.
    Prints one line per count and returns ``{workers: seconds}``."""
    import shutil
    import tempfile
    from pathlib import Path

    from densephys.data.collect import collect
    from densephys.envs import load_env_config

    cfg = load_env_config("slide_collide", resolution=resolution)
    root = Path(folder) if folder else Path(tempfile.mkdtemp(prefix="densephys-bench-workers-"))
    out = {}
    try:
        for w in workers:
            path = root / f"workers{w}"
            shutil.rmtree(path, ignore_errors=True)
            t0 = time.perf_counter()
            collect(path, cfg, steps, sequences, seed=0, workers=w, progress=False)
            out[w] = time.perf_counter() - t0
            print(f"collect {sequences} x {steps} at {resolution}x{resolution}, {w} worker(s): {out[w]:.1f} s "
                  f"({sequences * steps / out[w]:.1f} interactions/s)", flush=True)
            shutil.rmtree(path, ignore_errors=True)
    finally:
        if folder is None:
            shutil.rmtree(root, ignore_errors=True)
    return out


def collection_summary(row: dict, worker_seconds: dict[int, float] | None) -> str:
    """``collection: <n> interactions/s per process, <ratio>x the floor (64x64); 2 workers <s>x one``."""
    line = (f"collection: {row['per_s']:.1f} interactions/s per process, {row['floor_per_s'] / row['per_s']:.2f}x "
            f"the floor ({row['resolution']}x{row['resolution']})")
    if worker_seconds and 1 in worker_seconds and len(worker_seconds) > 1:
        w = max(worker_seconds)
        line += f"; {w} workers {worker_seconds[1] / worker_seconds[w]:.2f}x one"
    return line


def bench_physics(num_shapes: int = 24, grid: int = 6, **task_fields) -> dict[str, dict]:
    """Slide and collision figures of merit (:mod:`densephys.envs.calibration`) of the default task
    (with ``task_fields`` overridden) over the first ``num_shapes`` training shapes and a
    ``grid`` x ``grid`` friction x mass grid; prints them and returns them."""
    from densephys.envs.calibration import run_trials, summarise
    from densephys.envs.properties import FRICTION_GRID, MASS_GRID
    from densephys.envs.task import DensePhysTask, TaskConfig

    cfg = TaskConfig(interactions=("slide", "collide"), **task_fields)
    task = DensePhysTask(task_config=cfg, obs_mode="none")
    mus = np.linspace(FRICTION_GRID[0], FRICTION_GRID[-1], grid)
    ms = np.linspace(MASS_GRID[0], MASS_GRID[-1], grid)
    shapes = range(min(num_shapes, cfg.num_train_shapes))
    t0 = time.perf_counter()
    out = {k: summarise(run_trials(task, k, shapes, mus, ms)) for k in ("slide", "collide")}
    task.close()
    s, c = out["slide"], out["collide"]
    print(f"\n## physics ({s['trials']} slides at {cfg.slide_speeds[3]} m/s and {c['trials']} collisions; "
          f"{len(shapes)} shapes x {grid} frictions x {grid} masses; {time.perf_counter() - t0:.1f} s)\n")
    print(f"slide: launch {s['launch_mean']:.3f} m/s, CV {s['launch_cv']:.3f}, slope on log friction "
          f"{s['launch_slope_friction']:+.3f}; by family " + ", ".join(f"{k} {v:.3f}" for k, v in s["launch_by_family"].items()))
    print(f"slide: free slide / v^2/(2 mu g) {s['free_to_theory']:.3f}; slope of log free distance on log friction at the "
          f"known launch {s['free_slope_friction']:.2f}; total distance {1e3 * s['distance_mean']:.1f} mm, residual sd of "
          f"log distance {s['sd_log_distance']:.3f}; tipped {100 * s['tipped']:.1f}%")
    print(f"collide: distance {1e3 * c['distance_mean']:.1f} mm (min {1e3 * c['distance_min']:.1f}); slope of log distance "
          f"on log mass at fixed friction {c['slope_mass_fixed_friction']:.2f}, on log friction {c['slope_friction']:.2f}; "
          f"residual sd {c['sd_log_distance']:.3f}; tipped {100 * c['tipped']:.1f}%")
    return out


def bench_planner(repeats: int = 20, threads: int = 2, run: str | None = None) -> dict:
    """Milliseconds per planned slide (64 candidates) of DensePhysNet's planner at the cpu scale
    (a trained run's model with ``run``, else a fresh one of the cpu config: the cost is the same),
    and of the simulated true-physics reference (64 SAPIEN slides)."""
    import torch
    from omegaconf import OmegaConf
    from torchrl.envs import TransformedEnv

    from densephys.camera import Camera
    from densephys.compose import compose
    from densephys.envs import DensePhysEnv, SlideTarget, TaskConfig
    from densephys.models import build_model
    from densephys.policies.planners import FlowPlanner, SimulatedPlanner
    from densephys.training.folders import load_trained_model

    cfg = compose("config", ["env=slide_collide", "scale=cpu"])
    torch.set_num_threads(threads)
    if run:
        model = load_trained_model(run)
    else:
        model, _ = build_model("densephysnet", OmegaConf.to_container(cfg.model, resolve=True))
        model.eval()
    task = OmegaConf.to_container(cfg.env.task, resolve=True)
    env = TransformedEnv(DensePhysEnv(TaskConfig.from_dict(task), seed=0), SlideTarget())
    td = env.reset()
    env.transform.set_target([0.05, 0.05])
    td = env.transform.observe(td)
    planner = FlowPlanner(model, Camera.from_info(env.base_env.camera_info()), env.base_env.config.max_objects)
    for _ in range(3):
        planner(td.clone())
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        planner(td.clone())
        t.append(time.perf_counter() - t0)
    sim = SimulatedPlanner(env.base_env.task, "true")
    ts = []
    for _ in range(3):
        t0 = time.perf_counter()
        sim(td.clone())
        ts.append(time.perf_counter() - t0)
    env.close()
    out = {"plan_ms": 1000 * float(np.median(t)), "plan_ms_min": 1000 * float(np.min(t)),
           "simulated_ms": 1000 * float(np.median(ts)), "threads": threads, "resolution": int(task["resolution"])}
    print(f"planner: {out['plan_ms']:.0f} ms per planned step (median of {repeats}, min {out['plan_ms_min']:.0f}; "
          f"64 candidates, cpu scale {out['resolution']}x{out['resolution']}, {threads} threads); simulated true-physics "
          f"reference {out['simulated_ms']:.0f} ms (64 SAPIEN slides)")
    return out


def _rss() -> dict[str, int]:
    """This process's resident memory (bytes): total, anonymous, file-backed (Linux)."""
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            for key, name in (("VmRSS:", "rss"), ("RssAnon:", "anon"), ("RssFile:", "file")):
                if line.startswith(key):
                    out[name] = int(line.split()[1]) * 1024
    return out


def _write_synthetic(path: str, n: int, t: int, r: int) -> None:
    """A dataset of ``n`` sequences of ``t`` steps at ``r x r`` in the collected layout (float16
    depth and flow, uint8 segmentations), written chunk by chunk; depth and flow random."""
    import torch
    from tensordict import TensorDict

    from densephys import keys

    shapes = {keys.DEPTH: ((n, t, 1, r, r), torch.float16), keys.SEGMENTATION: ((n, t, r, r), torch.uint8),
              keys.ACTION_VECTOR: ((n, t, 27), torch.float32), keys.IS_INIT: ((n, t, 1), torch.bool),
              keys.NEXT_DEPTH: ((n, t, 1, r, r), torch.float16), keys.NEXT_SEGMENTATION: ((n, t, r, r), torch.uint8),
              keys.NEXT_FLOW: ((n, t, 2, r, r), torch.float16)}
    td = TensorDict({}, [n, t])
    phys = {k: torch.zeros((), dtype=torch.int64).expand(n, t, 4) for k in (keys.MASS_BIN, keys.FRICTION_BIN, keys.MATERIAL)}
    td.set(keys.PHYSICS, TensorDict(phys, [n, t]))
    for k, (shape, dt) in shapes.items():
        td.set(k, torch.zeros((), dtype=dt).expand(shape))  # shape and dtype only: no memory
    mm = td.memmap_like(path)
    g = torch.Generator().manual_seed(0)
    for i in range(0, n, 100):
        j = min(n, i + 100)
        mm[i:j].get(keys.DEPTH).copy_((0.7 - 0.05 * torch.rand(j - i, t, 1, r, r, generator=g)).half())
        mm[i:j].get(keys.NEXT_FLOW).copy_(torch.randn(j - i, t, 2, r, r, generator=g).half())


def bench_data(sequences: int = 8000, steps: int = 9, resolution: int = 160, batch_size: int = 32,
               folder: str | None = None, keep: bool = False) -> dict:
    """Peak memory of one epoch of the streamed data path at (by default) the paper's sizes.

    Writes a synthetic dataset of that shape (the collected layout: float16 depth and flow,
    uint8 segmentations; random values) as a memmap, then reads one epoch of shuffled training
    batches through :class:`densephys.data.sequences.Sequences` with ``stream=True`` (what
    ``train.stream_data=true`` does), converting to float32, and records the peak resident memory
    after each batch (no model: the data path's own footprint)."""
    import multiprocessing as mp
    import shutil
    import tempfile
    from pathlib import Path

    import torch
    from tensordict import TensorDict

    from densephys import keys
    from densephys.data.sequences import Sequences, iterate_batches

    base = folder or tempfile.mkdtemp(prefix="densephys-bench-data-")
    path = f"{base}/train"
    t0 = time.perf_counter()
    # written by another process, so that none of its pages is resident in this one
    proc = mp.get_context("spawn").Process(target=_write_synthetic, args=(path, sequences, steps, resolution))
    proc.start()
    proc.join()
    if proc.exitcode != 0:
        raise RuntimeError(f"writing the synthetic dataset failed (exit {proc.exitcode})")
    write_s = time.perf_counter() - t0
    n, t, r = sequences, steps, resolution
    start = _rss()
    data = Sequences.from_tensordict(TensorDict.load_memmap(path), stream=True)
    peak = dict(start)
    t0 = time.perf_counter()
    for idx in iterate_batches(len(data), batch_size, generator=torch.Generator().manual_seed(0)):
        batch = data.training_input(idx)
        assert batch.get(keys.DEPTH).dtype == torch.float32
        del batch
        now = _rss()
        peak = {k: max(peak[k], now[k]) for k in peak}
    epoch_s = time.perf_counter() - t0
    on_disk = sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())
    in_ram = data.nbytes()
    if not keep and folder is None:
        shutil.rmtree(base, ignore_errors=True)
    gib = 2**30
    out = {"sequences": n, "steps": t, "resolution": r, "batch_size": batch_size, "on_disk_gib": on_disk / gib,
           "in_ram_float32_gib": in_ram / gib, "peak_rss_gib": peak["rss"] / gib, "peak_anon_gib": peak["anon"] / gib,
           "peak_file_gib": peak["file"] / gib, "start_rss_gib": start["rss"] / gib, "epoch_s": epoch_s,
           "write_s": write_s}
    print(f"data: one streamed epoch of {n} x {t} steps at {r}x{r} (batch {batch_size}): peak RSS "
          f"{out['peak_rss_gib']:.2f} GiB (anonymous {out['peak_anon_gib']:.2f}, file-backed {out['peak_file_gib']:.2f}; "
          f"{out['start_rss_gib']:.2f} before), {epoch_s:.0f} s; in RAM as float32 it would be {out['in_ram_float32_gib']:.1f} GiB "
          f"({out['on_disk_gib']:.1f} GiB on disk)")
    return out


@dataclasses.dataclass
class EnvOptions:
    """Options of ``python -m densephys.bench env``."""

    resolutions: list[int] = dataclasses.field(default_factory=lambda: [64, 160])
    sequences: int = 20
    steps: int = 9
    worker_sequences: int = dataclasses.field(default=2000, metadata={
        "help": "sequences of the 1-vs-2-worker collection (0: skip it)"})
    workers: list[int] = dataclasses.field(default_factory=lambda: [1, 2])
    what_if: list[int] = dataclasses.field(default_factory=lambda: [3], metadata={
        "help": "what-if actions per step whose collection cost is timed against none ([]: skip)"})


def env_benchmark(o: EnvOptions) -> dict:
    """The env table, the timed collections, the what-if cost and the summary line (module docs)."""
    rows = bench_env(o.resolutions, o.sequences, o.steps)
    ws = bench_workers(o.worker_sequences, o.workers, o.resolutions[0], o.steps) if o.worker_sequences else None
    wi = bench_what_if(o.what_if, o.resolutions[0], max(1, o.sequences // 2), o.steps) if o.what_if else None
    print(collection_summary(rows[0], ws))
    return {"rows": rows, "worker_seconds": ws, "what_if_per_s": wi}


@dataclasses.dataclass
class PhysicsOptions:
    """Options of ``python -m densephys.bench physics``."""

    shapes: int = 24
    grid: int = 6


def physics_benchmark(o: PhysicsOptions) -> dict:
    return bench_physics(o.shapes, o.grid)


@dataclasses.dataclass
class PlannerOptions:
    """Options of ``python -m densephys.bench planner``."""

    repeats: int = 20
    threads: int = 2
    run: str | None = dataclasses.field(default=None, metadata={
        "help": "a run folder whose trained model plans (default: a fresh model)"})


def planner_benchmark(o: PlannerOptions) -> dict:
    return bench_planner(o.repeats, o.threads, o.run)


@dataclasses.dataclass
class DataOptions:
    """Options of ``python -m densephys.bench data``."""

    sequences: int = 8000
    steps: int = 9
    resolution: int = 160
    batch_size: int = 32
    folder: str | None = dataclasses.field(default=None, metadata={
        "help": "where to write the synthetic dataset (default: a temp folder, removed)"})


def data_benchmark(o: DataOptions) -> dict:
    return bench_data(o.sequences, o.steps, o.resolution, o.batch_size, o.folder)
