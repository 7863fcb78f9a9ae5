import os

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_limits

# Tests use tiny tensors: extra threads only add overhead (and thrash when the two cores are busy),
# for torch and for the BLAS / OpenMP pools of numpy and scikit-learn alike.
import sklearn.ensemble  # noqa: E402,F401  (load scikit-learn's OpenMP runtime before limiting it)

torch.set_num_threads(1)
_THREADS = threadpool_limits(limits=1)

os.environ.setdefault("WANDB_MODE", "disabled")
os.environ.setdefault("WANDB_SILENT", "true")

# one small, fast task config shared by env tests (32x32 render, few shapes)
SMALL = dict(resolution=32, num_train_shapes=8, num_test_shapes=4)


@pytest.fixture(autouse=True)
def _restore_rng():
    """Tests must not leak RNG state into each other."""
    torch_state = torch.random.get_rng_state()
    np_state = np.random.get_state()
    yield
    torch.random.set_rng_state(torch_state)
    np.random.set_state(np_state)


@pytest.fixture(scope="session")
def env():
    """One slide+collide env (1 object, 32x32) kept alive for the session: the first render of a
    process compiles shaders (~3 s), and again whenever every scene is destroyed."""
    from densephys.envs import make_env

    e = make_env("slide_collide", seed=0, **SMALL)
    yield e
    e.close()
