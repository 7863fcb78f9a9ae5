"""Exploration that reveals friction and mass fastest (issue 35, beyond the paper).

``python -m densephys.evaluate experiment=exploration`` (settings: ``conf/experiment/exploration.yaml``).

Each trial is one object of a novel shape (the test split) with friction and mass drawn from the
30 x 30 grid, in the run's env with its camera (one object), explored for ``steps`` interactions
from the same start by

- ``random``: the paper's balanced-random policy (:class:`~densephys.policies.BalancedRandomPolicy`);
- ``information``: the information-seeking choice under the ideal observer's belief
  (:class:`~densephys.policies.InformationSeekingPolicy`: ``candidates`` interactions scored by
  the expected information gain of their outcomes under ``samples`` belief samples, simulated);
- ``information_learned``: the same choice under the learned belief of each trained run (the
  30-way decoders' posterior read from R_p at the current step,
  :class:`~densephys.analysis.learned_belief.LearnedBelief`; the product of the friction and mass
  marginals), one exploration per training seed.

Readers, per step ``k = 0..steps``: the :class:`~densephys.analysis.observer.IdealObserver`
(one-pixel, 3-degree camera noise; it reads ``random`` and ``information``) and each run's
decoders (they read all three; the decoders of step ``k`` are fit on R_p at step ``k`` of the
run's training sequences, the probe's sequences and C, the last fitted step beyond the
sequences' length). The rows: D_err (the paper's formula, the posterior as p) of friction and
mass per step, mean and standard error over the objects (the R_p rows also mean ± std over the
training seeds).

Downstream (``downstream``): in each trial, the object where the exploration left it after 3
information-seeking interactions, and after 3 and 7 random ones; the property estimate of each
reader there (the posterior mean) chooses :mod:`densephys.experiments.novel_task`'s cube hit and,
for slide to target (:mod:`densephys.experiments.planning`'s disc), the slide of the 64 whose end
simulated with the estimate lies nearest the target; both are scored with the true properties, and
the true properties' choices (and, for slides, the prior mean's) are the references.

Trial ``i`` depends on ``seed + i``, the settings, the runs and the code alone; each is kept as it
finishes (:func:`~densephys.experiments.records.trial_cache`), so a stopped run resumes at its
first missing trial. Writes ``<results_dir>/<scale>/exploration.{md,json,png}``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from densephys import actions as A
from densephys import keys
from densephys.analysis.observer import Belief, IdealObserver, ObserverConfig, motion_of, task_simulator
from densephys.envs.properties import FRICTION_GRID, MASS_GRID
from densephys.experiments import Analysis, ExperimentError, RunResult, log, register_experiment
from densephys.experiments.records import trial_cache

__all__ = ["ROWS", "fit_step_decoders", "explore", "run_trial", "tabulate", "analyse"]

SETTINGS = ("objects", "steps", "seed", "candidates", "samples", "stride", "downstream")
ROWS = {  # table row: (exploration, reader)
    "random": ("random", "ideal"),
    "information": ("information", "ideal"),
    "learned_random": ("random", "learned"),
    "learned_information": ("information_learned", "learned"),
    "learned_reads_information": ("information", "learned"),
}
LABELS = {"random": "balanced random, read by the ideal observer",
          "information": "information-seeking (ideal observer), read by the ideal observer",
          "learned_random": "balanced random, read by R_p's decoders",
          "learned_information": "information-seeking (R_p's belief), read by R_p's decoders",
          "learned_reads_information": "information-seeking (ideal observer), read by R_p's decoders"}
DOWNSTREAM = (("information", 3), ("random", 3), ("random", 7))
SLIDE_RADIUS_TRIALS = 20  # episodes that measure slide to target's disc (planning's radius_trials)  # (exploration, interactions) of the novel task


def _params(exp: DictConfig, scale: str) -> dict:
    """The trial settings, with the scale's entry of ``by_scale`` merged in, checked."""
    p = {k: exp[k] for k in SETTINGS}
    p.update(OmegaConf.to_container(exp.by_scale, resolve=True).get(scale) or {})
    for k in ("objects", "steps", "candidates", "samples", "stride"):
        if isinstance(p[k], bool) or not isinstance(p[k], int) or p[k] < 1:
            raise ExperimentError(f"experiment.{k}={p[k]!r}: expected an integer >= 1")
    try:
        ObserverConfig(stride=p["stride"])
    except ValueError as e:
        raise ExperimentError(f"experiment.stride={p['stride']!r}: {e}") from None
    return p


