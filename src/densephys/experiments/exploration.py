"""Exploration read by the ideal observer: random against information-seeking interactions.

``python -m densephys.experiments.exploration [objects=30] [steps=8] [seed=2000] [candidates=16]
[samples=16] [stride=2] [out=results/cpu] [cache=runs/experiments/exploration]``

Each trial is one object of a novel shape (the test split), with friction and mass drawn from the
30 x 30 grid (``env=slide_collide``, one object, no camera), explored for ``steps`` interactions
twice from the same start: by the paper's balanced-random policy
(:class:`~densephys.policies.BalancedRandomPolicy`) and by the information-seeking choice
(:class:`~densephys.policies.InformationSeekingPolicy`: ``candidates`` interactions scored under
``samples`` belief samples). Both are read by the :class:`~densephys.analysis.observer.IdealObserver`
(one-pixel, 3-degree camera noise). Per step: the posterior's D_err (the paper's formula) and its
median's |bin error|, friction and mass, averaged over the trials with the standard error.

Trial ``i`` depends on ``seed + i`` and the settings alone; each is kept as it finishes in
``<cache>/trials-<settings hash>.pt``, so a stopped run resumes at its first missing trial.
Writes ``<out>/exploration.{md,json,png}``.

Not built yet (see the issue): the rows read by R_p's decoders (the learned belief), and the
downstream effect on the novel task and slide to target; this is not yet an
``experiment=exploration`` of the evaluation suite.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

from densephys.analysis.observer import Belief, IdealObserver, ObserverConfig, most_informative, motion_of, task_simulator
from densephys.io import console

__all__ = ["SETTINGS", "run_trial", "run", "main"]

SETTINGS = {"objects": 30, "steps": 8, "seed": 2000, "candidates": 16, "samples": 16, "stride": 2,
            "out": "results/cpu", "cache": "runs/experiments/exploration"}
POLICIES = ("random", "information")
LABELS = {"random": "balanced random (the paper)", "information": "information-seeking"}


_log = console("densephys.exploration")


def _random_action(policy, task, counts: torch.Tensor) -> dict:
    """The balanced-random policy's next action for the task's object 0."""
    from tensordict import TensorDict

    from densephys import keys

    c = task.cfg
    td = TensorDict({keys.OBJECT_POSE: torch.as_tensor(task.object_poses()),
                     keys.INTERACTION_COUNTS: counts.clone(),
                     keys.SEGMENTATION: torch.zeros(c.resolution, c.resolution, dtype=torch.int64)}, batch_size=[])
    policy(td)
    return {name: int(td.get(("action", name))) for name in ("type", "object", "direction", "speed", "side")}


def run_trial(task, choose: str, steps: int, seed: int, settings: dict) -> dict:
    """One object (episode ``seed``) explored ``steps`` times by ``choose`` (``random`` or
    ``information``), read by the ideal observer: per-step D_err and median error, the actions."""
    from densephys import actions as A
    from densephys.policies import BalancedRandomPolicy, InformationSeekingPolicy

    task.reset(seed=seed)
    phys = task.physics()
    truth = (int(phys["friction_bin"][0]), int(phys["mass_bin"][0]))
    rng = np.random.default_rng(seed)
    config = ObserverConfig(stride=int(settings["stride"]))
    observer = IdealObserver(task_simulator(task), config, rng=rng)
    rand = BalancedRandomPolicy(task.cfg, seed=seed)
    info = InformationSeekingPolicy(task, config, num_candidates=int(settings["candidates"]),
                                    num_samples=int(settings["samples"]), seed=seed)
    counts = torch.zeros(A.NUM_TYPES, task.cfg.max_objects, dtype=torch.int64)
    d_err = [observer.belief.d_err(*truth)]
    median = [observer.belief.median_error(*truth)]
    actions, seconds = [], []
    for _ in range(steps):
        t0 = time.perf_counter()
        if choose == "random":
            action = _random_action(rand, task, counts)
        else:
            cands = info.candidates(torch.as_tensor(task.object_poses()[0, :2]))
            best, _ = most_informative(observer.belief, cands, observer.simulate, config.scale, rng, info.num_samples)
            action = cands[best]
        predicted = observer.predict(action)
        seconds.append(time.perf_counter() - t0)
        before = task.object_poses()[0].copy()
        task.run_interaction(task.parse_action(action))
        counts[action["type"], 0] += 1
        observer.update(predicted, observer.observe(motion_of(before, task.object_poses()[0])))
        d_err.append(observer.belief.d_err(*truth))
        median.append(observer.belief.median_error(*truth))
        actions.append(action)
    return {"truth": truth, "d_err": d_err, "median": median, "actions": actions, "choose_seconds": seconds,
            "left_workspace": bool(task.out_of_workspace())}


def _check(settings: dict) -> dict:
    out = dict(SETTINGS)
    for k, v in settings.items():
        if k not in SETTINGS:
            raise ValueError(f"unknown setting {k!r}: expected one of {sorted(SETTINGS)}")
        out[k] = v
    for k in ("objects", "steps", "candidates", "samples", "stride"):
        try:
            out[k] = int(out[k])
        except (TypeError, ValueError):
            raise ValueError(f"{k} must be an integer, got {out[k]!r}") from None
        if out[k] < 1:
            raise ValueError(f"{k} must be >= 1, got {out[k]}")
    out["seed"] = int(out["seed"])
    ObserverConfig(stride=out["stride"])  # checks the stride's range
    return out


def TrialCacheOf(settings: dict):
    """The trial cache of these settings (``<cache>/trials-<hash of the settings>.pt``)."""
    from densephys.experiments.records import TrialCache

    s = _check(settings)
    key = {k: s[k] for k in ("objects", "steps", "seed", "candidates", "samples", "stride")}
    tag = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]
    return TrialCache(Path(s["cache"]) / f"trials-{tag}.pt", key)


def run(settings: dict | None = None, progress: bool = True) -> dict:
    """Run (or resume) the comparison; returns the table written to ``<out>/exploration.json``."""
    from tqdm import tqdm

    from densephys.envs import load_env_config
    from densephys.envs.task import DensePhysTask

    s = _check(settings or {})
    cache = TrialCacheOf(s)
    task = DensePhysTask(task_config=load_env_config("slide_collide", shape_split="test"), obs_mode="none")
    t0 = time.perf_counter()
    try:
        for i in tqdm(range(s["objects"]), desc="exploration trials", disable=not progress):
            if i in cache.records:
                continue
            cache.put(i, {c: run_trial(task, c, s["steps"], s["seed"] + i, s) for c in POLICIES})
    finally:
        task.close()
    table = tabulate([cache.records[i] for i in range(s["objects"])], s)
    table["wall_seconds_this_run"] = time.perf_counter() - t0
    write(table, Path(s["out"]))
    return table


def tabulate(trials: list[dict], settings: dict) -> dict:
    """Per policy and step: mean and standard error over the trials of D_err and the median's
    error (friction, mass); the mean seconds to choose and predict one step."""
    rows = {}
    for c in POLICIES:
        d = np.array([t[c]["d_err"] for t in trials])  # [n, steps + 1, 2]
        med = np.array([t[c]["median"] for t in trials])
        n = len(trials)
        rows[c] = {"d_err_mean": d.mean(0).tolist(), "d_err_se": (d.std(0, ddof=1) / math.sqrt(n)).tolist() if n > 1 else None,
                   "median_mean": med.mean(0).tolist(),
                   "choose_seconds": float(np.mean([x for t in trials for x in t[c]["choose_seconds"]])),
                   "left_workspace": int(sum(t[c]["left_workspace"] for t in trials))}
    return {"settings": settings, "trials": len(trials), "rows": rows}


def _first_step_reaching(curve: np.ndarray, level: np.ndarray) -> list[int | None]:
    out = []
    for p in range(2):
        hit = [k for k in range(len(curve)) if curve[k, p] <= level[p]]
        out.append(hit[0] if hit else None)
    return out


def write(table: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "exploration.json").write_text(json.dumps(table, indent=2))
    s, rows = table["settings"], table["rows"]
    steps = s["steps"]
    lines = [f"# Exploration read by the ideal observer ({table['trials']} novel-shape objects, {steps} interactions)", "",
             "D_err of the ideal observer's posterior (friction / mass, mean ± standard error over the objects) "
             "after k interactions; at k = 0 the uniform prior.", "",
             "| policy | " + " | ".join(f"k={k}" for k in range(steps + 1)) + " | s per step |",
             "|---|" + "---|" * (steps + 2)]
    for c in POLICIES:
        r = rows[c]
        m, se = np.array(r["d_err_mean"]), np.array(r["d_err_se"]) if r["d_err_se"] else None
        cells = [f"{m[k, 0]:.2f} / {m[k, 1]:.2f}" + (f" (±{se[k, 0]:.2f} / {se[k, 1]:.2f})" if se is not None else "")
                 for k in range(steps + 1)]
        lines.append(f"| {LABELS[c]} | " + " | ".join(cells) + f" | {r['choose_seconds']:.2f} |")
    rnd, inf = np.array(rows["random"]["d_err_mean"]), np.array(rows["information"]["d_err_mean"])
    reach = _first_step_reaching(inf, rnd[-1])
    lines += ["", f"Random exploration's D_err after {steps} interactions ({rnd[-1, 0]:.2f} / {rnd[-1, 1]:.2f}) is "
              f"reached by information-seeking after {reach[0]} (friction) / {reach[1]} (mass) interactions "
              "(None: not within the budget).",
              "", f"Settings: {json.dumps(s)}. Command: `python -m densephys.experiments.exploration "
              + " ".join(f"{k}={v}" for k, v in s.items() if k in ('objects', 'steps', 'seed', 'candidates', 'samples', 'stride'))
              + "`.", "", "![exploration](exploration.png)", ""]
    (out / "exploration.md").write_text("\n".join(lines))
    _plot(out / "exploration.png", rows, steps)
    _log(f"wrote {out / 'exploration.md'}")
    print("\n".join(lines[4:4 + 2 + len(POLICIES)]), flush=True)


def _plot(path: Path, rows: dict, steps: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    ks = np.arange(steps + 1)
    for c in POLICIES:
        m = np.array(rows[c]["d_err_mean"])
        se = np.array(rows[c]["d_err_se"]) if rows[c]["d_err_se"] else np.zeros_like(m)
        for p, ax in enumerate(axes):
            ax.errorbar(ks, m[:, p], yerr=2 * se[:, p], marker="o", ms=3, capsize=2, label=LABELS[c])
    for p, (ax, name) in enumerate(zip(axes, ("friction", "mass"))):
        ax.set_title(f"{name}: ideal observer's D_err", fontsize=9)
        ax.set_xlabel("interactions")
        ax.axhline(7.5, ls=":", color="grey", lw=0.8)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in args):
        print(__doc__)
        return
    settings = {}
    for a in args:
        if "=" not in a:
            raise SystemExit(f"ERROR: expected key=value, got {a!r} (keys: {sorted(SETTINGS)})")
        k, v = a.split("=", 1)
        settings[k] = v
    try:
        run(settings)
    except ValueError as e:
        raise SystemExit(f"ERROR: {e}") from None


if __name__ == "__main__":
    main()
