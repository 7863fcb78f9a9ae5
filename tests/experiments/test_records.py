"""Run records: a finished run's metrics kept beside the tables stand in for its lost folder."""

import json
from pathlib import Path

import numpy as np

from omegaconf import OmegaConf

from densephys.experiments import ExperimentError, RunResult
from densephys.experiments.records import keep_product, product_key, read_record, record_path, run_product, write_record
from densephys.experiments.runner import _compose_run, _train_or_reuse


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
    assert "is of another config (model.memory: 'warp' there, 'evidence' asked): not used" in out
    assert "(probe.C: 0.5 there, 1.0 asked)" in out and "(train.epochs: 3 there, 1 asked)" in out
    rec = json.loads(path.read_text())
    rec["metrics"]["probe"] = None
    path.write_text(json.dumps(rec))
    assert read_record(records, r.cfg) is None


def test_an_experiments_products_travel_in_the_record_and_gate_its_use(tmp_path, capsys):
    """Numbers an experiment computed from the model (``record_products``) are kept in the run
    record; a record without them for today's settings is not taken; rewriting a record from a
    run folder's metrics keeps them, unless the config changed."""
    import pytest

    over, r = _fake_run(tmp_path)
    records = tmp_path / "rec"
    exp = OmegaConf.create({"name": "mine", "svm_C": 1.0, "pixels": 100, "record_products": ["svm_C", "pixels"]})
    key = product_key(exp)
    assert key == {"experiment": "mine", "settings": {"svm_C": 1.0, "pixels": 100}}
    assert product_key(OmegaConf.create({"name": "plain"})) is None
    with pytest.raises(ExperimentError, match=r"record_products names \['nope'\]"):
        product_key(OmegaConf.create({"name": "bad", "record_products": ["nope"]}))
    write_record(records, r)
    assert read_record(records, r.cfg) is not None and read_record(records, r.cfg, key) is None
    assert "has no mine numbers for the settings {'svm_C': 1.0, 'pixels': 100}: not used" in capsys.readouterr().out
    assert run_product(exp, r) is None
    kept = keep_product(exp, r, {"accuracy": np.float64(0.75), "points": np.arange(3)})
    assert kept == {"accuracy": 0.75, "points": [0, 1, 2]} and run_product(exp, r) == kept
    write_record(records, r)
    got = _train_or_reuse("slide", "densephysnet", 0, over, train=False, records=records, product=key)
    assert got is not None and got.record is not None and run_product(exp, got) == kept
    other = OmegaConf.merge(exp, {"pixels": 50})
    assert read_record(records, r.cfg, product_key(other)) is None and run_product(other, got) is None
    assert "(it has them for {'svm_C': 1.0, 'pixels': 100})" in capsys.readouterr().out
    # another experiment rewrites the record from the folder's metrics (no products): they stay
    plain = RunResult(r.env, r.model, r.seed, r.folder, {k: v for k, v in r.metrics.items() if k != "products"},
                      r.cfg, 1.0, True)
    write_record(records, plain)
    assert read_record(records, r.cfg, key)["products"]["mine"]["value"] == kept
    # a run of another config under the same name: the old products go
    path = record_path(records, r.cfg)
    rec = json.loads(path.read_text())
    rec["metrics"]["config"]["probe"]["C"] = 0.5
    path.write_text(json.dumps(rec))
    write_record(records, plain)
    assert "products" not in json.loads(path.read_text())["metrics"]


def test_code_hash_ignores_documentation_and_training_code(tmp_path):
    """The trial caches' code key: a docstring, a comment or the training code leaves it, a change
    to code a trial runs moves it."""
    import importlib
    import shutil

    from densephys.experiments import records

    fake = tmp_path / "densephys"
    shutil.copytree(Path(importlib.import_module("densephys").__file__).resolve().parent, fake,
                    ignore=shutil.ignore_patterns("__pycache__"))
    roots = {"densephys": fake}
    base = records._code_hash(roots)
    probes, pipeline = fake / "analysis" / "probes.py", fake / "training" / "pipeline.py"
    src = probes.read_text()
    probes.write_text(src.replace('"""', '"""Edited. ', 1) + "\n# a comment\n")
    assert records._code_hash(roots) == base
    pipeline.write_text(pipeline.read_text() + "\nX = 1\n")
    assert records._code_hash(roots) == base
    probes.write_text(src + "\nX = 1\n")
    assert records._code_hash(roots) != base
    assert records._semantic_source(b'def f():\n    "doc"\n    return 1\n') == \
        records._semantic_source(b"def f():  # note\n    return 1\n")
    assert records._semantic_source(b"def f():\n    return 1\n") != records._semantic_source(b"def f():\n    return 2\n")


def test_no_code_a_trial_runs_imports_a_module_the_code_hash_leaves_out():
    """An excluded module must not be one a trial can run: no module the hash covers imports the
    excluded analysis and app modules (else editing them would leave a stale cache valid)."""
    import ast
    import importlib

    from densephys.experiments import records

    root = Path(importlib.import_module("densephys").__file__).resolve().parent
    excluded = {"densephys.analysis.diagnostics", "densephys.analysis.accumulation", "densephys.diagnose"}
    for f in root.rglob("*.py"):
        rel = f.relative_to(root).as_posix()
        if rel.startswith(records._TRIAL_CODE_EXCLUDED):
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not set(names) & excluded, f"{rel} imports {set(names) & excluded}"