# ---------------------------------------------------------------------- the learned belief
def fit_step_decoders(run: RunResult, steps: int):
    """The run's model and its friction and mass decoders on R_p at every step ``0..steps`` its
    training sequences have (the probe's sequences, pool and C): a
    :class:`~densephys.analysis.learned_belief.LearnedBelief`."""
    from densephys.analysis.learned_belief import LearnedBelief
    from densephys.analysis.probes import fit_property_decoders
    from densephys.data.sequences import load_sequences
    from densephys.data.splits import collect_splits, dataset_path
    from densephys.training.folders import load_trained_model
    from densephys.training.validation import extract_representations

    t0 = time.perf_counter()
    model = load_trained_model(run.folder)
    if not dataset_path(run.cfg, "train").exists():
        collect_splits(run.cfg, progress=False)
    n = run.cfg.probe.train_sequences
    data = load_sequences(dataset_path(run.cfg, "train"), max_sequences=None if n is None else int(n))
    reps = extract_representations(model, data, pool=int(run.cfg.probe.pool))
    labels = {prop: reps[f"{prop}_bin"] for prop in ("friction", "mass")}
    decoders = {k: fit_property_decoders(reps["R_p"][:, k], labels, C=float(run.cfg.probe.C),
                                         workers=torch.get_num_threads())
                for k in range(min(steps, data.steps - 1) + 1)}
    log(f"exploration: decoders of {run.env}/{run.model}/seed {run.seed} at steps 0..{max(decoders)} "
        f"({time.perf_counter() - t0:.0f} s)")
    return LearnedBelief(model, decoders, pool=int(run.cfg.probe.pool), action_dim=int(data.action.shape[-1]))


def _mean(belief: Belief) -> dict[str, float]:
    """The posterior mean friction and mass (grid units)."""
    pf, pm = belief.marginals()
    return {"friction": float(pf @ FRICTION_GRID), "mass": float(pm @ MASS_GRID)}


def _with_state(td, state):
    out = td.clone(False)
    if state is not None:
        out.set(keys.MODEL_STATE, state)
    return out


# ---------------------------------------------------------------------- one exploration
class _Readings:
    """Per-step D_err, median error and posterior mean of each reader of one exploration."""

    def __init__(self, truth):
        self.truth, self.out = truth, {}

    def add(self, reader, belief: Belief) -> None:
        r = self.out.setdefault(reader, {"d_err": [], "median": [], "mean": []})
        r["d_err"].append(belief.d_err(*self.truth))
        r["median"].append(belief.median_error(*self.truth))
        r["mean"].append(_mean(belief))


KINDS = ("random", "information", "information_learned")
"""The explorations of the experiment's rows (:data:`ROWS`)."""
DIAGNOSTIC_KINDS = ("random_collide", "information_collide", "random_slide", "information_slide")
"""Explorations restricted to one interaction kind (``scripts/exploration_kinds.py``): how much each
kind can tell the ideal observer per interaction, whatever the policy."""


def _only(kind: str) -> str | None:
    """The one interaction type exploration ``kind`` is restricted to (``"collide"``, ``"slide"``), or None."""
    return kind.rsplit("_", 1)[1] if kind in DIAGNOSTIC_KINDS else None


def _choose(kind: str, td, rand, info, observer, beliefs: dict) -> dict:
    """The next action of exploration ``kind`` (written into ``td``), as an action dict."""
    from densephys.policies.information import write_action

    if kind.startswith("random"):
        rand(td)
        return {name: int(td.get((keys.ACTION, name))) for name in ("type", "object", "direction", "speed", "side")}
    belief = next(iter(beliefs.values())) if kind == "information_learned" else observer.belief
    cands = info.candidates(td.get(keys.OBJECT_POSE)[0, :2])
    if _only(kind) is not None:
        keep = [c for c in cands if c["type"] == A.INTERACTIONS.index(_only(kind))]
        cands = keep or cands  # none in the workspace: fall back to every candidate
    action = cands[info.choose(belief, cands)]
    write_action(td, action, info.task.cfg.max_objects)
    return action


