import numpy as np
import torch

from densephys.camera import Camera

CAM = Camera(np.array([[40.0, 0.3, 16.2], [0, 41.0, 15.7], [0, 0, 1]]),
             np.array([[1.0, 0, 0, 0.01], [0, -1, 0, 0.02], [0, 0, -1, 0.7]]))


def test_backproject_inverts_project():
    pts = torch.tensor([[0.03, -0.02, 0.01], [-0.1, 0.05, 0.0]], dtype=torch.float64)
    uv = CAM.project(pts)
    z = (pts @ torch.as_tensor(CAM.extrinsic[:, :3]).T + torch.as_tensor(CAM.extrinsic[:, 3]))[:, 2]
    torch.testing.assert_close(CAM.backproject(uv[:, 0], uv[:, 1], z), pts)


def test_flow_moved_positions_equal_moving_every_pixel():
    torch.manual_seed(0)
    depth = 0.65 + 0.02 * torch.rand(3, 1, 32, 32, dtype=torch.float64)
    mask = torch.rand(3, 32, 32) > 0.7
    flow = torch.randn(3, 2, 32, 32, dtype=torch.float64) * 3
    got = CAM.object_positions(depth, mask, flow)
    # by hand: every object pixel moved by its flow, back-projected at its depth, averaged
    for n in range(3):
        rows, cols = torch.nonzero(mask[n], as_tuple=True)
        u = cols.double() + 0.5 + flow[n, 0, rows, cols]
        v = rows.double() + 0.5 + flow[n, 1, rows, cols]
        pts = CAM.backproject(u, v, depth[n, 0, rows, cols])
        torch.testing.assert_close(got[n], pts[:, :2].mean(0))
    assert torch.isnan(CAM.object_positions(depth[:1], torch.zeros(1, 32, 32, dtype=torch.bool))).all()
