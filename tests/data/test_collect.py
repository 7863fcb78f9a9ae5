"""Dataset collection: layout, resume after kill -9, config mismatch, bad input."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
import torch
from tensordict import TensorDict

from densephys import actions as A
from densephys import keys
from densephys.data import DatasetMismatchError, collect, finished, load_dataset
from densephys.envs import TaskConfig

from ..conftest import SMALL

CFG = TaskConfig(**SMALL)
N, T = 5, 3


def _assert_same(a, b):
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        torch.testing.assert_close(a[key].clone(), b[key].clone(), rtol=0, atol=0, msg=lambda m: f"{key}: {m}")


@pytest.fixture(scope="module")
def reference(tmp_path_factory, env):  # `env` keeps a scene alive (no shader recompiles)
    path = tmp_path_factory.mktemp("ref") / "ds"
    collect(path, CFG, steps=T, num_sequences=N, seed=7, workers=1, progress=False, chunk_size=2)
    return path


def test_dataset_loads_with_load_memmap(reference):
    td = TensorDict.load_memmap(reference)
    h = SMALL["resolution"]
    assert td.batch_size == (N, T)
    assert td[keys.DEPTH].shape == (N, T, 1, h, h) and td[keys.DEPTH].dtype == torch.float16
    assert td[keys.SEGMENTATION].shape == (N, T, h, h)
    assert td[keys.NEXT, keys.FLOW].shape == (N, T, 2, h, h)
    assert td[keys.ACTION_VECTOR].shape[-1] == 27
    for k in A.FIELD_NAMES:
        assert td[keys.ACTION, k].shape == (N, T)
    assert td[keys.PHYSICS, keys.MASS].shape == (N, T, CFG.max_objects)
    assert td[keys.IS_INIT][:, 0].all() and not td[keys.IS_INIT][:, 1:].any()
    # the next observation of step t is the root observation of step t+1
    torch.testing.assert_close(td[keys.NEXT, keys.DEPTH][:, :-1], td[keys.DEPTH][:, 1:])
    assert td[keys.NEXT, keys.FLOW].abs().amax((-1, -2, -3)).gt(0).float().mean() > 0.5  # things move
    assert len(finished(reference)) == N


def test_model_input_observes_the_previous_interactions_flow_as_the_env_does(reference):
    from densephys.data.sequences import Sequences

    td = TensorDict.load_memmap(reference)
    inp = Sequences.from_tensordict(td).model_input(slice(None))
    # the root flow the env observed (zeros at reset, then the last interaction's) ...
    torch.testing.assert_close(inp[keys.FLOW], td[keys.FLOW].float(), rtol=0, atol=0)
    assert inp[keys.FLOW][:, 0].abs().max() == 0 and inp[keys.FLOW][:, 1:].abs().max() > 0
    # ... which is never the flow the model is to predict
    assert not torch.equal(inp[keys.FLOW], td[keys.NEXT, keys.FLOW].float())


def test_rerun_is_a_no_op(reference):
    before = load_dataset(reference).clone()
    t0 = time.perf_counter()
    collect(reference, CFG, steps=T, num_sequences=N, seed=7, workers=1, progress=False, chunk_size=2)
    assert time.perf_counter() - t0 < 2.0  # nothing to do: no env created
    _assert_same(before, load_dataset(reference))


_SCRIPT = textwrap.dedent("""
    import sys
    from densephys.data import collect
    from densephys.envs import TaskConfig
    if __name__ == "__main__":
        collect(sys.argv[1], TaskConfig(**{cfg}), steps={T}, num_sequences={N}, seed=7, workers=1, progress=False, chunk_size=2)