def explore(env, kind: str, p: dict, seed: int, learned: dict, known_friction: bool = False) -> dict:
    """One exploration ``kind`` (module docs) of episode ``seed`` for ``p["steps"]`` interactions,
    read at every step by the ideal observer (not for ``information_learned``) and by every
    ``learned`` reader (``{training seed: LearnedBelief}``): ``{"readings": {reader: {"d_err",
    "median", "mean"}}, "poses", "actions", "seconds": {"choose", "predict", "read"} per step,
    "left_workspace", "truth"}``. ``known_friction`` (a diagnostic): the ideal observer starts
    knowing the object's friction bin (its mass uniform), so its mass reading is what the
    interactions tell once friction is known."""
    from torchrl.envs.utils import step_mdp

    from densephys.policies import BalancedRandomPolicy, InformationSeekingPolicy

    task = env.task
    env.set_seed(seed)
    td = env.reset()
    phys = task.physics()
    rd = _Readings((int(phys["friction_bin"][0]), int(phys["mass_bin"][0])))
    config = ObserverConfig(stride=int(p["stride"]))
    rng = np.random.default_rng(seed)
    observer = None if kind == "information_learned" else IdealObserver(task_simulator(task), config, rng=rng)
    if known_friction and observer is not None:
        observer.belief = Belief.from_marginals(np.eye(len(FRICTION_GRID))[rd.truth[0]], np.ones(len(MASS_GRID)))
    info = InformationSeekingPolicy(task, config, num_candidates=int(p["candidates"]), num_samples=int(p["samples"]),
                                    seed=seed)
    if kind not in KINDS + DIAGNOSTIC_KINDS:
        raise ExperimentError(f"exploration kind {kind!r}: expected one of {KINDS + DIAGNOSTIC_KINDS}")
    rand_cfg = task.cfg if _only(kind) is None else dataclasses.replace(task.cfg, interactions=(_only(kind),))
    rand, states = BalancedRandomPolicy(rand_cfg, seed=seed), {s: None for s in learned}
    poses, actions, seconds = [], [], {"choose": [], "predict": [], "read": []}
    for k in range(int(p["steps"]) + 1):
        poses.append(task.object_poses()[0].astype(np.float64).tolist())
        t0 = time.perf_counter()
        beliefs = {s: r.read(_with_state(td, states[s]), k) for s, r in learned.items()}
        seconds["read"].append((time.perf_counter() - t0) / max(len(learned), 1))
        for s, b in beliefs.items():
            rd.add(s, b)
        if observer is not None:
            rd.add("ideal", observer.belief)
        if k == int(p["steps"]):
            break
        t0 = time.perf_counter()
        actions.append(_choose(kind, td, rand, info, observer, beliefs))
        t1 = time.perf_counter()
        predicted = None if observer is None else observer.predict(actions[-1])
        seconds["choose"].append(t1 - t0)
        seconds["predict"].append(time.perf_counter() - t1)
        for s, r in learned.items():
            states[s] = r.advance(_with_state(td, states[s])).get((keys.NEXT, keys.MODEL_STATE))
        before = task.object_poses()[0].copy()
        td = step_mdp(env.step(td))
        if observer is not None:
            observer.update(predicted, observer.observe(motion_of(before, task.object_poses()[0])))
    return {"readings": rd.out, "poses": poses, "actions": actions, "seconds": seconds,
            "left_workspace": bool(task.out_of_workspace()),
            "truth": {"friction_bin": rd.truth[0], "mass_bin": rd.truth[1], "friction": float(phys["friction"][0]),
                      "mass": float(phys["mass"][0]), "shape_id": int(phys["shape_id"][0])}}


def run_trial(env, p: dict, seed: int, learned: dict, hit_task=None, trange=None, slide_radius=None) -> dict:
    """Every exploration of trial ``seed``: ``{"truth", "random", "information",
    "information_learned": {training seed: ...}, "downstream"}`` (each as :func:`explore`)."""
    rec = {"random": explore(env, "random", p, seed, learned), "information": explore(env, "information", p, seed, learned),
           "information_learned": {s: explore(env, "information_learned", p, seed, {s: r}) for s, r in learned.items()}}
    rec["truth"] = rec["random"].pop("truth")
    rec["information"].pop("truth")
    for r in rec["information_learned"].values():
        r.pop("truth")
    rec["downstream"] = None if hit_task is None else downstream(hit_task, rec, seed, trange, slide_radius)
    return rec


# ---------------------------------------------------------------------- downstream: the novel task
def _downstream_points(rec: dict) -> list[tuple[str, int, str, list, dict]]:
    """``(exploration, k, reader, pose, estimate)`` of every downstream point of a trial (:data:`DOWNSTREAM`;
    ``k`` clipped to the trial's steps): the ideal observer on its own explorations, each run's
    decoders on random and on its own information-seeking exploration."""
    steps = len(rec["random"]["poses"]) - 1
    out = []
    for kind, k in dict.fromkeys((kind, min(k, steps)) for kind, k in DOWNSTREAM):
        explorations = {"ideal": rec[kind]} if kind == "random" else {"ideal": rec["information"]}
        for s, r in rec["information_learned"].items():
            explorations[s] = rec["random"] if kind == "random" else r
        for reader, e in explorations.items():
            out.append((kind, k, reader, e["poses"][k], e["readings"][reader]["mean"][k]))
    return out


