"""How much each interaction kind can tell the ideal observer, whatever the policy (issue 35).

The ideal observer (one-pixel, 3-degree camera noise) reads explorations restricted to one kind:
balanced-random collisions or slides, and the information-seeking choice among collisions or
slides only, beside the experiment's own random and information-seeking explorations, on the
same novel-shape objects (trial ``i`` is episode ``seed + i``, as in ``experiment=exploration``).
Prints D_err per step (friction / mass, mean ± standard error over the objects) and writes the
curves to ``--out`` (JSON). ``--known-friction``: the observer starts knowing each object's friction
bin, so its mass row is what the interactions tell about mass once friction is pinned.

    .venv/bin/python scripts/exploration_kinds.py --objects 20 --steps 8 --out results/cpu/exploration_kinds.json

Needs no trained run: only the simulator.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf
from tqdm import tqdm

KINDS = ("random", "information", "random_collide", "information_collide", "random_slide", "information_slide")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", type=int, default=20)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--seed", type=int, default=2000)
    ap.add_argument("--candidates", type=int, default=12)
    ap.add_argument("--samples", type=int, default=12)
    ap.add_argument("--stride", type=int, default=2)
    ap.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    ap.add_argument("--known-friction", action="store_true",
                    help="the ideal observer starts knowing each object's friction bin (mass uniform)")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    for name in ("objects", "steps", "candidates", "samples", "stride"):
        if getattr(a, name) < 1:
            ap.error(f"--{name}={getattr(a, name)}: expected an integer >= 1")

    from densephys.compose import compose
    from densephys.envs import DensePhysEnv, TaskConfig
    from densephys.experiments.exploration import explore

    task = OmegaConf.to_container(compose("config", ["env=slide_collide"]).env.task, resolve=True)
    task.update(shape_split="test")
    env = DensePhysEnv(TaskConfig.from_dict(task), max_steps=None)
    p = {"steps": a.steps, "candidates": a.candidates, "samples": a.samples, "stride": a.stride}
    d_err = {k: [] for k in a.kinds}  # kind -> [objects][steps + 1][2]
    collisions = {k: [] for k in a.kinds}
    t0 = time.perf_counter()
    for i in tqdm(range(a.objects), desc="objects"):
        for kind in a.kinds:
            rec = explore(env, kind, p, a.seed + i, {}, known_friction=a.known_friction)
            d_err[kind].append(rec["readings"]["ideal"]["d_err"])
            collisions[kind].append(sum(int(x["type"]) == 1 for x in rec["actions"]))
    env.close()
    out = {"settings": vars(a) | {"out": str(a.out)}, "seconds": time.perf_counter() - t0, "kinds": {}}
    print("| exploration | collisions | " + " | ".join(f"k={k}" for k in range(a.steps + 1)) + " |")
    print("|---|---|" + "---|" * (a.steps + 1))
    for kind in a.kinds:
        arr = np.asarray(d_err[kind], np.float64)  # [objects, steps + 1, 2]
        m, se = arr.mean(0), arr.std(0, ddof=1) / np.sqrt(len(arr)) if len(arr) > 1 else np.zeros_like(arr[0])
        out["kinds"][kind] = {"mean": m.tolist(), "se": se.tolist(), "collisions": float(np.mean(collisions[kind]))}
        cells = " | ".join(f"{m[k, 0]:.2f} / {m[k, 1]:.2f} (±{se[k, 0]:.2f} / {se[k, 1]:.2f})" for k in range(a.steps + 1))
        print(f"| {kind} | {np.mean(collisions[kind]):.1f} of {a.steps} | {cells} |")
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(out, indent=1))
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
