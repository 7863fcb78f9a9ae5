"""Measurements several experiments make of their runs: the exact-motion oracle of a run's data,
the last-step representation maps of a model, the depth silhouettes of the objects.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from densephys import keys
from densephys.experiments import RunResult, log
from densephys.experiments.tables import PROPS

__all__ = ["ORACLE_PRODUCT", "motion_oracle", "last_step_maps", "depth_silhouettes"]

ORACLE_PRODUCT = {"experiment": "motion_oracle", "settings": {"version": 1}}  # bump when the oracle changes


def motion_oracle(res: RunResult) -> dict[str, float]:
    """D_err of the run's own probe (30-way linear, same train sequences, same C) on the *exact*
    centroid motions of its datasets (:mod:`densephys.oracle`): what a linear read-out of the
    motions gets from this data, a reference for the learned representations.

    It depends on the run's config alone (its datasets and probe settings), so it is kept in the
    run's metrics, hence in its run record (product ``motion_oracle``): a run taken from its record
    needs no datasets for it."""
    from densephys.analysis.motion import oracle_probe
    from densephys.data import load_dataset
    from densephys.data.splits import collect_splits, dataset_path

    got = (res.metrics.get("products") or {}).get(ORACLE_PRODUCT["experiment"])
    if got is not None and got.get("key") == ORACLE_PRODUCT:
        return dict(got["value"])
    t0 = time.perf_counter()
    if not (dataset_path(res.cfg, "train").exists() and dataset_path(res.cfg, "test").exists()):
        log(f"exact-motion oracle {res.env}: collecting its datasets first (the run came from its record)")
        collect_splits(res.cfg, progress=bool(res.cfg.train.progress))
    n = res.cfg.probe.train_sequences
    out = oracle_probe(load_dataset(dataset_path(res.cfg, "train")), load_dataset(dataset_path(res.cfg, "test")),
                       num_train=None if n is None else int(n), C=float(res.cfg.probe.C))
    d = {p: float(out[p]["linear_d_err"]) for p in PROPS}
    log(f"exact-motion oracle {res.env}: friction {d['friction']:.2f}, mass {d['mass']:.2f} "
         f"({time.perf_counter() - t0:.0f} s)")
    res.metrics.setdefault("products", {})[ORACLE_PRODUCT["experiment"]] = {"key": ORACLE_PRODUCT, "value": d}
    return d


@torch.no_grad()
def last_step_maps(model, data, batch_size: int = 25) -> dict[str, torch.Tensor]:
    """R_p and R_v ``[N, C, h, w]`` at the last step of each sequence (eval mode, no flow given)."""
    from densephys.data.sequences import iterate_batches

    out: dict[str, list] = {keys.R_P: [], keys.R_V: []}
    device = next(model.parameters()).device
    model.eval()
    for idx in iterate_batches(len(data), batch_size, shuffle=False):
        with model.set_recurrent_mode(True):
            td = model(data.model_input(idx, device))
        for k in out:
            out[k].append(td.get(k)[:, -1].float().cpu())
    return {k: torch.cat(v, 0) for k, v in out.items()}


def depth_silhouettes(depth: torch.Tensor) -> torch.Tensor:
    """``[N, H, W]`` bool object masks of ``[N, 1, H, W]`` depth images (OpenCV, :mod:`densephys.analysis.silhouettes`)."""
    from densephys.analysis.silhouettes import silhouette_mask

    return torch.from_numpy(np.stack([silhouette_mask(d) for d in depth.numpy()]))
