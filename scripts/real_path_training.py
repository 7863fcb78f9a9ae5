"""The real-data path's training rows (issue 37): DensePhysNet trained on flow estimated from the
depth images against the same network trained on the simulator's exact flow, per seed, and any
trained run scored on imported (noisy) sequences. Reads run records or run folders and the JSON
files of ``python -m densephys.sim2real score=...``; writes ``<out>.md`` and ``<out>.json``.

    .venv/bin/python scripts/real_path_training.py \\
        --exact results/cpu/runs/slide_collide-cpu/densephysnet-e7-s{0,1,2}.json \\
        --estimated results/cpu/runs/slide_collide-cpu/densephysnet-estflow-e7-s{0,1,2}.json \\
        --scores results/cpu/real_path_scores/*.json --out results/cpu/real_path_training

``--exact`` and ``--estimated`` pair by position (the same seed). A run's R_p D_err is its own final
probe (fit and scored on its own dataset's splits: the exact or the imported one, with the same
sequences and labels); its EPE is against its own dataset's flow target.

``--materials-exact`` and ``--materials-estimated`` (run records of env ``materials`` runs holding the
materials experiment's numbers: ``scripts/materials_accuracy.py <run folder>`` writes them) add the
material classification rows: the linear SVM's accuracy on R_p (and R_v) pixel features, the
paired gap in points and issue 37's target, R_p accuracy within 10 points (give them beside
``--exact`` / ``--estimated`` / ``--scores``: one ``--out`` holds every table):

    .venv/bin/python scripts/real_path_training.py \\
        --materials-exact results/cpu/runs/materials-cpu/densephysnet-e14-s{0,1,2}.json \\
        --materials-estimated results/cpu/runs/materials-cpu/densephysnet-estflow-e14-s{0,1,2}.json \\
        --out /tmp/materials_estflow

``--materials-scores`` (the JSON files of ``scripts/materials_accuracy.py <run folder> --data-dir DIR --out
FILE``: materials runs scored on other datasets, e.g. imported noisy sequences) adds their accuracies, each
beside the run's own-data accuracy where ``--materials-exact`` / ``--materials-estimated`` hold that run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

PROPS = ("friction", "mass")


def _metrics(path: Path) -> dict:
    """A run record's or a run folder's final metrics."""
    if path.suffix == ".json":
        return json.loads(path.read_text())["metrics"]
    return json.loads((path / "metrics.json").read_text())


def _probe(probe: dict, rep: str = "R_p") -> dict[str, float]:
    row = probe["last_step"][rep]
    return {f"{p}_{k}": float(row[p][field]) for p in PROPS
            for k, field in (("d_err", "d_err"), ("ridge", "ridge_abs_bin_error"))}


def _row(m: dict) -> dict:
    return {"run": m["run_name"], "seed": int(m["config"]["train"]["seed"]), "epe": float(m["val"]["epe"]),
            "zero_flow_epe": float(m["val"]["zero_flow_epe"]), **_probe(m["probe"])}


def _mean_sd(rows: list[dict], key: str) -> tuple[float, float]:
    v = np.array([r[key] for r in rows], np.float64)
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def _paired(exact: list[dict], estimated: list[dict], keys: list[str], flag: str = "") -> dict:
    """Per-seed rows, means ± std and the paired gap (estimated - exact) ± SE of ``keys``."""
    if len(exact) != len(estimated):
        raise SystemExit(f"--{flag}exact has {len(exact)} runs and --{flag}estimated {len(estimated)}: "
                         "they pair by seed")
    for a, b in zip(exact, estimated):
        if a["seed"] != b["seed"]:
            raise SystemExit(f"runs pair by seed: {a['run']} (seed {a['seed']}) against {b['run']} (seed {b['seed']})")
    gap = {}
    for k in keys:
        d = np.array([b[k] - a[k] for a, b in zip(exact, estimated)], np.float64)
        gap[k] = {"mean": float(d.mean()), "se": float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else None}
    return {"exact": exact, "estimated": estimated, "gap": gap,
            "mean": {name: {k: _mean_sd(rows, k) for k in keys} for name, rows in (("exact", exact), ("estimated", estimated))}}


def compare(exact: list[dict], estimated: list[dict]) -> dict:
    """Per-seed rows, means ± std, and the paired gap (estimated - exact) ± SE with the target."""
    c = _paired(exact, estimated, ["epe"] + [f"{p}_{k}" for p in PROPS for k in ("d_err", "ridge")])
    return dict(c, target_within_1_bin={p: abs(c["gap"][f"{p}_d_err"]["mean"]) <= 1.0 for p in PROPS})


MATERIAL_KEYS = ("R_p", "R_p_all", "R_v")
MATERIAL_TARGET_POINTS = 10.0
"""Issue 37: R_p's material accuracy on estimated flow within 10 points of that on exact flow."""


