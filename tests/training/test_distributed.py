"""densephys.training.distributed: torchrun / DDP training on the CPU with gloo.

The equivalence test spawns 2 processes (torch.multiprocessing, gloo, a file store) that train
the smoke-size DensePhysNet on synthetic sequences through :class:`Replicas` and :func:`shard`,
the pipeline's own step, and compares their parameters with one process training the global
batch. SGD, not Adam, so that a gradient off by a factor (a sum instead of a mean) shows: Adam's
first steps are almost blind to the gradient's scale. The main job under ``torchrun`` end to end
(parameters against a one-process run, a killed rank, resuming) is the slow test at the end.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from densephys import keys
from densephys.config import ConfigError
from densephys.training.distributed import (Ranks, loss_weight, on_main, per_rank_batch, ranks_from_environment,
                                            shard)

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ["scale=smoke", "logger.mode=disabled", "train.progress=false", "train.num_threads=1"]


# --------------------------------------------------------------------------------------------
# batches, ranks, weights
# --------------------------------------------------------------------------------------------


def test_a_world_size_that_does_not_divide_the_batch_is_refused_naming_both():
    assert per_rank_batch(8, 2) == 4 and per_rank_batch(5, 1) == 5
    with pytest.raises(ConfigError, match=r"train\.batch_size=6 does not divide over the 4 processes.*"
                                          r"expected a multiple of 4"):
        per_rank_batch(6, 4)


def test_shards_cover_each_global_batch_once_in_order():
    idx = torch.tensor([5, 2, 7, 1, 0, 3])
    for world in (1, 2, 3):
        parts = [shard(idx, Ranks(rank=r, world_size=world)) for r in range(world)]
        assert all(real for _, real in parts)
        assert torch.equal(torch.cat([p for p, _ in parts]), idx)
    # a last batch shorter than the world: the rank left without a sequence gets a stand-in
    short = [shard(torch.tensor([4]), Ranks(rank=r, world_size=2)) for r in range(2)]
    assert short[0][1] and not short[1][1] and short[1][0].tolist() == [4]


def test_torchruns_environment_is_read_and_a_bad_one_refused():
    assert ranks_from_environment({}) == Ranks()
    r = ranks_from_environment({"WORLD_SIZE": "4", "RANK": "3", "LOCAL_RANK": "1"})
    assert (r.rank, r.world_size, r.local_rank, r.distributed, r.is_main) == (3, 4, 1, True, False)
    with pytest.raises(ConfigError, match=r"WORLD_SIZE=2, RANK=2"):
        ranks_from_environment({"WORLD_SIZE": "2", "RANK": "2"})
    with pytest.raises(ConfigError, match=r"RANK='x'"):
        ranks_from_environment({"WORLD_SIZE": "2", "RANK": "x"})
    assert on_main(Ranks(), lambda a, b: a + b, 1, 2) == 3  # one process: just the call


def test_the_loss_weight_is_what_the_object_weighted_loss_divides_by():
    from densephys.models import DensePhysNet

    net = DensePhysNet(_model_config(object_weight=5.0))
    td = _sequences(3).training_input(torch.arange(3))
    objects = float((td.get(keys.SEGMENTATION) > 0).sum())  # 1 + (5 - 1) on these, 1 elsewhere
    assert loss_weight(net, td) == pytest.approx(td.numel() * 32 * 32 + 4.0 * objects)
    assert loss_weight(DensePhysNet(_model_config()), td) == 3.0  # plain MSE: sequences


# --------------------------------------------------------------------------------------------
# 2 ranks x B against 1 process x 2B (spawned, gloo)
# --------------------------------------------------------------------------------------------


def _model_config(**over):
    """The smoke scale's DensePhysNet (its YAML read directly: hydra's composition costs seconds
    in every spawned process) with GroupNorm, at 32x32, its memory moved by the observed flow.

    Moved by its own predicted flow (the default), the memory makes two SGD steps on these synthetic
    sequences ill-conditioned: a 1e-6 relative noise on the initial parameters changes the fourth
    loss by ~1e-3 (2026-12-25, with the sub-pixel head and the evidence by kind), so one process
    splitting its batch in two parts, mathematically the same step, differs from the whole batch by
    as much, and the rounding of the all-reduce is enough to fail the comparison. Moved by the
    observed flow (data, not parameters), the same noise changes the losses by < 1e-6."""
    from omegaconf import OmegaConf

    from densephys.models import DensePhysNetConfig

    sizes = OmegaConf.to_container(OmegaConf.load(ROOT / "conf" / "model_scale" / "densephysnet_smoke.yaml"))
    return DensePhysNetConfig(**{**sizes, "norm": "group", "image_size": (32, 32), "memory_motion": "observed", **over})


def _sequences(n: int, steps: int = 3, res: int = 32):
    """``n`` synthetic sequences in the pipeline's form (seeded: the same in every process)."""
    from densephys.data.sequences import Sequences

    g = torch.Generator().manual_seed(123)
    seg = torch.zeros(n, steps, res, res, dtype=torch.uint8)
    for i in range(n):  # an object of another size in each sequence: unequal object weights
        seg[i, :, 8: 12 + 2 * i, 10: 14 + i] = 1
    is_init = torch.zeros(n, steps, 1, dtype=torch.bool)
    is_init[:, 0] = True
    depth = 0.7 - 0.03 * torch.rand(n, steps, 1, res, res, generator=g)
    return Sequences(depth=depth, action=torch.rand(n, steps, 27, generator=g), is_init=is_init,
                     flow=torch.randn(n, steps, 2, res, res, generator=g) * (seg[:, :, None] > 0),
                     segmentation=seg, next_depth=depth.roll(1, 1), next_segmentation=seg,
                     mass_bin=torch.zeros(n, 1, dtype=torch.int64), friction_bin=torch.zeros(n, 1, dtype=torch.int64),
                     material=torch.zeros(n, 1, dtype=torch.int64), index=torch.arange(n))


