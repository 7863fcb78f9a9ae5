"""densephys.training.folders (checkpoints, config comparison, the run folder lock) and the
file helpers of densephys.io that they write through. Unit tests: tiny inputs, no env, no training."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from densephys import io as dio
from densephys.io import atomic_write, console, json_default, read_json, write_json
from densephys.training.folders import (CHECKPOINT, LOCK, NON_SEMANTIC_KEYS, CheckpointError, RunInUseError,
                                        config_differences, format_differences, load_checkpoint,
                                        previous_checkpoint, run_folder, save_checkpoint, schema_defaults)
from densephys.config import TrainConfig
from densephys.models import DensePhysNetConfig


# --------------------------------------------------------------------------------------------
# densephys.io: atomic_write, write_json / read_json, json_default, console
# --------------------------------------------------------------------------------------------


def test_atomic_write_writes_through_a_temporary_file_beside_the_target(tmp_path):
    target = tmp_path / "a.txt"
    seen = []

    def write(tmp: Path) -> None:
        seen.append(tmp)
        assert not target.exists()  # nothing at the target while the file is being written
        tmp.write_text("new")

    atomic_write(target, write)
    assert target.read_text() == "new"
    assert seen[0].parent == tmp_path and seen[0] != target
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]  # the temporary file is gone


def _torn(tmp: Path) -> None:
    """A write that stops half way: the disk fills up."""
    tmp.write_text("half of the ne")
    raise OSError("disk full")


def test_atomic_write_failing_mid_write_leaves_the_old_file_whole_and_no_temporary_file(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old contents")
    with pytest.raises(OSError, match="disk full"):
        atomic_write(target, _torn)
    assert target.read_text() == "old contents"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_write_keep_moves_the_replaced_file_aside(tmp_path):
    target, keep = tmp_path / "a.txt", tmp_path / "a.prev.txt"
    atomic_write(target, lambda p: p.write_text("first"), keep=keep)
    assert target.read_text() == "first" and not keep.exists()  # nothing to keep the first time
    atomic_write(target, lambda p: p.write_text("second"), keep=keep)
    assert (target.read_text(), keep.read_text()) == ("second", "first")
    atomic_write(target, lambda p: p.write_text("third"), keep=keep)
    assert (target.read_text(), keep.read_text()) == ("third", "second")


def test_atomic_write_keep_a_stop_between_the_moves_leaves_a_file_at_the_path(tmp_path, monkeypatch):
    target, keep = tmp_path / "a.txt", tmp_path / "a.prev.txt"
    target.write_text("old")
    calls = []

    def replace_then_stop(src, dst):
        calls.append((Path(src), Path(dst)))
        raise KeyboardInterrupt  # the process stops before the new file is moved in

    monkeypatch.setattr(dio.os, "replace", replace_then_stop)
    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, lambda p: p.write_text("new"), keep=keep)
    assert target.read_text() == "old" and keep.read_text() == "old" and len(calls) == 1


def test_write_json_round_trips_numpy_torch_tuple_and_path_values(tmp_path):
    obj = {"f": np.float32(0.5), "i": np.int64(7), "a": np.arange(3), "t": torch.tensor([[1.0, 2.0]]),
           "tuple": (1, 2), "p": Path("runs/x"), "nested": {"s": torch.tensor(3)}}
    write_json(tmp_path / "m.json", obj)
    assert read_json(tmp_path / "m.json") == {"f": 0.5, "i": 7, "a": [0, 1, 2], "t": [[1.0, 2.0]], "tuple": [1, 2],
                                              "p": "runs/x", "nested": {"s": 3}}
    assert json.loads((tmp_path / "m.json").read_text())["i"] == 7  # plain JSON, readable without densephys
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_write_json_of_an_unserialisable_value_raises_and_keeps_the_old_file(tmp_path):
    path = tmp_path / "m.json"
    write_json(path, {"a": 1})
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        write_json(path, {"a": object()})
    assert read_json(path) == {"a": 1}
    with pytest.raises(TypeError, match="set"):
        json_default({1, 2})


def test_console_prints_prefixed_flushed_lines(capsys):
    log = console("densephys.test")
    log("hello")
    log("two words")
    assert capsys.readouterr().out == "[densephys.test] hello\n[densephys.test] two words\n"


# --------------------------------------------------------------------------------------------
# checkpoints
# --------------------------------------------------------------------------------------------


def _payload(seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {"model": {"w": torch.randn(3, 4, generator=g), "b": torch.zeros(4)}, "epoch": seed,
            "global_step": 10 * seed, "history": {"train": [{"step": 1, "loss": 0.5}], "val": []},
            "model_name": "densephysnet", "rng": torch.get_rng_state()}


def _assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], dict):
            _assert_same(a[k], b[k])
        elif isinstance(a[k], torch.Tensor):
            assert torch.equal(a[k], b[k]) and a[k].dtype == b[k].dtype
        else:
            assert a[k] == b[k]


def test_checkpoint_round_trip_returns_equal_tensors_and_the_same_dict(tmp_path):
    path = tmp_path / CHECKPOINT
    payload = _payload(1)
    save_checkpoint(path, payload)
    back = load_checkpoint(path)
    _assert_same(back, payload)
    assert back["model"]["w"].device.type == "cpu"
    assert not previous_checkpoint(path).exists()  # the first save replaces nothing
    assert sorted(p.name for p in tmp_path.iterdir()) == [CHECKPOINT]


def test_previous_checkpoint_is_beside_it_with_prev_before_the_suffix(tmp_path):
    assert previous_checkpoint(tmp_path / "checkpoint.pt") == tmp_path / "checkpoint.prev.pt"
    assert previous_checkpoint("a/b/model.ckpt") == Path("a/b/model.prev.ckpt")


def test_second_save_keeps_the_first_as_the_previous_checkpoint(tmp_path):
    path = tmp_path / CHECKPOINT
    first, second, third = _payload(1), _payload(2), _payload(3)
    save_checkpoint(path, first)
    save_checkpoint(path, second)
    _assert_same(load_checkpoint(path), second)
    _assert_same(load_checkpoint(previous_checkpoint(path)), first)
    save_checkpoint(path, third)  # only one previous one is kept: the one just replaced
    _assert_same(load_checkpoint(path), third)
    _assert_same(load_checkpoint(previous_checkpoint(path)), second)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.prev.pt", "checkpoint.pt"]


def test_truncated_checkpoint_raises_naming_the_file_and_the_previous_one(tmp_path):
    path = tmp_path / CHECKPOINT
    save_checkpoint(path, _payload(1))
    save_checkpoint(path, _payload(2))
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path)
    msg = str(e.value)
    assert f"cannot read checkpoint {path} (" in msg
    assert f"The checkpoint before it is intact at {previous_checkpoint(path)}: move it to {path}" in msg
    assert e.value.__cause__ is None and e.value.__suppress_context__  # one message, no chained traceback
    _assert_same(load_checkpoint(previous_checkpoint(path)), _payload(1))  # the way out it names works


def test_damaged_checkpoint_without_a_previous_one_says_to_delete_it(tmp_path):
    path = tmp_path / CHECKPOINT
    path.write_bytes(b"this is not a torch file")
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path)
    msg = str(e.value)
    assert str(path) in msg and "checkpoint.prev.pt" not in msg
    assert msg.endswith("Delete it (and the run folder's other files) to train the run from the start.")


def test_a_missing_checkpoint_is_file_not_found_not_damaged(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / CHECKPOINT)


# --------------------------------------------------------------------------------------------
# config comparison
# --------------------------------------------------------------------------------------------


def test_config_differences_on_nested_dicts_is_exactly_the_changed_semantic_leaves():
    stored = {"env": {"name": "slide", "task": {"speeds": [0.3, 0.5], "mass": 1.0}},
              "model": {"channels": 32, "memory": "warp_mean"},
              "train": {"lr": 1e-3, "epochs": 7, "progress": True, "device": "cpu"},
              "logger": {"mode": "offline"}, "hydra": {"run": {"dir": "a"}}, "run_name": "r1", "workers": 1,
              "only_there": 5}
    asked = {"env": {"name": "slide", "task": {"speeds": [0.3, 0.7], "mass": 1.0}},
             "model": {"channels": 16, "memory": "warp_mean", "added_later": True},
             "train": {"lr": 2e-3, "epochs": 7, "progress": False, "device": "cuda"},
             "logger": {"mode": "disabled"}, "hydra": {"run": {"dir": "b"}}, "run_name": "r2", "workers": 8}
    assert config_differences(stored, asked) == [
        ("env.task.speeds", [0.3, 0.5], [0.3, 0.7]),
        ("model.channels", 32, 16),
        ("train.lr", 1e-3, 2e-3),
    ]
    # the same configs compare equal, whatever their key order
    assert config_differences(stored, dict(reversed(list(stored.items())))) == []


def test_a_key_added_after_a_run_was_trained_differs_only_where_asked_off_its_default():
    # a run stored before model.flow_head / train.lr_schedule existed ran with their dataclass defaults
    stored = {"model": {"name": "densephysnet", "channels": 32}, "train": {"lr": 1e-3}}
    at_defaults = {"model": {"name": "densephysnet", "channels": 32, "flow_head": "bilinear"},
                   "train": {"lr": 1e-3, "lr_schedule": TrainConfig().lr_schedule}}
    assert config_differences(stored, at_defaults) == []
    asked = {"model": {"name": "densephysnet", "channels": 32, "flow_head": "subpixel"},
             "train": {"lr": 1e-3, "lr_schedule": "cosine" if TrainConfig().lr_schedule != "cosine" else "none"}}
    assert config_differences(stored, asked) == [
        ("model.flow_head", "bilinear", "subpixel"),
        ("train.lr_schedule", TrainConfig().lr_schedule, asked["train"]["lr_schedule"])]
    # a key without a known default (an unregistered model's field) still keeps its old rule: skipped
    assert config_differences({"model": {"name": "mine"}}, {"model": {"name": "mine", "new": 1}}) == []


def test_schema_defaults_are_the_dataclass_defaults_of_the_named_model():
    d = schema_defaults({"model": {"name": "densephysnet"}})
    assert d["model.flow_head"] == DensePhysNetConfig.flow_head == "bilinear"
    assert d["model.memory"] == "paper" and d["train.lr"] == TrainConfig().lr
    assert not any(k.startswith("model.") for k in schema_defaults({"model": {"name": "not-registered"}}))


def test_config_differences_ignore_is_by_dotted_prefix_not_by_string_prefix():
    a = {"train": {"epochs": 7, "epochs_extra": 1}, "probe": {"pool": 4, "C": 1.0}, "probes": {"x": 1}}
    b = {"train": {"epochs": 8, "epochs_extra": 2}, "probe": {"pool": 2, "C": 0.5}, "probes": {"x": 2}}
    assert config_differences(a, b, ignore=("train.epochs", "probe")) == [
        ("probes.x", 1, 2), ("train.epochs_extra", 1, 2)]


def test_non_semantic_keys_cover_where_and_how_a_run_reports_not_what_it_computes():
    for key in ("run_name", "run_dir", "data_dir", "logger", "hydra", "train.num_threads", "train.device",
                "train.progress", "train.checkpoint_every"):
        assert key in NON_SEMANTIC_KEYS
    for key in ("train.lr", "train.epochs", "train.seed", "model", "env", "probe"):
        assert key not in NON_SEMANTIC_KEYS


def test_format_differences_shows_the_first_ones_and_counts_the_rest():
    diffs = [(f"k{i}", i, i + 1) for i in range(8)]
    assert format_differences(diffs[:1]) == "k0: 0 there, 1 asked"
    assert format_differences([("m.name", "a", "b")]) == "m.name: 'a' there, 'b' asked"
    text = format_differences(diffs, limit=2)
    assert text == "k0: 0 there, 1 asked, k1: 1 there, 2 asked (and 6 more)"


# --------------------------------------------------------------------------------------------
# the run folder and its lock
# --------------------------------------------------------------------------------------------


def test_run_folder_is_run_dir_slash_run_name():
    cfg = OmegaConf.create({"run_dir": "/tmp/runs", "run_name": "slide_collide-cpu/densephysnet-e7-s0"})
    assert run_folder(cfg) == Path("/tmp/runs/slide_collide-cpu/densephysnet-e7-s0")


_HOLD = textwrap.dedent("""
    import fcntl, os, sys, time
    with open(sys.argv[1], "a+") as f:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        f.seek(0); f.truncate(); f.write(str(os.getpid())); f.flush()
        print("locked", flush=True)
        sys.stdin.readline()  # hold the lock until told to go
""")


def test_a_second_process_on_a_locked_run_folder_gets_run_in_use_naming_the_folder_and_the_holder(tmp_path):
    from densephys.training.pipeline import run

    cfg = OmegaConf.create({"run_dir": str(tmp_path), "run_name": "env-cpu/model-e1-s0"})
    folder = tmp_path / "env-cpu" / "model-e1-s0"
    folder.mkdir(parents=True)
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(folder / LOCK)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(RunInUseError) as e:
            run(cfg)  # refused before the config is even read (it has no train node)
        assert str(e.value).startswith(f"run folder {folder} is in use by another process (pid {holder.pid})")
        assert (folder / LOCK).read_text() == str(holder.pid)  # the holder's pid is left as it was
    finally:
        holder.stdin.write("\n")
        holder.stdin.close()
        holder.wait(timeout=30)
    # the holder has gone (its lock with it): the lock is taken and this process's pid written,
    # and the run goes on to read its config (which this one lacks)
    with pytest.raises(Exception) as e:
        run(cfg)
    assert not isinstance(e.value, RunInUseError)
    assert (folder / LOCK).read_text() == str(os.getpid())
    # and released again once run() returns or raises
    import fcntl

    with open(folder / LOCK, "a+") as f:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