class _Slides:
    """Slide to target at one placed pose of the cube task's scene (which has the paddle): the 64
    slides' ends simulated with the true properties (once), and a property estimate scored by the
    end that its chosen slide reaches with them (what executing it gives: a what-if restores the
    scene bit for bit)."""

    def __init__(self, task, target):
        self.task, self.target = task, np.asarray(target, np.float64)
        self.true_ends = self.ends(None)

    def ends(self, est: dict | None) -> np.ndarray:
        from densephys.policies.planners import simulated_slide_ends

        props = {} if est is None else {"mass": est["mass"], "friction": est["friction"]}
        return simulated_slide_ends(self.task, 0, **props).numpy()

    def error(self, est: dict | None) -> float:
        ends = self.true_ends if est is None else self.ends(est)
        best = int(np.linalg.norm(ends - self.target, axis=1).argmin())
        return float(np.linalg.norm(self.true_ends[best] - self.target))


def downstream(hit_task, rec: dict, seed: int, trange, slide_radius: float | None = None) -> list[dict]:
    """The novel task at every downstream point of a trial: the object placed where that
    exploration left it, the target ``U(trange)`` m north of it (the same offset for every point),
    the hit chosen with the reader's posterior mean, scored with the true properties; beside it the
    hit chosen with the true properties (the reference). With ``slide_radius`` (m), slide to target
    too (``"task": "slide"``): a target drawn in that disc around the object (the trial's seed), the
    slide of the 64 whose end, simulated with the estimate, lies nearest, scored by where it leaves
    the object with the true properties; references the true properties and the prior mean."""
    from densephys.envs import sample_target
    from densephys.experiments.novel_task import _Trial
    from densephys.policies.planners import prior_properties

    truth = rec["truth"]
    offset = np.array([0.0, np.random.default_rng(seed).uniform(*trange)])
    groups: dict[tuple, list] = {}
    for point in _downstream_points(rec):
        groups.setdefault(tuple(np.round(point[3], 9)), []).append(point)
    out = []
    for points in groups.values():  # one placement and one cache of searches per pose
        pose = np.asarray(points[0][3], np.float64)
        hit_task.place(truth["shape_id"], pose, truth["mass"], truth["friction"])
        t = _Trial(hit_task, pose[:2] + offset)
        for kind, k, reader, _, est in points:
            out.append({"task": "novel", "exploration": kind, "k": k, "reader": reader, "estimate": est,
                        "error_m": t.error(est["mass"], est["friction"]), "true_error_m": t.error(None, None)})
        if slide_radius is None:
            continue
        target = sample_target(np.random.default_rng(seed), pose[:2], slide_radius, hit_task.cfg.workspace_half)
        slides = _Slides(hit_task, target)
        true_m, prior_m = slides.error(None), slides.error(prior_properties())
        for kind, k, reader, _, est in points:
            out.append({"task": "slide", "exploration": kind, "k": k, "reader": reader, "estimate": est,
                        "error_m": slides.error(est), "true_error_m": true_m, "prior_error_m": prior_m})
    return out


# ---------------------------------------------------------------------- tables
def _curves(trials: list[dict], row: str, seeds: list[int], field: str = "d_err") -> dict[int | str, np.ndarray]:
    """``{reader: [n trials, steps + 1, 2]}`` of a row: ``"ideal"``, or each training seed."""
    kind, reader = ROWS[row]
    if reader == "ideal":
        return {"ideal": np.array([t[kind]["readings"]["ideal"][field] for t in trials], np.float64)}
    pick = (lambda t, s: t["information_learned"][s]) if kind == "information_learned" else (lambda t, s: t[kind])
    return {s: np.array([pick(t, s)["readings"][s][field] for t in trials], np.float64) for s in seeds}