def _train(ranks: Ranks, object_weight: float, batch: int = 4, n: int = 7, epochs: int = 2):
    """The pipeline's training step on the synthetic sequences (SGD); returns the parameters and
    the global loss of every step."""
    from densephys.data.sequences import iterate_batches
    from densephys.models import DensePhysNet
    from densephys.training.distributed import Replicas

    torch.manual_seed(0)
    net = DensePhysNet(_model_config(object_weight=object_weight)).train()
    opt = torch.optim.SGD(net.parameters(), lr=0.02)
    replicas = Replicas(net, ranks, torch.device("cpu")) if ranks.distributed else None
    data, losses = _sequences(n), []
    for epoch in range(epochs):
        for idx in iterate_batches(n, batch, generator=torch.Generator().manual_seed(epoch)):
            mine, real = shard(idx, ranks)
            td = data.training_input(mine)
            if replicas is None:
                loss, _ = net.training_loss(td)
                value = float(loss.detach())
            else:
                loss, stats = replicas.training_loss(td)
                loss, value, _ = replicas.reduce(loss, stats, td, real)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(value)
    return {k: v.detach().clone() for k, v in net.state_dict().items()}, losses


WEIGHTS = (1.0, 5.0)


def _rank_main(rank: int, world: int, store: str, out: str) -> None:
    import torch.distributed as dist

    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{store}", rank=rank, world_size=world)
    try:
        ranks = Ranks(rank=rank, world_size=world, backend="gloo")
        torch.save({w: _train(ranks, w) for w in WEIGHTS}, f"{out}.{rank}")
    finally:
        dist.destroy_process_group()


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory) -> list[dict]:
    """What each of 2 spawned gloo ranks trained, per object weight: ``{w: (state, losses)}``."""
    import torch.multiprocessing as mp

    base = tmp_path_factory.mktemp("spawn")
    mp.spawn(_rank_main, args=(2, str(base / "store"), str(base / "out")), nprocs=2, join=True)
    return [torch.load(base / f"out.{r}") for r in range(2)]


@pytest.mark.parametrize("object_weight", WEIGHTS)
def test_two_ranks_of_half_the_batch_train_the_parameters_of_one_process(two_ranks, object_weight):
    """7 sequences, batch 4: each epoch a full batch (2 + 2 per rank) and a short one (2 + 1), so
    both the sharding and the weighting of unequal parts count; with object_weight=5 the two ranks'
    pixel weights differ too (objects of different sizes)."""
    ref_state, ref_losses = _train(Ranks(), object_weight)
    assert all(math.isfinite(v) for v in ref_losses) and ref_losses[-1] < ref_losses[0]
    for r in two_ranks:  # every rank holds the same parameters: those of the one big batch
        state, losses = r[object_weight]
        assert losses == pytest.approx(ref_losses, rel=1e-5)
        for k, v in ref_state.items():
            torch.testing.assert_close(state[k], v, rtol=1e-5, atol=1e-6, msg=k)
    moved = max(float((ref_state[k] - v).abs().max()) for k, v in _initial_state().items())
    assert moved > 1e-3  # the steps did move the parameters: the comparison is not trivially true


def _initial_state() -> dict:
    from densephys.models import DensePhysNet

    torch.manual_seed(0)
    return DensePhysNet(_model_config()).state_dict()


# --------------------------------------------------------------------------------------------
# the main job under torchrun
# --------------------------------------------------------------------------------------------


def _env() -> dict:
    env = dict(os.environ, WANDB_MODE="disabled", WANDB_SILENT="true", HYDRA_FULL_ERROR="0", OMP_NUM_THREADS="1")
    return env