def _material_row(path: Path) -> dict:
    """A materials run record's SVM accuracies (kept by the materials experiment or
    ``scripts/materials_accuracy.py``), in points."""
    if path.is_dir() or path.suffix != ".json":
        raise SystemExit(f"{path}: give the run's record (results/<scale>/runs/<run_name>.json), which "
                         f"`scripts/materials_accuracy.py <run folder>` writes and names")
    rec = json.loads(path.read_text())
    m = rec["metrics"]
    got = (m.get("products") or {}).get("materials")
    if got is None:
        raise SystemExit(f"{path}: no materials numbers in this run record; run "
                         f"`.venv/bin/python scripts/materials_accuracy.py {rec.get('folder', '<run folder>')}`")
    n = got["value"]["numbers"]
    row = {"run": m["run_name"], "seed": int(m["config"]["train"]["seed"]), "data_dir": m["config"]["data_dir"],
           "settings": got["key"]["settings"], "epe": float(m["val"]["epe"]), "majority": 100 * float(n["majority"]),
           "R_p": 100 * float(n["R_p"]["accuracy"]), "R_p_all": 100 * float(n["R_p"]["accuracy_all_pixels"]),
           "sequences": n["sequences"], "pixels": {k: int(n["R_p"][k]) for k in
                                                   ("train_pixels", "test_pixels", "all_test_pixels")}}
    if "R_v" in n:
        row["R_v"] = 100 * float(n["R_v"]["accuracy"])
    return row


def compare_materials(exact: list[dict], estimated: list[dict]) -> dict:
    """:func:`compare` for material accuracy (points): the paired gap and the 10-point target."""
    for r in exact + estimated:
        if r["settings"] != exact[0]["settings"]:
            raise SystemExit(f"materials numbers of other settings: {r['run']} has {r['settings']}, "
                             f"{exact[0]['run']} {exact[0]['settings']}; score both with the same ones")
    for a, b in zip(exact, estimated):
        if a["data_dir"] == b["data_dir"]:
            raise SystemExit(f"{a['run']} and {b['run']} were both trained on data_dir={a['data_dir']}: "
                             "the estimated-flow run reads the imported datasets (data_dir=data/estimated)")
    keys = ["epe"] + [k for k in MATERIAL_KEYS if all(k in r for r in exact + estimated)]
    c = _paired(exact, estimated, keys, flag="materials-")
    return dict(c, settings=exact[0]["settings"],
                # rounded: 100 * (0.57 - 0.67) is 10.000000000000009, and a 10-point gap is within 10 points
                target_within_10_points=round(abs(c["gap"]["R_p"]["mean"]), 6) <= MATERIAL_TARGET_POINTS)


def _score_row(path: Path) -> dict:
    s = json.loads(path.read_text())
    return {"file": str(path), "run": s["run"], "train": s["train"], "test": s["test"], "epe": float(s["val"]["epe"]),
            "zero_flow_epe": float(s["val"]["zero_flow_epe"]), **_probe(s["probe"])}


def _material_score_rows(path: Path) -> list[dict]:
    """The rows of one ``scripts/materials_accuracy.py --data-dir ... --out`` file, in points."""
    got = json.loads(path.read_text())
    if not isinstance(got, list) or not all(isinstance(r, dict) and "numbers" in r for r in got):
        raise SystemExit(f"{path}: expected the list that `scripts/materials_accuracy.py <run folder> --data-dir DIR "
                         "--out FILE` writes")
    rows = []
    for r in got:
        n = r["numbers"]
        row = {"file": str(path), "folder": r["folder"], "data_dir": r["data_dir"], "majority": 100 * float(n["majority"]),
               "R_p": 100 * float(n["R_p"]["accuracy"]), "R_p_all": 100 * float(n["R_p"]["accuracy_all_pixels"])}
        if "R_v" in n:
            row["R_v"] = 100 * float(n["R_v"]["accuracy"])
        rows.append(row)
    return rows