def _row(trials: list[dict], row: str, seeds: list[int]) -> dict:
    """Mean over the objects (the seeds' mean per object for R_p rows), its standard error over the
    objects, the std of the seeds' means; the mean seconds of one choice of its exploration and
    of its reader per step (the ideal observer's prediction, or the decoders' read)."""
    curves = _curves(trials, row, seeds)
    per_trial = np.mean(list(curves.values()), axis=0)  # [n, K, 2]
    n = per_trial.shape[0]
    seed_means = np.array([c.mean(0) for c in curves.values()])
    kind, reader = ROWS[row]
    runs = [e for t in trials for e in (t[kind].values() if kind == "information_learned" else [t[kind]])]
    secs = {part: float(np.mean([x for e in runs for x in e["seconds"][part]] or [np.nan]))
            for part in ("choose", "predict" if reader == "ideal" else "read")}
    median = np.mean(list(_curves(trials, row, seeds, "median").values()), axis=0).mean(0)
    return {"name": row, "label": LABELS[row], "d_err_mean": per_trial.mean(0).tolist(),
            "d_err_se": (per_trial.std(0, ddof=1) / np.sqrt(n)).tolist() if n > 1 else None,
            "d_err_seed_std": seed_means.std(0, ddof=1).tolist() if len(seed_means) > 1 else None,
            "seeds": [s for s in curves if s != "ideal"], "median_mean": median.tolist(),
            "choose_seconds": secs["choose"], "reader_seconds": secs.get("predict", secs.get("read"))}


def paired_gap(trials: list[dict], a: str, b: str, step: int, seeds: list[int]) -> dict:
    """Row ``b``'s D_err minus row ``a``'s at ``step``, per object (the seeds' mean), friction and
    mass: ``{"mean": [2], "se": [2] or None, "n"}`` (positive: ``a`` lower)."""
    da = np.mean(list(_curves(trials, a, seeds).values()), axis=0)[:, step]
    db = np.mean(list(_curves(trials, b, seeds).values()), axis=0)[:, step]
    g = db - da
    n = len(g)
    return {"mean": g.mean(0).tolist(), "se": (g.std(0, ddof=1) / np.sqrt(n)).tolist() if n > 1 else None, "n": n}


def _downstream_rows(trials: list[dict]) -> list[dict]:
    """Mean distance to the target (m) per (task, reader kind, exploration, k), with the
    true-properties (and for slides the prior mean's) reference at the same poses; the R_p rows pool
    the seeds."""
    groups: dict[tuple, dict[str, list]] = {}
    for t in trials:
        for d in t.get("downstream") or []:
            key = (d.get("task", "novel"), "ideal" if d["reader"] == "ideal" else "learned", d["exploration"], d["k"])
            g = groups.setdefault(key, {"error": [], "true": [], "prior": []})
            g["error"].append(d["error_m"])
            g["true"].append(d["true_error_m"])
            if "prior_error_m" in d:
                g["prior"].append(d["prior_error_m"])
    rows = []
    for (task, reader, kind, k), g in groups.items():
        e, n = np.array(g["error"]), len(g["error"])
        rows.append({"task": task, "reader": reader, "exploration": kind, "k": k, "error_m": float(e.mean()),
                     "se_m": float(e.std(ddof=1) / np.sqrt(n)) if n > 1 else None, "n": n,
                     "true_properties_m": float(np.mean(g["true"])),
                     "prior_mean_m": float(np.mean(g["prior"])) if g["prior"] else None})
    return rows


def downstream_gap(trials: list[dict], reader: str, task: str = "novel") -> dict | None:
    """Paired over the trials: the distance to the target after the information-seeking interactions
    minus that after the most random ones, of ``reader`` (``"ideal"`` or ``"learned"``, whose seeds
    are averaged within a trial), in metres: ``{"mean", "se" (None for one trial), "n", "k_information",
    "k_random"}``, or None when the trials hold no such pair."""
    diffs, ks = [], None
    for t in trials:
        got: dict[tuple, list] = {}
        for d in t.get("downstream") or []:
            if d.get("task", "novel") == task and ("ideal" if d["reader"] == "ideal" else "learned") == reader:
                got.setdefault((d["exploration"], d["k"]), []).append(d["error_m"])
        info = [k for k in got if k[0] == "information"]
        rand = sorted(k for k in got if k[0] == "random")
        if info and rand:
            ks = (info[0][1], rand[-1][1])
            diffs.append(np.mean(got[info[0]]) - np.mean(got[rand[-1]]))
    if not diffs:
        return None
    g = np.array(diffs)
    return {"mean": float(g.mean()), "se": float(g.std(ddof=1) / np.sqrt(len(g))) if len(g) > 1 else None,
            "n": len(g), "k_information": ks[0], "k_random": ks[1]}


