"""A trained run scored on other datasets: its flow error and its property probe.

The sim-to-real protocol of the paper's real-robot part ("pre-trained in simulation"): a model
trained on simulated data with exact flow reads sequences it never saw the like of (imported depth
recordings, or simulated ones through a depth camera's noise, :mod:`densephys.data.importer`); the
decoders are fit on ``train`` and scored on ``test`` as the run's own probe is (its ``probe`` config).
``python -m densephys.sim2real score=<run folder> train=<dataset> test=<dataset>`` is the app.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

__all__ = ["score_run"]


def score_run(folder: str | Path, train: str | Path, test: str | Path, progress: bool = False) -> dict:
    """``{"val": flow metrics on test (against its flow), "probe": the probe record}`` of the run in
    ``folder`` on the datasets ``train`` (the decoders' fit) and ``test`` (scored)."""
    from densephys.analysis.probes import probe_properties
    from densephys.config import probe_config_from, train_config_from
    from densephys.data.sequences import load_sequences
    from densephys.training.folders import CHECKPOINT, load_checkpoint, load_trained_model
    from densephys.training.pipeline import run_probe
    from densephys.training.validation import extract_representations

    folder = Path(folder)
    model = load_trained_model(folder)
    cfg = load_checkpoint(folder / CHECKPOINT)["config"]
    pcfg = probe_config_from(cfg["probe"])
    tcfg = dataclasses.replace(train_config_from(cfg["train"]), progress=progress)
    train_data, test_data = load_sequences(train), load_sequences(test)
    final = extract_representations(model, test_data, batch_size=tcfg.eval_batch_size, pool=pcfg.pool,
                                    progress=progress, desc="test split")
    probe = run_probe(model, pcfg, tcfg, train_data, final, extract_representations, probe_properties)
    return {"run": str(folder), "train": str(train), "test": str(test), "val": final["flow"], "probe": probe}