def _material_score_lines(ms: list[dict], mc: dict | None) -> list[str]:
    """The table of materials runs scored on other datasets, beside each run's own-data R_p accuracy."""
    own = {r["run"]: r for name in ("exact", "estimated") for r in (mc or {}).get(name, [])}

    def own_of(folder: str) -> dict | None:
        f = folder.rstrip("/")
        return next((r for run, r in own.items() if f == run or f.endswith("/" + run)), None)

    out = ["Materials runs scored on other datasets (`scripts/materials_accuracy.py <run> --data-dir DIR --out FILE`): "
           "the SVM fit on that data's train split, scored on its test split; the run's own-data accuracy beside it.", "",
           "| run | scored on (data_dir) | R_p accuracy | R_p (all test pixels) | R_v accuracy | R_p on its own data | gap (points) |",
           "|---|---|---|---|---|---|---|"]
    for r in ms:
        o = own_of(r["folder"])
        rv = f"{r['R_v']:.1f}%" if "R_v" in r else "-"
        out.append(f"| `{r['folder']}` | `{r['data_dir']}` | {r['R_p']:.1f}% | {r['R_p_all']:.1f}% | {rv} | "
                   + (f"{o['R_p']:.1f}% | {r['R_p'] - o['R_p']:+.1f} |" if o else "- | - |"))
    exact = {r["run"] for r in (mc or {}).get("exact", [])}
    gaps = [r["R_p"] - o["R_p"] for r in ms if (o := own_of(r["folder"])) and o["run"] in exact]
    if gaps:
        se = f" ± {np.std(gaps, ddof=1) / np.sqrt(len(gaps)):.1f}" if len(gaps) > 1 else ""
        out += ["", f"Mean gap of the exact-flow runs (pre-trained on clean simulation), other data - own data "
                f"(R_p, {len(gaps)} run(s), ± SE): {np.mean(gaps):+.1f}{se} points."]
    return out + [""]


def _material_lines(mc: dict) -> list[str]:
    first, n = mc["exact"][0], len(mc["exact"])
    px, seqs = first["pixels"], first["sequences"]
    has_rv = "R_v" in mc["gap"]
    out = [f"Material classification (env materials, plastic / wood / metal): DensePhysNet trained on exact and on "
           f"estimated flow, {n} seed(s). Linear SVM accuracy on pixel features at the last step, as the materials "
           f"experiment scores its runs: fit on {px['train_pixels']} pixels of {seqs['train']} train sequences, "
           f"scored on {px['test_pixels']} pixels (and on all {px['all_test_pixels']} silhouette pixels) of "
           f"{seqs['test']} test sequences of the run's own dataset (exact, or imported with estimated flow; "
           f"experiment settings {mc['settings']}).", "",
           "| flow in training | seed | val EPE (px) | R_p accuracy | R_p (all test pixels) |"
           + (" R_v accuracy |" if has_rv else ""), "|---|---|---|---|---|" + ("---|" if has_rv else "")]
    for name in ("exact", "estimated"):
        for r in mc[name]:
            out.append(f"| {name} | {r['seed']} | {r['epe']:.2f} | {r['R_p']:.1f}% | {r['R_p_all']:.1f}% |"
                       + (f" {r['R_v']:.1f}% |" if has_rv else ""))
        m = mc["mean"][name]
        out.append(f"| {name}, mean ± std | | {m['epe'][0]:.2f} ± {m['epe'][1]:.2f} | {m['R_p'][0]:.1f} ± "
                   f"{m['R_p'][1]:.1f}% | {m['R_p_all'][0]:.1f} ± {m['R_p_all'][1]:.1f}% |"
                   + (f" {m['R_v'][0]:.1f} ± {m['R_v'][1]:.1f}% |" if has_rv else ""))
    g = mc["gap"]
    se = lambda k: "" if g[k]["se"] is None else f" ± {g[k]['se']:.1f}"  # noqa: E731
    maj = mc["exact"][0]["majority"]
    out += ["", f"Paired gap, estimated - exact (mean ± SE over seeds, points): R_p {g['R_p']['mean']:+.1f}{se('R_p')}, "
            f"R_p on all test pixels {g['R_p_all']['mean']:+.1f}{se('R_p_all')}"
            + (f", R_v {g['R_v']['mean']:+.1f}{se('R_v')}" if has_rv else "")
            + f". Majority class of the test sequences: {maj:.1f}%.", "",
            f"Target (R_p accuracy within {MATERIAL_TARGET_POINTS:g} points; {n} seed(s)): "
            + ("met" if mc["target_within_10_points"] else "missed") + ".", ""]
    return out