def tabulate(trials: list[dict], seeds: list[int]) -> dict:
    """Every row (:data:`ROWS`), the paired gaps the targets judge, the downstream rows."""
    steps = len(trials[0]["random"]["poses"]) - 1
    at = min(4, steps)
    return {"trials": len(trials), "steps": steps, "rows": {name: _row(trials, name, seeds) for name in ROWS},
            "paired_at_step": at,
            "learned_gap": paired_gap(trials, "learned_information", "learned_random", at, seeds),
            "learned_reads_information_gap": paired_gap(trials, "learned_reads_information", "learned_random", at, seeds),
            "ideal_gap": paired_gap(trials, "information", "random", at, seeds),
            "downstream": _downstream_rows(trials),
            "downstream_gap": {r: downstream_gap(trials, r) for r in ("ideal", "learned")},
            "left_workspace": {k: int(sum(bool(t[k]["left_workspace"]) for t in trials)) for k in ("random", "information")}}


def _first_step_reaching(curve: np.ndarray, level: np.ndarray) -> list[int | None]:
    return [next((k for k in range(len(curve)) if curve[k, p] <= level[p]), None) for p in range(2)]


def _verdict(g: dict, p: int) -> str:
    if g["se"] is None:
        return f"{g['mean'][p]:+.2f} (spread unknown: one object)"
    m, se = g["mean"][p], g["se"][p]
    word = "below by more than 2 SE" if m > 2 * se else "above by more than 2 SE" if m < -2 * se else "within 2 SE"
    return f"{m:+.2f} ± {se:.2f}, {word}"


def motion_oracle_of(out_dir: Path) -> dict | None:
    """The exact-motion oracle's D_err (friction, mass; the decoding experiment's reference, a probe
    at the last of its steps) from ``<out_dir>/decoding.json``, if it is there."""
    import json

    try:
        rows = json.loads((Path(out_dir) / "decoding.json").read_text())["tables"]["rows"]
        row = next(r for r in rows if r["name"] == "oracle")
        return {"friction": row["friction"]["mean"], "mass": row["mass"]["mean"]}
    except (OSError, ValueError, KeyError, StopIteration, TypeError):
        return None


def _targets(t: dict) -> list[str]:
    rows, steps, at = t["rows"], t["steps"], t["paired_at_step"]
    rnd, inf = np.array(rows["random"]["d_err_mean"]), np.array(rows["information"]["d_err_mean"])
    reach = _first_step_reaching(inf, rnd[-1])
    out = []
    if (o := t.get("motion_oracle")) is not None:
        out.append(f"- the ideal observer with random actions after {steps} interactions ({rnd[-1, 0]:.2f} / "
                   f"{rnd[-1, 1]:.2f}) at or below the exact-motion oracle ({o['friction']:.2f} / {o['mass']:.2f}, "
                   "decoding.json): " + ("**yes**" if rnd[-1, 0] <= o["friction"] and rnd[-1, 1] <= o["mass"] else "**no**"))
    out += [f"- information-seeking (ideal observer) reaches random's D_err after {steps} interactions "
           f"({rnd[-1, 0]:.2f} / {rnd[-1, 1]:.2f}) after 3 or fewer: friction after {reach[0]}, mass after {reach[1]}: "
           + ("**yes**" if all(r is not None and r <= 3 for r in reach) else "**no**")]
    for gap, label in (("learned_gap", "information-seeking with R_p's belief"),
                       ("learned_reads_information_gap", "the ideal observer's information-seeking interactions")):
        g = t[gap]
        out.append(f"- R_p's D_err at step {at} after {label} below random exploration's by more than 2 SE "
                   f"(paired over {g['n']} objects; friction / mass gap {_verdict(g, 0)} / {_verdict(g, 1)}): "
                   + ("**yes**" if g["se"] and all(g["mean"][p] > 2 * g["se"][p] for p in range(2)) else "**no**"))
    secs = {n: rows[n]["choose_seconds"] + rows[n]["reader_seconds"] for n in ("information", "learned_information")}
    out.append("- one information-seeking step <= 5 s (mean, this run): ideal observer "
               f"{secs['information']:.2f} s (choice + the prediction of every hypothesis), R_p's belief "
               f"{secs['learned_information']:.2f} s (read + choice): "
               + ("**yes**" if max(secs.values()) <= 5 else "**no**"))
    down = {(d["reader"], d["exploration"], d["k"]): d for d in t["downstream"] if d.get("task", "novel") == "novel"}
    for reader in ("ideal", "learned"):
        info = next((d for (r, e, _), d in down.items() if r == reader and e == "information"), None)
        rand = sorted((d for (r, e, _), d in down.items() if r == reader and e == "random"), key=lambda d: d["k"])
        if info and rand:
            gap = (t.get("downstream_gap") or {}).get(reader)
            paired = "" if gap is None else (
                f"; paired over {gap['n']} objects {1000 * gap['mean']:+.2f} mm" + (
                    "" if gap["se"] is None else f" ± {1000 * gap['se']:.2f}, "
                    + ("worse by more than 2 SE" if gap["mean"] > 2 * gap["se"] else "within 2 SE"
                       if gap["mean"] > -2 * gap["se"] else "better by more than 2 SE")))
            out.append(f"- novel task, {'ideal observer' if reader == 'ideal' else 'R_p'}: after {info['k']} "
                       f"information-seeking interactions {1000 * info['error_m']:.2f} mm, no worse than after "
                       f"{rand[-1]['k']} random ones ({1000 * rand[-1]['error_m']:.2f} mm{paired}): "
                       + ("**yes**" if info["error_m"] <= rand[-1]["error_m"] else "**no**"))
    return out


