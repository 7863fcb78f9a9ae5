"""densephys.training.logger: the run logger (wandb behind a small interface). Unit tests: a
stand-in wandb run records what the logger hands it; one real offline run checks the folder layout."""

from __future__ import annotations

import string
import subprocess
import sys

import numpy as np
import pytest
from omegaconf import OmegaConf

from densephys.training.logger import LOGGER_MODES, RunLogger, make_logger, new_run_id


class _FakeRun:
    """Records the calls of the wandb run API the logger uses."""

    def __init__(self):
        self.logged: list[tuple[dict, int]] = []
        self.summary: dict = {}
        self.artifacts: list = []
        self.finished: list[int] = []
        self.dir = "/somewhere/wandb/run-x/files"

    def log(self, data, step):
        self.logged.append((data, step))

    def log_artifact(self, art):
        self.artifacts.append(art)

    def finish(self, exit_code):
        self.finished.append(exit_code)


def test_new_run_id_is_eight_lowercase_letters_or_digits_and_fresh():
    ids = {new_run_id() for _ in range(50)}
    assert len(ids) == 50  # 36^8 ids: a repeat in 50 draws is a broken generator
    allowed = set(string.ascii_lowercase + string.digits)
    assert all(len(i) == 8 and set(i) <= allowed for i in ids)


def test_disabled_logger_is_a_no_op_that_writes_nothing(tmp_path):
    folder = tmp_path / "run"
    logger = make_logger(OmegaConf.create({"mode": "disabled"}), folder, "abcd1234", {"a": 1}, name="r")
    assert isinstance(logger, RunLogger) and logger.mode == "disabled"
    assert not logger.enabled and logger.run_dir is None
    (tmp_path / "x.png").write_bytes(b"")
    results = [
        logger.log({"train/loss": 1.0}, step=1),
        logger.log_images({"flow": np.zeros((4, 4, 3))}, step=1),
        logger.log_table("t", ["a"], [[1]], step=1),
        logger.summary({"final/epe": 2.0}),
        logger.log_artifact(tmp_path / "x.png", "a/b"),
        logger.finish(exit_code=1),
    ]
    assert results == [None] * 6
    assert not folder.exists()  # not even the run folder is made
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.png"]


def test_disabled_logger_does_not_import_wandb(tmp_path):
    code = ("import sys; from omegaconf import OmegaConf; from densephys.training.logger import make_logger; "
            f"lg = make_logger(OmegaConf.create({{'mode': 'disabled'}}), {str(tmp_path)!r}, 'id', {{}}, name='r'); "
            "lg.log({'a': 1.0}, step=0); lg.finish(); print('wandb' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "False"


def test_an_unknown_mode_is_refused_naming_the_modes(tmp_path):
    assert LOGGER_MODES == ("offline", "online", "disabled")
    with pytest.raises(ValueError, match=r"logger.mode must be one of \('offline', 'online', 'disabled'\), "
                                         r"got 'ofline'"):
        make_logger(OmegaConf.create({"mode": "ofline"}), tmp_path, "id", {}, name="r")


def test_enabled_logger_hands_scalars_summary_and_finish_to_the_run():
    run = _FakeRun()
    logger = RunLogger("offline", run)
    assert logger.enabled and logger.run_dir == run.dir
    metrics = {"train/loss": 0.25}
    logger.log(metrics, step=np.int64(7))
    metrics["train/loss"] = 99.0  # the logger hands over a copy, not the caller's dict
    assert run.logged == [({"train/loss": 0.25}, 7)] and type(run.logged[0][1]) is int
    logger.summary({"final/epe": 2.5, "final/ratio": 0.3})
    assert run.summary == {"final/epe": 2.5, "final/ratio": 0.3}
    logger.finish(exit_code=1)
    logger.finish(exit_code=0)  # a second finish is a no-op
    assert run.finished == [1] and not logger.enabled
    logger.log({"late": 1.0}, step=8)
    assert len(run.logged) == 1


def test_log_images_turns_float_images_into_uint8_and_keeps_captions(monkeypatch, tmp_path):
    import wandb

    monkeypatch.setattr(wandb, "Image", lambda data, caption=None: ("image", data, caption))
    run = _FakeRun()
    logger = RunLogger("offline", run)
    img = np.array([[[-0.5, 0.0, 0.5], [1.0, 2.0, 0.25]]])  # [1, 2, 3]: out of range values clip
    raw = np.full((2, 2, 3), 7, dtype=np.uint8)
    logger.log_images({"f": img, "u": raw, "p": tmp_path / "x.png"}, step=3, captions={"f": "seq 0"})
    (out, step), = run.logged
    assert step == 3 and set(out) == {"f", "u", "p"}
    _, data, caption = out["f"]
    assert data.dtype == np.uint8 and caption == "seq 0"
    assert data.tolist() == [[[0, 0, 128], [255, 255, 64]]]  # clip to [0, 1], x 255, rounded
    assert np.array_equal(out["u"][1], raw) and out["u"][2] is None  # uint8 as it is
    assert out["p"][1] == str(tmp_path / "x.png")  # a PNG path is passed as a string


def test_log_artifact_replaces_slashes_in_the_name(monkeypatch, tmp_path):
    import wandb

    made = []

    class Artifact:
        def __init__(self, name, type, metadata):
            self.name, self.type, self.metadata, self.files = name, type, metadata, []
            made.append(self)

        def add_file(self, path):
            self.files.append(path)

    monkeypatch.setattr(wandb, "Artifact", Artifact)
    run = _FakeRun()
    RunLogger("offline", run).log_artifact(tmp_path / "checkpoint.pt", "slide_collide-cpu/densephysnet-e7-s0",
                                          metadata={"epoch": 7})
    (art,) = made
    assert (art.name, art.type, art.metadata) == ("slide_collide-cpu-densephysnet-e7-s0", "model", {"epoch": 7})
    assert art.files == [str(tmp_path / "checkpoint.pt")] and run.artifacts == [art]


def test_offline_logger_writes_an_offline_run_of_the_given_id_inside_the_run_folder(tmp_path, monkeypatch):
    from densephys.training import logger as logger_mod

    for var in ("WANDB_DATA_DIR", "WANDB_CACHE_DIR"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(logger_mod, "_SET_BY_US", set())
    folder = tmp_path / "env-cpu" / "model-e1-s0"
    cfg = OmegaConf.create({"mode": "offline", "project": "densephys-test", "entity": None, "group": None,
                            "tags": []})
    logger = make_logger(cfg, folder, "abcd1234", {"train": {"lr": 1e-3}}, name="env-cpu/model-e1-s0")
    try:
        assert logger.enabled and logger.mode == "offline"
        assert str(folder) in logger.run_dir
        import os

        assert os.environ["WANDB_DATA_DIR"] == str(folder / "wandb" / "data")
        assert os.environ["WANDB_CACHE_DIR"] == str(folder / "wandb" / "cache")
        logger.log({"train/loss": 0.5}, step=1)
        logger.summary({"final/epe": 1.0})
    finally:
        logger.finish()
    runs = list((folder / "wandb").glob("offline-run-*-abcd1234"))
    assert len(runs) == 1 and (runs[0] / "run-abcd1234.wandb").is_file()
