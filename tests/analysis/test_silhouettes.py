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
