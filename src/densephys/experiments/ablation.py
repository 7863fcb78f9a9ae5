"""Action ablation (paper Table 2): DensePhysNet trained and probed per interaction set."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from densephys.experiments import Analysis, register_experiment
from densephys.experiments.decoding import ORACLE_NOTE, RIDGE_NOTE
from densephys.experiments.suite import (
    PROPS, RunResult, d_err_of, d_err_table, mean_std, motion_oracle, ridge_of, separation,
)


def _ablation_tables(exp: DictConfig, results: list[RunResult]) -> dict:
    by_env: dict[str, list[RunResult]] = {}
    for r in results:
        by_env.setdefault(r.env, []).append(r)
    paper = OmegaConf.to_container(exp.paper, resolve=True) if exp.get("paper") else {}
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


def _ablation_targets(t: dict) -> list[str]:
    rows = {r["name"]: r for r in t["rows"]}
    best = rows.get("slide_collide")
    if not best:
        return []
    if len(rows) < 2:
        return ["- sliding + collision best: **not tested** (no other interaction set has a finished run)"]
    out = []
    for p in PROPS:
        better = [n for n, r in rows.items() if n != "slide_collide" and r[p]["mean"] is not None
                  and r[p]["mean"] <= best[p]["mean"]]
        out.append(f"- sliding + collision best for {p} ({best[p]['mean']:.2f}): "
                   + ("**yes**" if not better else f"**no** ({', '.join(better)} as low or lower)"))
        for n, r in rows.items():
            if n != "slide_collide" and r[p]["mean"] is not None:
                out.append(f"  - vs {t['labels'].get(n, n)} ({r[p]['mean']:.2f}): " + separation(best[p], r[p]))
    return out


def analyse(exp: DictConfig, results: list[RunResult], out_dir: Path, seeds: list[int]) -> Analysis:
    tables = _ablation_tables(exp, results)
    return Analysis(tables, _ablation_targets(tables), d_err_table(tables, "interactions", len(seeds)),
                    list(ORACLE_NOTE) + list(RIDGE_NOTE))


register_experiment("ablation", analyse)
