"""Diagnose a trained run's memory: ``python -m densephys.diagnose run=<run folder> [split=test]
[sequences=200] [batch_size=50] [threads=2] [accumulation=false] [fit_sequences=500]``.

Prints, and writes to ``<run folder>/diagnostics.json``, the three measurements of
:mod:`densephys.analysis.diagnostics` on the first ``sequences`` sequences of the run's ``split``
(``test``: novel shapes, the split the probe scores): the aggregator's gate on object and
background cells per step, the change of the last step's flow when another sequence's memory is
swapped in, and the validation loss split into the objects' interior, a 2-px ring and the
background, also with each object's mean flow made exact; for the supervised bound
(``model.property_head_weight > 0``) also its head's cross-entropy and D_err per step. With
``accumulation=true`` (an evidence memory only; ~1 min per 100 sequences at one thread) also
:func:`densephys.analysis.accumulation.evidence_accumulation`: the memory's update re-run on its own
evidence with the observed motion, uniform weights and object-pooled evidence, each line's ridge
bin error per step, fit on the first ``fit_sequences`` train-split sequences.
"""

from __future__ import annotations

import dataclasses
import sys

__all__ = ["DiagnoseConfig", "main"]


@dataclasses.dataclass
class DiagnoseConfig:
    run: str = "???"
    split: str = "test"
    sequences: int = 200
    batch_size: int = 50
    threads: int = 2
    accumulation: bool = False
    fit_sequences: int = 500


def parse(args: list[str]) -> DiagnoseConfig:
    """``key=value`` arguments -> a validated :class:`DiagnoseConfig` (a bad key or value raises
    ``ValueError`` naming it)."""
    from densephys.overrides import parse_options

    out = parse_options(DiagnoseConfig, args)
    if out.split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {out.split!r}")
    for name in ("sequences", "batch_size", "threads", "fit_sequences"):
        least = 1 + (name in ("sequences", "fit_sequences"))
        if getattr(out, name) < least:
            raise ValueError(f"{name} must be >= {least}, got {getattr(out, name)!r}")
    return out


def _print_property_head(head: dict) -> None:
    print(f"supervised head (labels in training), per step; uniform prior: CE {head['prior_ce']:.3f}, D_err ~10:")
    for name in ("friction", "mass"):
        print(f"  {name:8s} CE    " + " ".join(f"{v:.3f}" for v in head[f"{name}_ce"]))
        print(f"  {name:8s} D_err " + " ".join(f"{v:.2f}" for v in head[f"{name}_d_err"]))


def _print_results(res: dict, steps: int) -> None:
    """The diagnostics of ``res`` (as written to ``diagnostics.json``), one line per measurement."""
    gate, swap, split = res["gate"], res["memory_swap"], res["loss_split"]
    print(f"{res['run']}: {res['sequences']} {res['split']}-split sequences of {steps} steps")
    print("gate (1 = overwrite with this frame, 0 = keep the memory), per step:")
    for region in ("object", "background"):
        print(f"  {region:10s} " + " ".join(f"{g:.3f}" for g in gate[region]))
    if "evidence_share" in res:
        print("evidence memory: this step's share of the memory after it (c_t / W_t), per step:")
        for region in ("object", "background", "plain_mean"):
            print(f"  {region:10s} " + " ".join(f"{g:.3f}" for g in res["evidence_share"][region]))
        for line, what in (("confidence", "mean confidence c_t"),
                           ("weight_kept", "weight found over the earlier steps' summed confidence (1 = all followed)")):
            print(f"  {what}, per step:")
            for region in ("object", "background"):
                print(f"    {region:10s} " + " ".join(f"{g:.3f}" for g in res["evidence_share"][line][region]))
    print(f"memory swap at the last step: the flow moves {swap['swap_change']:.3f} px on object pixels "
          f"({100 * swap['ratio']:.0f}% of the model's EPE {swap['own_epe']:.3f} px; EPE with the swapped memory "
          f"{swap['swap_epe']:.3f}; zero flow {swap['zero_flow_epe']:.3f})")
    print(f"squared flow error (MSE {split['mse']:.4f}): "
          + ", ".join(f"{r} {100 * split['share'][r]:.0f}% ({100 * split['pixels'][r]:.1f}% of pixels, "
                      f"MSE {split['mse_by_region'][r]:.3f})" for r in ("interior", "ring", "background")))
    print(f"with each object's mean flow made exact: MSE {split['mse_mean_replaced']:.4f} "
          f"({100 * split['translation_share']:.0f}% of the loss is the objects' mean motion)")
    if "property_head" in res:
        _print_property_head(res["property_head"])
    if "accumulation" in res:
        _print_accumulation(res["accumulation"])