""")


def test_resume_after_kill_9_equals_uninterrupted_run(reference, tmp_path):
    path = tmp_path / "ds"
    script = tmp_path / "run.py"
    script.write_text(_SCRIPT.format(cfg=SMALL, T=T, N=N))
    proc = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 600  # env creation compiles shaders: minutes on a loaded machine
    while time.time() < deadline and len(finished(path)) < 3 and proc.poll() is None:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = len(finished(path))
    assert 0 < done_before < N, f"kill came too late or too early ({done_before} sequences done)"
    collect(path, CFG, steps=T, num_sequences=N, seed=7, workers=1, progress=False, chunk_size=2)
    _assert_same(load_dataset(reference), load_dataset(path))


def test_other_config_is_never_overwritten(reference):
    with pytest.raises(DatasetMismatchError, match="num_sequences: 5 -> 6"):
        collect(reference, CFG, steps=T, num_sequences=N + 1, seed=7, progress=False, chunk_size=2)
    other = TaskConfig(**dict(SMALL, num_objects=2))
    with pytest.raises(DatasetMismatchError, match="task.num_objects: 1 -> 2"):
        collect(reference, other, steps=T, num_sequences=N, seed=7, progress=False, chunk_size=2)


def test_bad_input(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="is a file"):
        collect(f, CFG, steps=T, num_sequences=N, progress=False)
    for kw, name in ((dict(steps=0), "steps"), (dict(num_sequences=-1), "num_sequences"), (dict(workers=0), "workers")):
        args = dict(steps=T, num_sequences=N, workers=1) | kw
        with pytest.raises(ValueError, match=name):
            collect(tmp_path / "new", CFG, progress=False, **args)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "a.txt").write_text("x")
    with pytest.raises(DatasetMismatchError, match="not a densephys dataset"):
        collect(tmp_path / "junk", CFG, steps=T, num_sequences=N, progress=False)


def test_incomplete_dataset_is_reported(reference, tmp_path):
    import shutil

    path = tmp_path / "partial"
    shutil.copytree(reference, path)
    (path / "done" / "0000003").unlink()
    with pytest.raises(ValueError, match="incomplete: 4 of 5"):
        load_dataset(path)
    assert load_dataset(path, complete=False).shape == (4, T)


def test_two_workers_equal_one(reference, tmp_path):
    """Chunks land on either worker in any order: the dataset must not depend on it."""
    path = tmp_path / "two"
    collect(path, CFG, steps=T, num_sequences=N, seed=7, workers=2, progress=False, min_interactions_per_worker=0, chunk_size=2)
    _assert_same(load_dataset(reference), load_dataset(path))


@pytest.mark.slow
def test_sequences_marked_by_another_process_meanwhile_do_not_hang_the_parent(reference, tmp_path, monkeypatch):
    """The parent waits for chunks, not sequence counts: sequences that another process (an
    orphaned worker, say) marked after the parent listed its work are skipped by the workers,
    and the collection still ends (it used to wait forever), with the same dataset."""
    import importlib
    import shutil
    import threading

    collect_mod = importlib.import_module("densephys.data.collect")  # the module, not the function

    path = tmp_path / "stale"
    shutil.copytree(reference, path)
    for i in (0, 1, 2):  # unmark all but the sequences of the last chunks: those are redone
        (path / "done" / f"{i:07d}").unlink()
    real = collect_mod.finished
    calls = []

    def stale_then_real(p):
        calls.append(p)
        return real(p)[:0] if len(calls) == 1 else real(p)  # first look: nothing done yet

    monkeypatch.setattr(collect_mod, "finished", stale_then_real)
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("path", collect(
        path, CFG, steps=T, num_sequences=N, seed=7, workers=2, progress=False, min_interactions_per_worker=0,
        chunk_size=2)), daemon=True)
    t.start()
    t.join(timeout=600)
    assert not t.is_alive(), "collection hung waiting for sequences that were already marked"
    assert out["path"] == path
    _assert_same(load_dataset(reference), load_dataset(path))


def _copy(reference, tmp_path):
    import shutil

    dst = tmp_path / "copy"
    shutil.copytree(reference, dst)
    return dst


def test_a_whole_dataset_verifies(reference):
    from densephys.data import dataset_meta, verify_dataset

    assert verify_dataset(reference, dataset_meta(reference)) == []
    assert len(list((reference / "checksums").glob("*.json"))) == 3  # chunks of 2: 0-1, 2-3, 4
    load_dataset(reference, verify=True)


def test_a_truncated_file_is_refused_and_not_grown(reference, tmp_path):
    from densephys.data import DatasetDamagedError
    from densephys.data.sequences import load_sequences

    ds = _copy(reference, tmp_path)
    depth = next(ds.rglob("depth.memmap"))
    depth.write_bytes(depth.read_bytes()[:1000])
    with pytest.raises(DatasetDamagedError, match=r"depth\.memmap: 1000 bytes, expected"):
        load_dataset(ds)
    with pytest.raises(DatasetDamagedError, match="depth.memmap"):
        load_sequences(ds)
    assert depth.stat().st_size == 1000  # loading never writes


def test_a_flipped_byte_is_found_and_named(reference, tmp_path):
    from densephys.data import DatasetDamagedError, dataset_meta, verify_dataset

    ds = _copy(reference, tmp_path)
    flow = next(f for f in ds.rglob("flow.memmap") if "next" in str(f))
    data = bytearray(flow.read_bytes())
    row = len(data) // N
    data[3 * row + 17] ^= 0xFF  # sequence 3, in the chunk of sequences 2-3
    flow.write_bytes(bytes(data))
    problems = verify_dataset(ds, dataset_meta(ds))
    assert len(problems) == 1 and "flow.memmap: sequences 2-3 differ" in problems[0], problems
    with pytest.raises(DatasetDamagedError, match="sequences 2-3"):
        load_dataset(ds, verify=True)
    load_dataset(ds)  # the sizes are right: without verify it loads


def test_collect_verify_command_names_the_damage(reference, tmp_path, capsys):
    import shutil

    from densephys.collect import verify_splits
    from densephys.compose import compose

    cfg = compose("config", ["scale=smoke", f"data_dir={tmp_path}", "verify=true"])
    root = tmp_path / f"{cfg.env.name}-{cfg.scale.name}"
    for split in ("train", "test"):
        shutil.copytree(reference, root / split)
    assert verify_splits(cfg) == 0
    assert capsys.readouterr().out.count(": whole") == 2
    seg = next((root / "test").rglob("segmentation.memmap"))
    data = bytearray(seg.read_bytes())
    data[-1] ^= 0x01  # the last sequence (4), its own chunk
    seg.write_bytes(bytes(data))
    assert verify_splits(cfg) == 1
    out = capsys.readouterr().out
    assert "train: " in out and "whole" in out and "segmentation.memmap: sequences 4-4 differ" in out, out


def test_streamed_fields_read_what_ram_holds(tmp_path):
    """StreamedField batches (any index order) equal the in-RAM float32 tensors."""
    from densephys.data.sequences import StreamedField

    torch.manual_seed(0)
    src = torch.randn(7, 3, 1, 4, 4).to(torch.float16)
    td = TensorDict({"x": src}, [7]).memmap_(str(tmp_path / "td"))
    field = StreamedField(td.get("x"), torch.float32)
    ram = src.to(torch.float32)
    for idx in (torch.tensor([5, 0, 3]), torch.tensor([2]), slice(1, 4), 6, torch.tensor([4, 4, 1])):
        assert torch.equal(field[idx], ram[idx])
    assert field.shape == ram.shape and field.nbytes == ram.nbytes