def _cell(m, se, k: int) -> str:
    return f"{m[k, 0]:.2f} / {m[k, 1]:.2f}" + (f" (±{se[k, 0]:.2f} / {se[k, 1]:.2f})" if se is not None else "")


def _lines(t: dict) -> list[str]:
    steps = t["steps"]
    lines = ["| exploration, read by | " + " | ".join(f"k={k}" for k in range(steps + 1))
             + " | s per choice | s per read |", "|---|" + "---|" * (steps + 3)]
    for r in t["rows"].values():
        m, se = np.array(r["d_err_mean"]), (np.array(r["d_err_se"]) if r["d_err_se"] else None)
        lines.append(f"| {r['label']} | " + " | ".join(_cell(m, se, k) for k in range(steps + 1))
                     + f" | {r['choose_seconds']:.2f} | {r['reader_seconds']:.2f} |")
    if t["downstream"]:
        lines += ["", "| task | reader | exploration | interactions | distance to target (m) | "
                  "true properties at the same poses (m) | prior mean there (m) |", "|---|---|---|---|---|---|---|"]
        for d in sorted(t["downstream"], key=lambda d: (d.get("task", "novel"), d["reader"],
                                                       d["exploration"] != "information", d["k"])):
            se = f" ± {d['se_m']:.4f}" if d["se_m"] is not None else ""
            prior = "–" if d.get("prior_mean_m") is None else f"{d['prior_mean_m']:.4f}"
            lines.append(f"| {'slide to target' if d.get('task') == 'slide' else 'novel task'} | "
                         f"{'ideal observer' if d['reader'] == 'ideal' else 'R_p decoders'} | {d['exploration']} | "
                         f"{d['k']} | {d['error_m']:.4f}{se} | {d['true_properties_m']:.4f} | {prior} |")
    return lines


def _notes(t: dict, p: dict, trange, radius=None) -> list[str]:
    notes = [f"{t['trials']} objects of novel shapes with grid properties, {t['steps']} interactions each. D_err "
             "(friction / mass, 30 bins; the paper's formula with the posterior as p) after k interactions, mean "
             "(± standard error) over the objects; at k = 0 the ideal observer's uniform prior (R_p's decoders read "
             "the first frame). R_p rows: the mean over the training seeds per object "
             f"(seeds {t['rows']['learned_random']['seeds']}; std of the seeds' means in the JSON). The learned belief "
             "is the product of the friction and mass decoders' class probabilities (two separate 30-way "
             "classifiers: they give no joint). Information-seeking: "
             f"{p['candidates']} candidate interactions x {p['samples']} belief samples per step; the ideal observer "
             f"simulates every {p['stride']}-th bin and interpolates; camera noise one pixel, 3 degrees. Seconds "
             "per step (mean): the choice of the next interaction, and the read (the ideal observer's prediction of "
             "every hypothesis under it, for its update; or the model's step and the decoders).", ""]
    if t["downstream"]:
        notes += [f"Novel task: the cube hit (novel_task's 11 x 11 search) chosen with the reader's posterior mean where "
                  f"that exploration left the object, target {trange[0]:.3f}-{trange[1]:.3f} m north of it (the same "
                  "offset for every point of a trial), scored with the true properties.", ""]
    if radius is not None:
        notes += [f"Slide to target: a target uniform in the disc of {radius:.3f} m around the object (the mean distance "
                  f"of the fastest slide over {SLIDE_RADIUS_TRIALS} episodes, planning's default radius; drawn with the "
                  "trial's seed), the slide of the 64 whose end simulated with the reader's posterior mean lies nearest, "
                  "scored by where it leaves the object with the true properties; the true properties' and the prior "
                  "mean's choices are the references.", ""]
    return notes


