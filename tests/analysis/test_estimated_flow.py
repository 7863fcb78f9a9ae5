"""Flow from depth alone: a synthetic box moved rigidly, its slots tracked, bad options refused."""

import cv2
import numpy as np
import pytest

from densephys.analysis.estimated_flow import METHODS, FlowEstimator, track_silhouettes

TABLE, TOP = 0.7, 0.66


def _box_scene(centre, angle_deg, size=(12, 6), shape=(64, 64)):
    """Depth of a flat-topped box (top at TOP m) on the table, drawn at 8x and averaged down."""
    s = 8
    img = np.zeros((shape[0] * s, shape[1] * s), np.uint8)
    rect = ((centre[0] * s + s / 2 - 0.5, centre[1] * s + s / 2 - 0.5), (size[0] * s, size[1] * s), angle_deg)
    cv2.fillPoly(img, [cv2.boxPoints(rect).astype(np.int32)], 1)
    cover = cv2.resize(img.astype(np.float32), shape[::-1], interpolation=cv2.INTER_AREA) > 0.5
    return np.where(cover, TOP, TABLE).astype(np.float32), cover.astype(np.uint8)


def _true_flow(mask, c0, c1, theta_deg):
    t = np.deg2rad(theta_deg)
    rows, cols = np.indices(mask.shape)
    dx, dy = cols - c0[0], rows - c0[1]
    fx = np.cos(t) * dx - np.sin(t) * dy + c1[0] - cols
    fy = np.sin(t) * dx + np.cos(t) * dy + c1[1] - rows
    return np.stack([fx, fy]) * mask[None]


@pytest.mark.parametrize("turn", [0.0, 20.0, -35.0])
def test_rigid_flow_recovers_a_moved_box(turn):
    d0, m0 = _box_scene((20, 30), 0.0)
    d1, m1 = _box_scene((38, 25), turn)  # OpenCV's angle turns the same way as the flow's (x right, y down)
    flow = FlowEstimator()(d0, d1, m0, m1)
    true = _true_flow(m0, (20, 30), (38, 25), turn)
    epe = np.linalg.norm(flow - true, axis=0)[m0 > 0].mean()
    assert epe < 0.6, epe
    assert (flow[:, m0 == 0] == 0).all()


def test_dense_methods_run_and_stay_on_the_silhouette():
    d0, m0 = _box_scene((20, 30), 0.0)
    d1, m1 = _box_scene((22, 30), 0.0)
    for method in METHODS[1:]:
        flow = FlowEstimator(method=method)(d0, d1, m0, m1)
        assert flow.shape == (2, 64, 64) and (flow[:, m0 == 0] == 0).all()


def test_slots_follow_positions_and_the_moved_object():
    a = np.zeros((32, 32), np.int32)
    a[5:8, 5:8], a[20:23, 20:23] = 1, 2  # two objects, left and right
    b = np.zeros_like(a)
    b[5:8, 5:8], b[10:13, 25:28] = 2, 1  # labels swapped by the component finder; the right one moved
    slots = track_silhouettes([a, b], acted=[1], num_slots=2)
    assert slots[0][6, 6] == 1 and slots[0][21, 21] == 2
    assert slots[1][6, 6] == 1 and slots[1][11, 26] == 2
    by_pos = track_silhouettes([a, b], acted=[0], num_slots=2, first_positions=np.array([[21.0, 21.0], [6.0, 6.0]]))
    assert by_pos[0][21, 21] == 1 and by_pos[0][6, 6] == 2


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="rigid, dis, farneback"):
        FlowEstimator(method="lucas")
    with pytest.raises(ValueError, match="coarse_deg"):
        FlowEstimator(coarse_deg=0)
