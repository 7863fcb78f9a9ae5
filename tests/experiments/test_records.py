"""Run records: a finished run's metrics kept beside the tables stand in for its lost folder."""

import json

from omegaconf import OmegaConf

from densephys.experiments.suite import (
    RunResult, _compose_run, _train_or_reuse, read_record, record_path, write_record,
)


def _fake_run(tmp_path, seed=0):
    over = ["scale=smoke", f"run_dir={tmp_path / 'runs'}", f"data_dir={tmp_path / 'data'}"]
    cfg = _compose_run("slide", "densephysnet", seed, over)
    metrics = {"epochs": int(cfg.train.epochs), "config": OmegaConf.to_container(cfg, resolve=True),
               "probe": {"last_step": {"R_p": {"friction": {"d_err": 4.25}, "mass": {"d_err": 9.5}}}}}
    return over, RunResult("slide", "densephysnet", seed, tmp_path / "runs" / "gone", metrics, cfg, 1.0, False)


def test_a_record_stands_in_for_a_missing_run_folder(tmp_path):
    over, r = _fake_run(tmp_path)
    records = tmp_path / "results" / "smoke" / "runs"
    path = write_record(records, r)
    assert path == records / "slide-smoke" / "densephysnet-e1-s0.json" == record_path(records, r.cfg)
    got = _train_or_reuse("slide", "densephysnet", 0, over, train=False, records=records)
    assert got is not None and got.record == path and got.reused
    assert got.metrics["probe"]["last_step"]["R_p"]["friction"]["d_err"] == 4.25
    # without records (an experiment that needs the checkpoint) the run is missing
    assert _train_or_reuse("slide", "densephysnet", 0, over, train=False) is None
    # another seed has no record
    assert _train_or_reuse("slide", "densephysnet", 1, over, train=False, records=records) is None


def test_a_record_of_another_config_is_not_used(tmp_path, capsys):
    over, r = _fake_run(tmp_path)
    records = tmp_path / "rec"
    path = write_record(records, r)
    assert read_record(records, r.cfg) is not None
    # only non-semantic keys differ (threads, progress, run_dir): still the same run
    other_place = _compose_run("slide", "densephysnet", 0, [*over[:1], "run_dir=/elsewhere", "train.num_threads=1",
                                                            "train.progress=false", over[2]])
    assert read_record(records, other_place) is not None
    for change in (lambda c: c["model"].__setitem__("memory", "warp"), lambda c: c["probe"].__setitem__("C", 0.5),
                   lambda c: c["train"].__setitem__("epochs", 3)):
        rec = json.loads(path.read_text())
        change(rec["metrics"]["config"])
        path.write_text(json.dumps(rec))
        assert read_record(records, r.cfg) is None
        write_record(records, r)
    out = capsys.readouterr().out
    assert "is of another config (model.memory: 'warp' there, 'warp_mean' asked): not used" in out
    assert "(probe.C: 0.5 there, 1.0 asked)" in out and "(train.epochs: 3 there, 1 asked)" in out
    rec = json.loads(path.read_text())
    rec["metrics"]["probe"] = None
    path.write_text(json.dumps(rec))
    assert read_record(records, r.cfg) is None
