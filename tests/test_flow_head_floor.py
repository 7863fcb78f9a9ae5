"""scripts/flow_head_floor.py: what a bilinear flow head at the feature resolution cannot draw."""

import importlib.util
from pathlib import Path

import pytest
import torch

spec = importlib.util.spec_from_file_location("flow_head_floor", Path(__file__).parents[1] / "scripts" / "flow_head_floor.py")
fhf = importlib.util.module_from_spec(spec)
spec.loader.exec_module(fhf)


def test_a_uniform_flow_has_no_floor_and_a_sharp_edge_has_one():
    flow = torch.zeros(2, 2, 16, 16)
    flow[:, 0] = 1.5
    flow[:, 1] = -0.5
    assert fhf.floors(flow, 2, iters=20) == pytest.approx({"cell mean": 0.0, "cell corner": 0.0, "best coarse": 0.0},
                                                         abs=1e-10)
    edge = torch.zeros(1, 2, 16, 16)
    edge[:, 0, 5:11, 5:10] = 4.0  # a block whose right edge falls inside a 2x2 cell
    got = fhf.floors(edge, 2, iters=300)
    assert got["best coarse"] > 0.01
    assert got["best coarse"] <= got["cell mean"] + 1e-6  # the least-squares field is the floor
    assert got["cell mean"] < got["cell corner"]


def test_bad_input_is_refused_by_name():
    with pytest.raises(ValueError, match=r"flow must be \[N, 2, H, W\], got shape \(2, 16, 16\)"):
        fhf.floors(torch.zeros(2, 16, 16), 2)
    with pytest.raises(ValueError, match="downsample must be an int >= 2, got 1"):
        fhf.floors(torch.zeros(1, 2, 16, 16), 1)
