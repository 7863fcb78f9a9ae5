"""densephys.training.validation: the flow statistics of a validation pass."""

import pytest
import torch

from densephys.training.validation import FlowStats


def test_flow_stats_pixel_and_object_motion_errors():
    gt = torch.zeros(1, 2, 2, 8, 8)
    seg = torch.zeros(1, 2, 8, 8, dtype=torch.uint8)
    seg[0, 0, 1:3, 1:3] = 1  # object 1, 4 px, moves (3, 4) px at step 0
    seg[0, 0, 5:7, 5:7] = 2  # object 2, 4 px, still at step 0
    gt[0, 0, 0, 1:3, 1:3], gt[0, 0, 1, 1:3, 1:3] = 3.0, 4.0
    pred = gt.clone()
    pred[0, 0, 0, 1, 1] += 4.0  # one pixel of object 1 off by 4 px: its mean flow by 1 px along x
    stats = FlowStats.zeros(2)
    stats.add(pred, gt, seg)
    r = stats.result()
    assert r["epe"] == pytest.approx(4.0 / 8)  # 8 object pixels, one wrong by 4 px
    assert r["zero_flow_epe"] == pytest.approx(4 * 5.0 / 8)
    assert r["object_motion_error"] == pytest.approx(1.0 / 2)  # object 1 off by 1 px, object 2 exact
    assert r["object_motion_zero_flow"] == pytest.approx(5.0 / 2)
    assert r["object_motion_error_per_step"] == pytest.approx([0.5, 0.0])  # no object at step 1
    # a rigid shift of the whole prediction moves the object motion error by that shift
    stats = FlowStats.zeros(2)
    stats.add(gt + torch.tensor([0.0, 2.0]).view(1, 1, 2, 1, 1), gt, seg)
    assert stats.result()["object_motion_error"] == pytest.approx(2.0)
