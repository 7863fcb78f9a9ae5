import torch
from tensordict import TensorDict

from densephys import actions as A


def _action(**kw):
    base = dict(type=0, object=0, direction=0, speed=0, side=0)
    base.update(kw)
    return TensorDict({k: torch.tensor(v) for k, v in base.items()}, batch_size=[])


def test_action_vector_layout():
    seg = torch.zeros(9, 9, dtype=torch.uint8)
    seg[0:3, 6:9] = 2  # slot 1: top-right corner, centroid col 7, row 1
    v = A.encode_action(_action(type=A.SLIDE, object=1, direction=5, speed=3), seg, num_slots=2)
    assert v.shape == (A.ACTION_VECTOR_DIM,)
    assert v[0] == 1 and v[1:3].sum() == 0  # type one-hot
    assert v[3 + 5] == 1 and v[3:19].sum() == 1  # direction
    assert v[19 + 3] == 1 and v[19:23].sum() == 1  # speed
    assert v[23:25].sum() == 0  # side unused for a slide
    torch.testing.assert_close(v[25:], torch.tensor([0.75, -0.75]))  # (col, row) of (7, 1) in [-1, 1]


def test_collide_encodes_side_only():
    seg = torch.ones(4, 4, dtype=torch.uint8)
    v = A.encode_action(_action(type=A.COLLIDE, direction=7, speed=2, side=1), seg, num_slots=1)
    assert v[1] == 1 and v[3:23].sum() == 0 and v[24] == 1 and v[23] == 0
    torch.testing.assert_close(v[25:], torch.zeros(2))


def test_batched_encoding_matches_single():
    seg = torch.zeros(3, 8, 8, dtype=torch.uint8)
    seg[:, 2:4, 2:4] = 1
    acts = TensorDict({"type": torch.tensor([0, 1, 2]), "object": torch.zeros(3, dtype=torch.long),
                       "direction": torch.tensor([1, 2, 3]), "speed": torch.tensor([0, 1, 2]),
                       "side": torch.tensor([1, 0, 1])}, batch_size=[3])
    batched = A.encode_action(acts, seg, 1)
    for i in range(3):
        torch.testing.assert_close(batched[i], A.encode_action(acts[i], seg[i], 1))
