"""Tests of the training-speed benchmark (tiny: the smoke scale, one timed iteration)."""

from __future__ import annotations

import re

import pytest
import torch

from densephys.bench_model import conv_gflops, main


def test_bench_model_main_prints_table(capsys):
    threads = torch.get_num_threads()
    try:
        out = main(["--scales", "smoke", "--iters", "1", "--ref-batch", "2", "--device", "cpu"])
    finally:
        torch.set_num_threads(threads)
    text = capsys.readouterr().out
    assert "frames/s" in text and "GFLOP/s" in text and "smoke" in text
    rows = out["runs"][0]["rows"]
    assert {r["channels_last"] for r in rows} == {False, True}
    for r in rows:
        assert r["scale"] == "smoke" and r["batch"] == 4 and r["resolution"] == 32 and r["steps"] == 3
        assert r["frames_per_s"] > 0 and r["ceiling_frames_per_s"] > 0
        assert r["fraction_of_ceiling"] == r["frames_per_s"] / r["ceiling_frames_per_s"]
        assert r["frames_per_s"] == r["batch"] * r["steps"] / r["step_s"]
    # the last line is the machine-readable summary of the float32 row in the configured format
    last = text.strip().splitlines()[-1]
    m = re.fullmatch(r"training: ([\d.]+) frames/s, ([\d.]+) GFLOP/s, ([\d.]+) of the conv ceiling "
                     r"\(smoke scale, (\d+) threads\)", last)
    assert m, last
    row = next(r for r in rows if r["amp"] == "off" and r["default_format"])
    assert float(m.group(1)) == pytest.approx(row["frames_per_s"], abs=0.06)
    assert float(m.group(3)) == pytest.approx(row["fraction_of_ceiling"], abs=0.006)


def test_conv_gflops_positive():
    assert conv_gflops(1, 8, 8, 8, torch.device("cpu"), channels_last=False, iters=1, warmup=0) > 0


def test_profile_attributes_the_step_to_the_models_parts():
    import torch

    from densephys.bench_model import profile_train_step

    torch.set_num_threads(1)
    out = profile_train_step("smoke", iters=1)
    parts = out["parts_ms"]
    for name in ("image_encoder", "aggregator", "action_encoder", "motion_predictor", "cross_convolution",
                 "loss+forward", "backward", "optimizer"):
        assert parts[name] > 0, name
    # the parts are inside the forward, which is inside the step
    assert sum(parts[k] for k in ("image_encoder", "aggregator", "motion_predictor")) <= parts["loss+forward"]
    assert out["categories_ms"]["conv (incl. backward)"] > 0