def _torchrun(args: list[str], cwd: Path, nproc: int = 2, wait: bool = True, timeout: int = 300):
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}",
           "-m", "densephys.train", *SMOKE, *args]
    if not wait:
        return subprocess.Popen(cmd, cwd=cwd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)


def test_torchrun_refuses_a_batch_that_does_not_divide_naming_the_field(tmp_path):
    proc = _torchrun([f"data_dir={tmp_path}/data", f"run_dir={tmp_path}/runs", "train.batch_size=5"], tmp_path)
    assert proc.returncode != 0
    assert "ERROR: train.batch_size=5 does not divide over the 2 processes" in proc.stdout + proc.stderr
    assert not list((tmp_path / "runs").rglob("checkpoint.pt"))


@pytest.fixture(scope="module")
def smoke_data(tmp_path_factory):
    """The smoke datasets, collected once by a one-process run (which is also the reference)."""
    base = tmp_path_factory.mktemp("ddp")
    proc = subprocess.run([sys.executable, "-m", "densephys.train", *SMOKE, f"data_dir={base}/data",
                           f"run_dir={base}/runs", "run_name=one", "model.norm=group", "train.epochs=2",
                           "probe.enabled=false"], cwd=base, env=_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return base


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    return [int(p) for p in out]


def _rank_pid(launcher: int, rank: int) -> int | None:
    for pid in _children(launcher):
        try:
            env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"RANK={rank}".encode() in env:
            return pid
    return None


@pytest.mark.slow
def test_the_main_job_under_torchrun_equals_one_process_and_resumes_after_a_rank_is_killed(smoke_data):
    from densephys.training.folders import load_checkpoint

    import fcntl

    from densephys.training.folders import LOCK

    base = smoke_data
    common = [f"data_dir={base}/data", f"run_dir={base}/runs", "model.norm=group", "probe.enabled=false"]
    # a run folder locked by another process is refused on every rank
    (base / "runs" / "two").mkdir(parents=True)
    with open(base / "runs" / "two" / LOCK, "a+") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        held.write("12345")
        held.flush()
        proc = _torchrun([*common, "run_name=two", "train.epochs=2"], base)
    assert proc.returncode != 0
    assert (proc.stdout + proc.stderr).count("is in use by another process (pid 12345)") == 2
    assert not (base / "runs" / "two" / "checkpoint.pt").exists()
    proc = _torchrun([*common, "run_name=two", "train.epochs=2"], base)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    one, two = (load_checkpoint(base / "runs" / name / "checkpoint.pt") for name in ("one", "two"))
    assert two["global_step"] == one["global_step"] == 4
    for k, v in one["model"].items():
        torch.testing.assert_close(two["model"][k], v, rtol=1e-4, atol=1e-5, msg=k)
    assert [h["loss"] for h in two["history"]["train"]] == pytest.approx([h["loss"] for h in one["history"]["train"]],
                                                                        rel=1e-4)
    # kill rank 1 mid-run: torchrun stops rank 0, the error names it, the checkpoint stays readable
    ckpt = base / "runs" / "killed" / "checkpoint.pt"
    run = _torchrun([*common, "run_name=killed", "train.epochs=60", "train.checkpoint_every=1"], base, wait=False)
    deadline = time.time() + 240
    while not ckpt.exists() and time.time() < deadline and run.poll() is None:
        time.sleep(0.2)
    pid = _rank_pid(run.pid, 1)
    assert pid is not None and run.poll() is None
    os.kill(pid, signal.SIGKILL)
    out, _ = run.communicate(timeout=120)
    assert run.returncode != 0
    assert "SIGKILL" in out and "rank      : 1" in out
    assert "was stopped by SIGTERM" in out or "a collective operation failed" in out
    step = load_checkpoint(ckpt)["global_step"]
    assert 1 <= step < 120
    proc = _torchrun([*common, "run_name=killed", "train.epochs=60", "train.checkpoint_every=1"], base)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert f"resumed from {ckpt}" in proc.stdout and load_checkpoint(ckpt)["global_step"] == 120


@pytest.mark.slow
def test_bench_model_ddp_prints_the_scaling_of_ranks_against_threads(capsys):
    from densephys.benchmarks.model import ddp_scaling

    res = ddp_scaling("smoke", ranks=2, iters=1)
    assert set(res["frames_per_s"]) == {"1x1", "1x2", "2x1"} and all(v > 0 for v in res["frames_per_s"].values())
    assert res["scaling_vs_threads"] == pytest.approx(res["frames_per_s"]["2x1"] / res["frames_per_s"]["1x2"])
    assert "ddp scaling: 2 ranks x 1 thread =" in capsys.readouterr().out
    with pytest.raises(ConfigError, match=r"train\.batch_size=5"):
        ddp_scaling("smoke", ranks=2, iters=1, batch=5)