def _print_accumulation(acc: dict) -> None:
    print(f"the memory's update re-run on its own evidence (reproduces R_p to {acc['reproduced']:.1e}); "
          "object 0's object-mean ridge bin error per step:")
    for name in ("friction", "mass"):
        for line in acc["lines"]:
            print(f"  {name:8s} {line:16s} " + " ".join(f"{v:.2f}" for v in acc[name][line]))


def _cannot_accumulate(model) -> str | None:
    """Why ``accumulation=true`` cannot re-run this model's memory, or None."""
    from densephys.analysis.accumulation import check_evidence_memory

    try:
        check_evidence_memory(model)
    except ValueError as e:
        return str(e)
    return None


def main(argv: list[str] | None = None) -> int:
    from pathlib import Path

    from densephys.overrides import check_overrides

    args = list(sys.argv[1:] if argv is None else argv)
    if (code := check_overrides(args, __doc__)) is not None:
        return code
    try:
        dcfg = parse(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import torch
    from omegaconf import OmegaConf

    from densephys.analysis.diagnostics import (evidence_share_by_region, gate_by_region, loss_split, memory_swap,
                                                property_head_by_step)
    from densephys.data.sequences import load_sequences
    from densephys.data.splits import dataset_path
    from densephys.io import write_json
    from densephys.training.folders import load_checkpoint, load_trained_model

    folder = Path(dcfg.run)
    try:
        model = load_trained_model(folder)
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not hasattr(model, "aggregator"):
        print(f"error: run={folder}: model {type(model).__name__} has no memory gate to diagnose (DensePhysNet only)",
              file=sys.stderr)
        return 2
    if dcfg.accumulation and (why := _cannot_accumulate(model)):
        print(f"error: accumulation=true, run={folder}: {why}", file=sys.stderr)
        return 2
    torch.set_num_threads(dcfg.threads)
    cfg = OmegaConf.create(load_checkpoint(folder / "checkpoint.pt")["config"])
    data = load_sequences(dataset_path(cfg, dcfg.split), dcfg.sequences)
    gate = gate_by_region(model, data, dcfg.batch_size)
    swap = memory_swap(model, data, dcfg.batch_size)
    split = loss_split(model, data, dcfg.batch_size)
    res = {"run": str(folder), "split": dcfg.split, "sequences": len(data), "gate": gate, "memory_swap": swap,
           "loss_split": split}
    if getattr(model, "property_head", None) is not None:
        res["property_head"] = property_head_by_step(model, data, dcfg.batch_size)
    if model.config.memory == "evidence":
        res["evidence_share"] = evidence_share_by_region(model, data, dcfg.batch_size)
    if dcfg.accumulation:
        from densephys.analysis.accumulation import evidence_accumulation

        fit = load_sequences(dataset_path(cfg, "train"), dcfg.fit_sequences)
        res["accumulation"] = evidence_accumulation(model, fit, data, dcfg.batch_size)
    write_json(folder / "diagnostics.json", res)
    _print_results(res, data.steps)
    print(f"written: {folder / 'diagnostics.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
