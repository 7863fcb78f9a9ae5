"""DensePhysNet can learn to use its memory when a hidden per-sequence variable drives the flow.

A synthetic task: a 3x3 object on a 24x24 table moves, at every step, in the direction the action
names by a per-sequence speed (1, 2 or 3 px) that nothing in one image shows. At step 0 a model can
only guess the speed; from step 1 on, the memory (its last step compared with the current image)
tells it. A small DensePhysNet trained on the flow loss must make steps 1..3 much better than
step 0. Measured (one thread, 300 Adam steps, beside two trainings): EPE per step 0.79, 0.27, 0.17,
0.19 px with memory="warp"; "paper" 0.79 / 0.31 / 0.23 / 0.26. So the architecture and the flow
loss learn memory use where the hidden variable dominates the motion; on the task's data the
properties explain a small part of it (python -m densephys.oracle, README).
"""

import pytest
import torch
from tensordict import TensorDict

from densephys import keys
from densephys.actions import ACTION_VECTOR_DIM
from densephys.data.sequences import observed_flow
from densephys.models import DensePhysNet

H = W = 24
T = 4
DIRS = torch.tensor([[1, 0], [-1, 0], [0, 1], [0, -1]])


def hidden_speed_sequences(n: int, g: torch.Generator) -> TensorDict:
    speed = torch.randint(1, 4, (n,), generator=g).float()
    pos = torch.randint(9, 12, (n, 2), generator=g).float()
    depth = torch.ones(n, T, 1, H, W)
    flow = torch.zeros(n, T, 2, H, W)
    act = torch.zeros(n, T, ACTION_VECTOR_DIM)
    seg = torch.zeros(n, T, H, W, dtype=torch.uint8)
    for t in range(T):
        d = torch.randint(0, 4, (n,), generator=g)
        act[torch.arange(n), t, d] = 1.0
        for i in range(n):
            x, y = int(pos[i, 0]), int(pos[i, 1])
            depth[i, t, 0, y:y + 3, x:x + 3] = 0.96
            seg[i, t, y:y + 3, x:x + 3] = 1
            flow[i, t, :, y:y + 3, x:x + 3] = (DIRS[d[i]] * speed[i]).view(2, 1, 1)
        pos = (pos + DIRS[d].float() * speed[:, None]).clamp(3, W - 6)  # stays in view
    is_init = torch.zeros(n, T, 1, dtype=torch.bool)
    is_init[:, 0] = True
    return TensorDict({keys.DEPTH: depth, keys.ACTION_VECTOR: act, keys.IS_INIT: is_init, keys.SEGMENTATION: seg,
                       keys.FLOW: observed_flow(flow, is_init), keys.NEXT: {keys.FLOW: flow}}, [n, T])


@pytest.mark.slow
def test_memory_is_learned_when_a_hidden_speed_drives_the_flow():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        g = torch.Generator().manual_seed(0)
        net = DensePhysNet(channels=16, num_res_blocks=2, action_hidden=(32, 32), predictor_channels=(16, 16, 16),
                           image_size=(H, W), norm="group", memory="warp")
        opt = torch.optim.Adam(net.parameters(), lr=2e-3)
        for _ in range(300):
            loss, _ = net.training_loss(hidden_speed_sequences(32, g))
            opt.zero_grad()
            loss.backward()
            opt.step()
        net.eval()
        td = hidden_speed_sequences(200, torch.Generator().manual_seed(1))
        with torch.no_grad(), net.set_recurrent_mode(True):
            pred = net(td.clone())[keys.PRED_FLOW]
    finally:
        torch.set_num_threads(threads)
    m = (td[keys.SEGMENTATION] > 0).float()
    epe = ((pred - td[keys.NEXT, keys.FLOW]).norm(dim=2) * m).sum((0, 2, 3)) / m.sum((0, 2, 3))
    # step 0 cannot know the speed (|s - 2| averages 2/3 px); later steps can
    assert epe[0] > 0.5, epe
    assert (epe[1:] < 0.6 * epe[0]).all(), epe
