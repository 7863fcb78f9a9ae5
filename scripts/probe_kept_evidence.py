"""Probe a trained evidence-memory run's R_p beside its own evidence kept by another rule (issue 33).

    .venv/bin/python scripts/probe_kept_evidence.py RUN_FOLDER [--line observed_uniform] [--threads 1]

The run's own final probe protocol (its ``probe`` config: decoders fit on the train split, scored
on the test split, bounding-box features) on :class:`densephys.analysis.accumulation.KeptEvidence`:
the probe's ``R_p`` row is the kept evidence (``--line``: ``uniform``, ``observed``,
``observed_uniform`` or ``observed_pooled``, the re-run lines of ``diagnose accumulation=true``), its
``R_v`` row the model's own R_p on the same fit. Read-only: nothing is trained; the kept maps never
reach the model's prediction. Prints D_err and the ridge read-out at the last step and per step,
and writes ``<run>/kept_evidence_<line>.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--line", default="observed_uniform")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    import torch

    from densephys.analysis.accumulation import KeptEvidence
    from densephys.analysis.probes import probe_properties
    from densephys.config import probe_config_from, train_config_from
    from densephys.data.sequences import load_sequences
    from densephys.data.splits import dataset_path
    from densephys.io import write_json
    from densephys.training.folders import CHECKPOINT, load_checkpoint, load_trained_model
    from densephys.training.pipeline import run_probe
    from densephys.training.validation import extract_representations
    from omegaconf import OmegaConf

    torch.set_num_threads(args.threads)
    folder = Path(args.run)
    model = KeptEvidence(load_trained_model(folder), args.line)
    cfg = load_checkpoint(folder / CHECKPOINT)["config"]
    pcfg = dataclasses.replace(probe_config_from(cfg["probe"]), per_step_reps=("R_p", "R_v"))
    tcfg = dataclasses.replace(train_config_from(cfg["train"]), progress=False)
    conf = OmegaConf.create(cfg)
    train_data, test_data = load_sequences(dataset_path(conf, "train")), load_sequences(dataset_path(conf, "test"))
    final = extract_representations(model, test_data, batch_size=tcfg.eval_batch_size, pool=pcfg.pool)
    probe = run_probe(model, pcfg, tcfg, train_data, final, extract_representations, probe_properties)
    last = probe["last_step"]
    for rep, name in (("R_v", "R_p (the model's own)"), ("R_p", f"kept evidence ({args.line})")):
        f, m = last[rep]["friction"], last[rep]["mass"]
        print(f"{name:34s} D_err {f['d_err']:.2f} / {m['d_err']:.2f}, ridge {f['ridge_abs_bin_error']:.2f} / "
              f"{m['ridge_abs_bin_error']:.2f}, steps averaged ridge {f['ridge_steps_mean_abs_bin_error']:.2f} / "
              f"{m['ridge_steps_mean_abs_bin_error']:.2f}")
        if rep in probe.get("per_step_ridge", {}):
            for prop in ("friction", "mass"):
                print(f"  ridge per step, {prop:8s} " + " ".join(f"{v:.2f}" for v in probe["per_step_ridge"][rep][prop]))
    out = folder / f"kept_evidence_{args.line}.json"
    write_json(out, {"run": str(folder), "line": args.line, "probe": probe, "val": final["flow"]})
    print(f"written: {out} ({probe['protocol']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
