"""Any materials run folder scored as the materials experiment scores its own runs (issue 37's
estimated-flow runs: ``scripts/materials_accuracy.py``), its numbers kept in its run record."""

import json

import pytest
from omegaconf import OmegaConf

from densephys.compose import compose
from densephys.experiments import ExperimentError
from densephys.experiments import materials as M
from densephys.experiments.records import product_key
from densephys.experiments.runner import _compose_run


def _folder(tmp_path, env="materials", data_dir="data/estimated", name="materials-smoke/densephysnet-estflow-e1-s0"):
    cfg = _compose_run(env, "densephysnet", 0, ["scale=smoke", f"run_dir={tmp_path / 'runs'}", f"data_dir={data_dir}",
                                                f"run_name={name}"])
    folder = tmp_path / "runs" / name
    folder.mkdir(parents=True)
    metrics = {"run_name": name, "epochs": 1, "config": OmegaConf.to_container(cfg, resolve=True),
               "probe": {"last_step": {}}, "val": {"epe": 2.0}}
    (folder / "metrics.json").write_text(json.dumps(metrics))
    return folder


def _exp(tmp_path):
    return compose("evaluate", ["experiment=materials", f"experiment.results_dir={tmp_path / 'results'}"]).experiment


def test_a_run_folder_is_scored_on_its_own_datasets_and_kept_in_its_record(tmp_path, monkeypatch):
    calls = []

    def probe(exp, res, rv_too, seed):
        calls.append((str(res.cfg.data_dir), res.env, rv_too, seed))
        return {"numbers": {"R_p": {"accuracy": 0.5, "accuracy_all_pixels": 0.4, "all_test_pixels": 9}}, "tsne": {},
                "oracle": None}

    monkeypatch.setattr(M, "_material_probe", probe)
    folder, exp = _folder(tmp_path), _exp(tmp_path)
    r = M.materials_of_folder(folder, exp)
    assert calls == [("data/estimated", "materials", True, 0)]  # the run's own data_dir: the imported datasets
    record = tmp_path / "results" / "smoke" / "runs" / "materials-smoke" / "densephysnet-estflow-e1-s0.json"
    kept = json.loads(record.read_text())["metrics"]["products"]["materials"]
    assert kept == {"key": product_key(exp), "value": r.metrics["products"]["materials"]["value"]}
    assert kept["value"]["numbers"]["R_p"]["accuracy"] == 0.5 and json.loads(record.read_text())["folder"] == str(folder)
    M.materials_of_folder(folder, exp)  # kept: not computed again
    assert len(calls) == 1
    M.materials_of_folder(folder, compose("evaluate", ["experiment=materials", "experiment.test_pixels=50",
                                                       f"experiment.results_dir={tmp_path / 'results'}"]).experiment)
    assert len(calls) == 2  # other settings: computed again


def test_a_run_scored_on_another_data_dir_reads_that_data_and_keeps_no_record(tmp_path, monkeypatch):
    from densephys.data.reader import META_FILE

    calls = []

    def probe(exp, res, rv_too, seed, figures=True):
        calls.append((str(res.cfg.data_dir), str(res.folder), rv_too, seed, figures))
        return {"numbers": {"R_p": {"accuracy": 0.25}, "majority": 0.4}, "tsne": {"R_p": []}, "oracle": None}

    monkeypatch.setattr(M, "_material_probe", probe)
    folder, exp = _folder(tmp_path, data_dir="data"), _exp(tmp_path)
    kinect = tmp_path / "kinect"
    with pytest.raises(FileNotFoundError, match=f"data_dir={kinect}: no train dataset"):
        M.materials_on_data(folder, exp, kinect)
    for split in ("train", "test"):
        (kinect / "materials-smoke" / split).mkdir(parents=True)
        (kinect / "materials-smoke" / split / META_FILE).write_text("{}")
    row = M.materials_on_data(folder, exp, kinect)
    assert calls == [(str(kinect), str(folder), True, 0, False)]  # that data, not the run's own; no t-SNE or oracle
    assert row == {"folder": str(folder), "data_dir": str(kinect), "numbers": {"R_p": {"accuracy": 0.25}, "majority": 0.4}}
    assert not (tmp_path / "results").exists()  # the run's record holds it on its own data only
    assert json.loads((folder / "metrics.json").read_text())["config"]["data_dir"] == "data"  # the folder untouched


def test_folders_that_cannot_be_scored_are_refused_by_name(tmp_path):
    exp = _exp(tmp_path)
    with pytest.raises(FileNotFoundError, match="no metrics.json"):
        M.materials_of_folder(tmp_path / "nothing", exp)
    folder = _folder(tmp_path, env="slide_collide", name="slide_collide-smoke/x")
    with pytest.raises(ExperimentError, match="env is 'slide_collide'; expected 'materials' or 'materials_slide'"):
        M.materials_of_folder(folder, exp)
    with pytest.raises(ExperimentError, match="env is 'slide_collide'"):
        M.materials_on_data(folder, exp, tmp_path)


def test_an_imported_dataset_has_no_exact_motion_oracle(tmp_path):
    from densephys.data.reader import META_FILE

    train = tmp_path / "data" / "materials-smoke" / "train"
    train.mkdir(parents=True)
    (train / META_FILE).write_text(json.dumps({"imported": {"path": "folders/materials-smoke/train"}}))
    cfg = _compose_run("materials", "densephysnet", 0, ["scale=smoke", f"data_dir={tmp_path / 'data'}"])
    res = M.RunResult("materials", "densephysnet", 0, tmp_path, {}, cfg, 0.0, True)
    assert M._material_oracle(_exp(tmp_path), res) is None  # not a linear SVM on NaN poses
