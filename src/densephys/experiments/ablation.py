"""Action ablation (paper Table 2): DensePhysNet trained and probed per interaction set."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from densephys.experiments import Analysis, RunResult, register_experiment
from densephys.experiments.decoding import ORACLE_NOTE, RIDGE_NOTE
from densephys.experiments.measures import motion_oracle
from densephys.experiments.tables import PROPS, d_err_of, d_err_table, mean_std, ridge_of, separation


def _ablation_tables(exp: DictConfig, results: list[RunResult]) -> dict:
    by_env: dict[str, list[RunResult]] = {}
    for r in results:
        by_env.setdefault(r.env, []).append(r)
    paper = OmegaConf.to_container(exp.paper, resolve=True)
    labels = {"slow_push": "slow push", "slide": "sliding", "collide": "collision",
              "slow_push_collide": "slow push + collision", "slide_collide": "sliding + collision"}
    rows = []
    for env, rs in by_env.items():
        pp = paper.get(env, [None, None])
        rows.append({"name": env, "label": labels.get(env, env),
                     **{p: mean_std([d_err_of(r.metrics, "R_p", p) for r in rs]) for p in PROPS},
                     "ridge": {p: mean_std([ridge_of(r.metrics, "R_p", p) for r in rs]) for p in PROPS},
                     "paper": {"friction": pp[0], "mass": pp[1]}, "oracle": motion_oracle(rs[0])})
    return {"rows": rows, "labels": labels}


COLLIDING = ("collide", "slow_push_collide", "slide_collide")  # the interaction sets with a collision


def _ablation_targets(t: dict) -> list[str]:
    """The paper's three claims (issue 11): sliding + collision best for both properties; sliding
    better than slow push for friction; mass read only with collisions (every set with a collision
    below every set without one in mass D_err). Each gap is judged by :func:`separation`."""
    rows = {r["name"]: r for r in t["rows"]}
    label = lambda n: t["labels"].get(n, n)  # noqa: E731
    out = []
    if "slide" in rows and "slow_push" in rows:
        s, sp = rows["slide"]["friction"], rows["slow_push"]["friction"]
        out.append(f"- sliding ({s['mean']:.2f}) better than slow push ({sp['mean']:.2f}) for friction: "
                   + ("**yes**" if s["mean"] < sp["mean"] else "**no**") + "; " + separation(s, sp))
    with_c = [n for n in rows if n in COLLIDING and rows[n]["mass"]["mean"] is not None]
    without = [n for n in rows if n not in COLLIDING and rows[n]["mass"]["mean"] is not None]
    if with_c and without:
        worst = max(with_c, key=lambda n: rows[n]["mass"]["mean"])
        best_without = min(without, key=lambda n: rows[n]["mass"]["mean"])
        a, b = rows[worst]["mass"], rows[best_without]["mass"]
        out.append(f"- mass read only with collisions (every set with a collision below every set without; "
                   f"worst with: {label(worst)} {a['mean']:.2f}, best without: {label(best_without)} {b['mean']:.2f}): "
                   + ("**yes**" if a["mean"] < b["mean"] else "**no**") + "; " + separation(a, b))
    best = rows.get("slide_collide")
    if not best:
        return out
    if len(rows) < 2:
        return out + ["- sliding + collision best: **not tested** (no other interaction set has a finished run)"]
    for p in PROPS:
        better = [n for n, r in rows.items() if n != "slide_collide" and r[p]["mean"] is not None
                  and r[p]["mean"] <= best[p]["mean"]]
        out.append(f"- sliding + collision best for {p} ({best[p]['mean']:.2f}): "
                   + ("**yes**" if not better else f"**no** ({', '.join(better)} as low or lower)"))
        for n, r in rows.items():
            if n != "slide_collide" and r[p]["mean"] is not None:
                out.append(f"  - vs {label(n)} ({r[p]['mean']:.2f}): " + separation(best[p], r[p]))
    return out


def analyse(exp: DictConfig, results: list[RunResult], out_dir: Path, seeds: list[int]) -> Analysis:
    tables = _ablation_tables(exp, results)
    return Analysis(tables, _ablation_targets(tables), d_err_table(tables, "interactions", len(seeds)),
                    list(ORACLE_NOTE) + list(RIDGE_NOTE))


register_experiment("ablation", analyse)
