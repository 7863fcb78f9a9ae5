"""Benchmarks that print figures: ``python -m densephys.bench env`` and ``python -m densephys.bench model``.

``env``: interactions per second of one process (the balanced-random policy on the
slide+collide env, one object) at each resolution, split into physics, rendering, flow and
overhead (policy, tensordict, torchrl), beside the floor for the same work: the bare SAPIEN step
time (a scene with a table and one of our convex objects sliding, nothing else) times the physics
steps taken, plus
one bare SAPIEN render (depth + segmentation) per interaction. "physics ms" is the time of the
interaction loop, "(PhysX part)" the time spent inside PhysX steps of our scene (the rest is the
Python driving the pusher / striker and the rest checks); times are per interaction, renders
per frame.

``model``: training throughput of the model against this machine's convolution ceiling
(:mod:`densephys.bench_model`).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def bare_step_seconds(n: int = 2000) -> float:
    """Seconds per ``scene.step()`` of a bare SAPIEN scene doing the same kind of work: a plane and
    one of our convex-mesh objects sliding on it (same timestep and solver iterations as the task)."""
    import sapien

    from densephys.envs.shapes import make_shape, mesh_file
    from densephys.envs.task import TaskConfig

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
        env.rollout(steps, policy)  # warm-up (shader compilation)
        env.timings.clear()
        env.task.physx_seconds = 0.0
        t0 = time.perf_counter()
        for s in range(sequences):
            env.set_seed(1000 + s)
            policy.set_seed(1000 + s)
            env.rollout(steps, policy)
        wall = time.perf_counter() - t0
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


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in ("env", "model"):
        sys.exit("usage: python -m densephys.bench {env,model} [options]")
    if argv[0] == "model":
        from densephys.bench_model import main as model_main

        return model_main(argv[1:])
    p = argparse.ArgumentParser(prog="python -m densephys.bench env")
    p.add_argument("--resolutions", type=int, nargs="+", default=[64, 160])
    p.add_argument("--sequences", type=int, default=20)
    p.add_argument("--steps", type=int, default=9)
    a = p.parse_args(argv[1:])
    bench_env(a.resolutions, a.sequences, a.steps)


if __name__ == "__main__":
    main()
