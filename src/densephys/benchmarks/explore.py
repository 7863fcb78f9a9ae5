"""``python -m densephys.bench explore``: the seconds of one information-seeking step.

One step of :class:`~densephys.policies.InformationSeekingPolicy` is the choice (``candidates`` x
``samples`` what-if simulations, :func:`~densephys.analysis.observer.most_informative`) plus the
observer's prediction of the chosen action under every hypothesis (the stride's sub-grid,
:meth:`~densephys.analysis.observer.IdealObserver.predict`). Both are timed on the default task
(one object of a novel shape, no camera) from ``repeats`` start states, for every pair of the
candidate and sample counts asked for; the issue's budget is 5 s per step on the 2-core machine.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

__all__ = ["ExploreOptions", "explore_benchmark"]


@dataclasses.dataclass
class ExploreOptions:
    """Options of ``python -m densephys.bench explore``."""

    candidates: list[int] = dataclasses.field(default_factory=lambda: [8, 12, 16])
    samples: list[int] = dataclasses.field(default_factory=lambda: [8, 12, 16])
    stride: int = 2
    repeats: int = 3
    threads: int = 1


def explore_benchmark(o: ExploreOptions) -> dict:
    from densephys.analysis.observer import Belief, IdealObserver, ObserverConfig, most_informative, task_simulator
    from densephys.envs import load_env_config
    from densephys.envs.task import DensePhysTask
    from densephys.policies import InformationSeekingPolicy

    torch.set_num_threads(o.threads)
    task = DensePhysTask(task_config=load_env_config("slide_collide", shape_split="test"), obs_mode="none")
    config = ObserverConfig(stride=o.stride)
    rows = []
    try:
        predict_s = []
        for r in range(o.repeats):
            task.reset(seed=r)
            obs = IdealObserver(task_simulator(task), config)
            t0 = time.perf_counter()
            obs.predict(dict(type=0, object=0, direction=r % 16, speed=3, side=0))
            predict_s.append(time.perf_counter() - t0)
        predict = float(np.mean(predict_s))
        print(f"predict (stride {o.stride}, {len(obs.sub) ** 2} what-ifs): {predict:.2f} s", flush=True)
        print("| candidates | samples | choose s | step s (choose + predict) |\n|---|---|---|---|", flush=True)
        for c in o.candidates:
            for s in o.samples:
                times = []
                for r in range(o.repeats):
                    task.reset(seed=r)
                    policy = InformationSeekingPolicy(task, config, num_candidates=c, num_samples=s, seed=r)
                    cands = policy.candidates(torch.as_tensor(task.object_poses()[0, :2]))
                    t0 = time.perf_counter()
                    most_informative(Belief(), cands, policy.observer.simulate, config.scale, policy.rng, s)
                    times.append(time.perf_counter() - t0)
                choose = float(np.mean(times))
                rows.append({"candidates": c, "samples": s, "choose_s": choose, "step_s": choose + predict})
                print(f"| {c} | {s} | {choose:.2f} | {choose + predict:.2f} |", flush=True)
    finally:
        task.close()
    return {"predict_s": predict, "rows": rows, "threads": o.threads}