def _lines(c: dict | None, scores: list[dict], argv: str, mc: dict | None = None) -> list[str]:
    out = ["# The real-data path: training on estimated flow, and scoring on imported noisy sequences", "",
           f"`.venv/bin/python scripts/real_path_training.py {argv}`", ""]
    if c is not None:
        n = len(c["exact"])
        out += [f"DensePhysNet (cpu default) trained on the simulator's exact flow and on the flow estimated from the "
                f"exported depth (rigid per-object fit, `data/estimated`), {n} seed(s). R_p D_err friction / mass "
                "(the run's own final probe), ridge read-out, validation EPE against the run's own flow target.", "",
                "| flow in training | seed | val EPE (px) | R_p D_err | R_p ridge |", "|---|---|---|---|---|"]
        for name in ("exact", "estimated"):
            for r in c[name]:
                out.append(f"| {name} | {r['seed']} | {r['epe']:.2f} | {r['friction_d_err']:.2f} / {r['mass_d_err']:.2f} | "
                           f"{r['friction_ridge']:.2f} / {r['mass_ridge']:.2f} |")
            m = c["mean"][name]
            out.append(f"| {name}, mean ± std | | {m['epe'][0]:.2f} ± {m['epe'][1]:.2f} | "
                       f"{m['friction_d_err'][0]:.2f} ± {m['friction_d_err'][1]:.2f} / {m['mass_d_err'][0]:.2f} ± "
                       f"{m['mass_d_err'][1]:.2f} | {m['friction_ridge'][0]:.2f} / {m['mass_ridge'][0]:.2f} |")
        g = c["gap"]
        se = lambda k: "" if g[k]["se"] is None else f" ± {g[k]['se']:.2f}"  # noqa: E731
        out += ["", f"Paired gap, estimated - exact (mean ± SE over seeds): R_p D_err friction "
                f"{g['friction_d_err']['mean']:+.2f}{se('friction_d_err')}, mass {g['mass_d_err']['mean']:+.2f}"
                f"{se('mass_d_err')}; ridge {g['friction_ridge']['mean']:+.2f} / {g['mass_ridge']['mean']:+.2f}.", "",
                f"Target (R_p D_err within 1 bin; {n} seed(s)): " + ", ".join(
                    f"{p} {'met' if c['target_within_1_bin'][p] else 'missed'}" for p in PROPS) + ".", ""]
    if mc is not None:
        out += _material_lines(mc)
    if scores:
        out += ["Trained runs scored on other datasets (`python -m densephys.sim2real score=<run> train=... test=...`): "
                "the probe fit on `train`, scored and the flow error measured on `test` (against that dataset's flow).", "",
                "| run | scored on (test) | EPE (px) | zero flow | R_p D_err | R_p ridge |", "|---|---|---|---|---|---|"]
        for s in scores:
            out.append(f"| `{s['run']}` | `{s['test']}` | {s['epe']:.2f} | {s['zero_flow_epe']:.2f} | "
                       f"{s['friction_d_err']:.2f} / {s['mass_d_err']:.2f} | {s['friction_ridge']:.2f} / {s['mass_ridge']:.2f} |")
        out.append("")
    return out


def main(argv: list[str] | None = None) -> int:
    import sys

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--exact", nargs="*", type=Path, default=[])
    ap.add_argument("--estimated", nargs="*", type=Path, default=[])
    ap.add_argument("--scores", nargs="*", type=Path, default=[])
    ap.add_argument("--materials-exact", nargs="*", type=Path, default=[])
    ap.add_argument("--materials-estimated", nargs="*", type=Path, default=[])
    ap.add_argument("--materials-scores", nargs="*", type=Path, default=[])
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    for p in a.exact + a.estimated + a.scores + a.materials_exact + a.materials_estimated + a.materials_scores:
        if not p.exists():
            ap.error(f"{p}: no such run record, run folder or score file")
    c = compare([_row(_metrics(p)) for p in a.exact], [_row(_metrics(p)) for p in a.estimated]) if a.exact else None
    mc = (compare_materials([_material_row(p) for p in a.materials_exact],
                            [_material_row(p) for p in a.materials_estimated])
          if a.materials_exact or a.materials_estimated else None)
    scores = [_score_row(p) for p in a.scores]
    ms = [r for p in a.materials_scores for r in _material_score_rows(p)]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.with_suffix(".json").write_text(json.dumps({"comparison": c, "materials": mc, "scores": scores,
                                                      "materials_scores": ms}, indent=1))
    shown = " ".join(sys.argv[1:]) if argv is None else " ".join(argv)
    lines = _lines(c, scores, shown, mc) + (_material_score_lines(ms, mc) if ms else [])
    a.out.with_suffix(".md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