def _plot(out_dir: Path, name: str, t: dict) -> Path:
    """D_err per step, friction and mass (mean ± 2 SE over the objects), one line per row."""
    from densephys.training.pictures import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    ks = np.arange(t["steps"] + 1)
    for i, (row, r) in enumerate(t["rows"].items()):
        m = np.array(r["d_err_mean"])
        se = np.array(r["d_err_se"]) if r["d_err_se"] else np.zeros_like(m)
        style = "-" if ROWS[row][1] == "ideal" else "--"
        for p, ax in enumerate(axes):
            ax.errorbar(ks + 0.04 * (i - 2), m[:, p], yerr=2 * se[:, p], ls=style, marker="o", ms=3, capsize=2,
                        color=f"C{i}", label=r["label"])
    for ax, prop in zip(axes, ("friction", "mass")):
        ax.axhline(7.5, ls=":", color="grey", lw=0.8)
        ax.set_title(f"{prop}: D_err of the posterior (mean ± 2 SE over {t['trials']} objects)", fontsize=9)
        ax.set_xlabel("interactions")
        ax.set_ylabel("D_err (bins)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / f"{name}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------- the experiment
def _task_config(run: RunResult):
    from densephys.envs import TaskConfig

    task = OmegaConf.to_container(run.cfg.env.task, resolve=True)
    task.update(shape_split="test")
    return TaskConfig.from_dict(task)


def _run_trials(exp: DictConfig, results: list[RunResult], p: dict, env, hit_task, trange, radius) -> list[dict]:
    """Every trial, from the trial cache or run (the decoders fitted once, only if one is missing)."""
    # trial i depends on seed + i and the other settings, not on the count: more objects extend the cache
    cache = trial_cache(exp, results, "all", {**{k: v for k, v in p.items() if k != "objects"}, "target_range": trange,
                                              "slide_radius": radius})
    learned, t0 = None, time.perf_counter()
    for i in range(int(p["objects"])):
        if i in cache:
            continue
        if learned is None:
            learned = {r.seed: fit_step_decoders(r, int(p["steps"])) for r in results}
        cache.put(i, run_trial(env, p, int(p["seed"]) + i, learned, hit_task, trange, radius))
        log(f"exploration: trial {i + 1}/{p['objects']} ({time.perf_counter() - t0:.0f} s)")
    return [cache[i] for i in range(int(p["objects"]))]


def analyse(exp: DictConfig, results: list[RunResult], out_dir: Path, seeds: list[int]) -> Analysis:
    from densephys.envs import DensePhysEnv
    from densephys.envs.novel_task import CubeHitTask
    from densephys.experiments.novel_task import _first_test_shape, measure_target_range
    from densephys.experiments.planning import measure_radius

    p = _params(exp, str(results[0].cfg.scale.name))
    for r in results:
        if (r.env, r.model) != ("slide_collide", "densephysnet"):
            raise ExperimentError(f"exploration reads slide_collide DensePhysNet runs, got {r.env}/{r.model}")
    t_start = time.perf_counter()
    env = DensePhysEnv(_task_config(results[0]), max_steps=None)
    hit_task = CubeHitTask(task_config=env.config, obs_mode="none") if p["downstream"] else None
    try:
        trange = measure_target_range(hit_task, _first_test_shape(env.config)) if hit_task else None
        # slide to target's disc: the mean distance of the fastest slide (planning's default radius)
        radius = measure_radius(env, trials=SLIDE_RADIUS_TRIALS, seed=int(p["seed"]))["mean"] if hit_task else None
        trials = _run_trials(exp, results, p, env, hit_task, trange, radius)
    finally:
        env.close()
        if hit_task is not None:
            hit_task.close()
    t = tabulate(trials, sorted(r.seed for r in results))
    t.update(settings=p, target_range_m=trange, slide_radius_m=radius, seconds=time.perf_counter() - t_start,
             motion_oracle=motion_oracle_of(out_dir))
    figures = {"exploration": _plot(out_dir, exp.name, t)}
    return Analysis(t, _targets(t), _lines(t), _notes(t, p, trange, radius), figures)


register_experiment("exploration", analyse)
