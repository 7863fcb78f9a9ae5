"""Time the main job's training step with the densephys found under SRC_DIR, not the editable install.

    python scripts/speed_ab/train_step.py SRC_DIR LABEL [hydra overrides of the cpu scale...]

SRC_DIR holds a ``densephys`` package tree (``scripts/speed_ab/run.sh`` makes one per version).
The step is ``training_loss`` on synthetic sequences (batch x 9 interactions, the memory carried),
backward and Adam, at 2 threads; two warm-up steps, then ``AB_ITERS`` (default 6) timed ones.
Prints one line: the median, best and worst step and frames/s. ``AB_PRINT_CFG=1`` prints the
composed model and train configs instead (to check that both versions build the same model).
"""

import dataclasses
import os
import sys
import time

src, label, overrides = sys.argv[1], sys.argv[2], sys.argv[3:]
sys.meta_path = [f for f in sys.meta_path if "editable" not in type(f).__module__.lower()]
sys.path.insert(0, src)

import torch  # noqa: E402

torch.set_num_threads(2)
import densephys  # noqa: E402

if not densephys.__file__.startswith(src):
    sys.exit(f"densephys was imported from {densephys.__file__}, not from {src}")
from tensordict import TensorDict  # noqa: E402

from densephys import keys  # noqa: E402
from densephys.actions import ACTION_VECTOR_DIM  # noqa: E402
try:  # noqa: E402
    from densephys.benchmarks.model import compose_scale
except ImportError:  # a version from before the benchmarks package
    from densephys.bench_model import compose_scale
from densephys.config import model_config_from  # noqa: E402
from densephys.models import DensePhysNet  # noqa: E402

cfg = compose_scale("cpu", overrides)
res = int(cfg.env.task.resolution)
mcfg = dataclasses.replace(model_config_from(cfg.model), image_size=(res, res))
B, T = int(cfg.train.batch_size), 9
if os.environ.get("AB_PRINT_CFG"):
    print(dataclasses.asdict(mcfg))
    print(dict(cfg.train))
    sys.exit()

g = torch.Generator().manual_seed(0)
seg = torch.zeros(B, T, res, res, dtype=torch.uint8)
seg[..., res // 3: res // 2, res // 3: res // 2] = 1
is_init = torch.zeros(B, T, 1, dtype=torch.bool)
is_init[:, 0] = True
td = TensorDict({
    keys.DEPTH: 0.7 - 0.03 * torch.rand(B, T, 1, res, res, generator=g),
    keys.ACTION_VECTOR: torch.rand(B, T, ACTION_VECTOR_DIM, generator=g),
    keys.IS_INIT: is_init,
    keys.SEGMENTATION: seg,
    keys.NEXT: {keys.DEPTH: 0.7 - 0.03 * torch.rand(B, T, 1, res, res, generator=g), keys.SEGMENTATION: seg,
                keys.FLOW: 0.5 * torch.randn(B, T, 2, res, res, generator=g)},
}, [B, T])
torch.manual_seed(0)
net = DensePhysNet(mcfg)
net.train()
opt = torch.optim.Adam(net.parameters(), lr=1e-3)


def step():
    loss, _ = net.training_loss(td.clone())
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


for _ in range(2):
    step()
ts = []
for _ in range(int(os.environ.get("AB_ITERS", 6))):
    t0 = time.perf_counter()
    step()
    ts.append(time.perf_counter() - t0)
ts.sort()
med = ts[len(ts) // 2]
print(f"{label}: batch {B} x {T}, memory {mcfg.memory}, median step {med:.3f} s, {B * T / med:.1f} frames/s "
      f"(best {min(ts):.3f} s, worst {max(ts):.3f} s)", flush=True)
