import numpy as np
import torch

from densephys import keys
from densephys.analysis.silhouettes import silhouette_mask, silhouettes
from densephys.policies import BalancedRandomPolicy


def test_synthetic_boxes_are_found():
    d = np.full((20, 20), 0.7, np.float32)
    d[2:6, 2:7] = 0.66
    d[10:15, 12:18] = 0.65
    d[0, 19] = 0.69  # 1 cm speckle of one pixel: removed
    lab = silhouettes(d)
    assert lab.max() == 2
    assert (lab > 0).sum() == 4 * 5 + 5 * 6


def test_silhouettes_match_the_simulator_segmentation(env):
    policy = BalancedRandomPolicy(env.config, seed=0)
    env.set_seed(0)
    r = env.rollout(4, policy)
    for t in range(4):
        mask = torch.from_numpy(silhouette_mask(r[t][keys.DEPTH], open_kernel=0, min_area=1))
        seg = r[t][keys.SEGMENTATION] > 0
        iou = (mask & seg).sum() / (mask | seg).sum()
        assert iou > 0.8, (t, float(iou))


def test_default_silhouettes_are_not_shifted_and_even_kernels_are_refused():
    d = np.full((16, 16), 0.7, np.float32)
    d[5:8, 9:12] = 0.66  # a 3x3 object: small, as at 32 px
    assert np.array_equal(silhouette_mask(d), d < 0.69)
    import pytest

    with pytest.raises(ValueError, match="open_kernel must be odd"):
        silhouettes(d, open_kernel=2)


def test_pixels_without_a_reading_take_their_neighbours_side():
    """A camera loses some of the pixels along depth edges (depth 0, as DepthNoise drops half of
    them): on the table side they stay table, on the object side object, so the silhouette is the
    noise-free one. (A whole lost row along an edge is a tie that nothing in the image decides.)"""
    d = np.full((20, 20), 0.7, np.float32)
    d[6:12, 5:11] = 0.66  # a 6x6 object
    clean = silhouette_mask(d)
    holed = d.copy()
    holed[5, 4:12:2] = 0.0  # every other pixel of the table row above the object, lost
    holed[11, 6:10:2] = 0.0  # every other pixel of the object's last row (not its corners), lost
    holed[8, 11] = holed[9, 4] = 0.0  # table pixels beside its sides
    holed[0, 0] = 0.0  # a lost table pixel far from anything
    assert np.array_equal(silhouette_mask(holed), clean)
    # read as a depth of 0 ("nearer than the table"), the lost table pixels would have joined it
    assert (((0.7 - holed) > 0.005) & ~clean).sum() == 7
    # a pixel with no valid neighbour is background
    alone = np.zeros((5, 5), np.float32)
    alone[0, 0] = 0.7
    assert not silhouette_mask(alone, min_area=1)[2, 2]
