"""densephys.benchmarks.model: the training-speed benchmark, on the smoke scale."""

from __future__ import annotations

import re

import pytest
import torch

from densephys.benchmarks.model import ModelOptions, conv_gflops, model_benchmark


def test_model_benchmark_prints_table(capsys):
    threads = torch.get_num_threads()
    try:
        out = model_benchmark(ModelOptions(scales=["smoke"], iters=1, ref_batch=2, device="cpu"))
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

    from densephys.benchmarks.model import profile_train_step

    torch.set_num_threads(1)
    out = profile_train_step("smoke", iters=1)
    parts = out["parts_ms"]
    for name in ("image_encoder", "aggregator", "action_encoder", "motion_predictor", "cross_convolution",
                 "loss+forward", "backward", "optimizer"):
        assert parts[name] > 0, name
    # the parts are inside the forward, which is inside the step
    assert sum(parts[k] for k in ("image_encoder", "aggregator", "motion_predictor")) <= parts["loss+forward"]
    assert out["categories_ms"]["conv (incl. backward)"] > 0


def test_layers_cover_every_conv_shape_of_the_model():
    from densephys.benchmarks.model import bench_layers, layer_shapes, compose_scale
    from densephys.config import model_config_from
    from densephys.models import flops_per_frame

    torch.set_num_threads(1)
    mcfg = model_config_from(compose_scale("smoke").model)
    shapes = layer_shapes(mcfg, 32)
    names = [s[0] for s in shapes]
    assert names[0].startswith("encoder") and any(n.startswith("residual") for n in names)
    assert names[-1].endswith(f"->{2 * mcfg.flow_cells}") and mcfg.flow_cells == 4  # the smoke scale's sub-pixel head
    rows = bench_layers("smoke", torch.device("cpu"), iters=1)
    assert [r["layer"] for r in rows] == names and all(r["gflops"] > 0 for r in rows)
    # the layers' MACs, each times its count, are the model's but for the action MLP and the
    # cross-convolution
    c, k = mcfg.channels, mcfg.kernel_size
    total = sum(r["count"] * r["mmac_per_frame"] * 1e6 for r in rows)
    assert sum(r["count"] for r in rows) == len(mcfg.encoder_kernels) + 2 + 2 * mcfg.num_res_blocks + len(
        mcfg.predictor_channels) + 1 + (mcfg.memory in ("warp_both", "warp_mean", "evidence")) + (mcfg.memory == "evidence") + mcfg.gate_reads_memory
    dims = (mcfg.action_dim, *mcfg.action_hidden, c * k * k)
    mlp = sum(a * b for a, b in zip(dims[:-1], dims[1:]))
    hf = mcfg.feature_size(32, 32)[0]
    assert total + mlp + c * k * k * hf * hf == pytest.approx(flops_per_frame(mcfg, 32, 32))
