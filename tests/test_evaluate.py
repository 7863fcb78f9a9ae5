"""densephys.evaluate: each experiment end to end at scale=smoke, reuse of finished runs, overrides."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from densephys.evaluate import ExperimentError, main, mean_std, run_experiment, split_overrides


def test_split_overrides_routes_experiment_keys():
    exp, runs = split_overrides(["experiment=ablation", "experiment.seeds=[0]", "scale=smoke", "train.epochs=1",
                                 "+train.foo=1"])
    assert exp == ["experiment=ablation", "experiment.seeds=[0]"]
    assert runs == ["scale=smoke", "train.epochs=1", "+train.foo=1"]
    for reserved in ("env=slide", "model=forward", "train.seed=3"):
        with pytest.raises(ExperimentError, match=reserved.split("=")[0]):
            split_overrides([reserved])


def test_mean_std():
    assert mean_std([1.0, 3.0]) == {"mean": 2.0, "std": pytest.approx(math.sqrt(2)), "n": 2}
    assert mean_std([2.0]) == {"mean": 2.0, "std": 0.0, "n": 1}
    assert mean_std([None, float("nan")])["n"] == 0


def test_bad_command_lines_fail_naming_the_problem(tmp_path, capsys):
    assert main(["experiment=nonesuch"]) == 2
    assert "nonesuch" in capsys.readouterr().err
    assert main(["experiment=decoding", "experiment.seedz=[0]"]) == 2
    assert "seedz" in capsys.readouterr().err
    assert main(["experiment=decoding", "env=slide"]) == 2
    assert "env" in capsys.readouterr().err
    assert main(["experiment=decoding", "experiment.seeds=[]", f"run_dir={tmp_path}"]) == 2
    assert "seeds" in capsys.readouterr().err
    assert main(["experiment=decoding", "experiment.jobs=0", f"run_dir={tmp_path}"]) == 2
    assert "experiment.jobs=0" in capsys.readouterr().err


@pytest.fixture(scope="module")
def smoke_dirs(tmp_path_factory):
    base = tmp_path_factory.mktemp("evaluate")
    return {"base": base, "common": [
        "scale=smoke", f"data_dir={base / 'data'}", f"run_dir={base / 'runs'}", "workers=1",
        "train.progress=false", "logger.mode=disabled", f"experiment.results_dir={base / 'results'}",
    ]}


def test_decoding_end_to_end_and_reuse(smoke_dirs):
    over = ["experiment=decoding", "experiment.seeds=[0,1]", *smoke_dirs["common"]]
    res = run_experiment(over)
    out = smoke_dirs["base"] / "results" / "smoke"
    md = (out / "decoding.md").read_text()
    for label in ("DensePhysNet (R_p)", "R_v (no interaction)", "forward model", "inverse model",
                  "Push-Net-style LSTM", "random", "predict the middle", "3.81", "4.67"):
        assert label in md, label
    assert (out / "decoding_d_err_per_step.png").stat().st_size > 1000
    saved = json.loads((out / "decoding.json").read_text())
    rows = {r["name"]: r for r in saved["tables"]["rows"]}
    # each row is the mean of its runs' own metrics.json values, recomputed here from the run folders
    run_root = smoke_dirs["base"] / "runs" / "slide_collide-smoke"
    for name, model, rep in (("densephysnet", "densephysnet", "R_p"), ("R_v", "densephysnet", "R_v"),
                             ("forward", "forward", "R_p"), ("inverse", "inverse", "R_p"), ("pushnet", "pushnet", "R_p")):
        metrics = [json.loads(f.read_text()) for f in sorted(run_root.glob(f"{model}-e*-s*/metrics.json"))]
        assert len(metrics) == 2, (model, list(run_root.iterdir()))
        for prop in ("friction", "mass"):
            values = [m["probe"]["last_step"][rep][prop]["d_err"] for m in metrics]
            ms = rows[name][prop]
            assert ms["n"] == 2 and ms["mean"] == pytest.approx(np.mean(values)), (name, prop, ms, values)
            ridge = [m["probe"]["last_step"][rep][prop]["ridge_abs_bin_error"] for m in metrics]
            assert rows[name]["ridge"][prop]["mean"] == pytest.approx(np.mean(ridge)), (name, prop)
    assert rows["random"]["friction"]["mean"] == pytest.approx(9.989, abs=1e-3)
    assert rows["middle"]["mass"]["mean"] == pytest.approx(7.5)
    # the ridge column's middle row: the constant middle guess on the test labels, as each run's probe scored it
    test_middle = metrics[0]["probe"]["last_step"]["R_p"]["mass"]["middle"]
    assert rows["middle"]["ridge"]["mass"]["mean"] == pytest.approx(test_middle)
    assert "ridge read-out" in md and f"{np.mean(ridge):.2f}" in md
    assert 0 <= rows["oracle"]["friction"]["mean"] <= 29 and "exact-motion oracle" in md
    # per-step curves: one value per step, for every model
    steps = 3
    for model in ("densephysnet", "forward", "inverse", "pushnet"):
        assert len(saved["tables"]["curves"][model]["friction"]) == steps
    assert len(res["runs"]) == 8 and not any(r["reused"] for r in res["runs"])
    # rerun: every run is reused, the tables are the same
    again = run_experiment(over)
    assert all(r["reused"] for r in again["runs"])
    assert again["tables"]["rows"] == res["tables"]["rows"]
    # a third seed asked for without training: left out, and the table says n=2
    partial = run_experiment([*over, "experiment.seeds=[0,1,2]", "experiment.train_missing=false"])
    assert len(partial["missing"]) == 4 and {m["seed"] for m in partial["missing"]} == {2}
    md = (out / "decoding.md").read_text()
    assert "(n=2)" in md and "not finished yet" in md
    assert not (smoke_dirs["base"] / "runs" / "slide_collide-smoke" / "densephysnet-e1-s2").exists()
    # a changed probe config re-runs the probe only (same step count); a changed training
    # config is refused, naming the key, instead of reusing or resuming the run
    folder = smoke_dirs["base"] / "runs" / "slide_collide-smoke" / "inverse-e1-s0"
    before = json.loads((folder / "metrics.json").read_text())
    reprobed = run_experiment([*over, "experiment.seeds=[0]", "probe.C=0.5"])
    after = json.loads((folder / "metrics.json").read_text())
    assert not any(r["reused"] for r in reprobed["runs"])
    assert after["config"]["probe"]["C"] == 0.5 and after["global_step"] == before["global_step"]
    assert after["timings_s"]["train"] < before["timings_s"]["train"] / 2 + 1
    with pytest.raises(ExperimentError, match=r"train\.lr.*another run_dir"):
        run_experiment([*over, "experiment.seeds=[0]", "train.lr=0.01"])
    # back to the default probe (the ablation test below reuses these runs)
    restored = run_experiment([*over, "experiment.seeds=[0]"])
    assert not any(r["reused"] for r in restored["runs"])
    assert json.loads((folder / "metrics.json").read_text())["config"]["probe"]["C"] == 1.0


def test_each_run_record_is_written_as_its_run_finishes(smoke_dirs, monkeypatch):
    # a stop (or a failure) in a later run or in the analysis must not lose the runs finished before it
    import shutil

    from densephys.experiments import runner

    records = smoke_dirs["base"] / "results" / "smoke" / "runs"
    shutil.rmtree(records, ignore_errors=True)
    real, calls = runner._train_or_reuse, []

    def stops_at_the_third(*args, **kwargs):
        calls.append(args[:3])
        if len(calls) == 3:
            raise RuntimeError("stopped")
        return real(*args, **kwargs)

    monkeypatch.setattr(runner, "_train_or_reuse", stops_at_the_third)
    with pytest.raises(RuntimeError, match="stopped"):
        run_experiment(["experiment=decoding", "experiment.seeds=[0]", *smoke_dirs["common"]])
    written = sorted(p.name for p in (records / "slide_collide-smoke").glob("*.json"))
    assert [c[1] for c in calls[:2]] == ["densephysnet", "forward"]
    assert written == ["densephysnet-e1-s0.json", "forward-e1-s0.json"]


def test_trial_cache_round_trip_and_key(tmp_path):
    from densephys.experiments.records import TrialCache

    path = tmp_path / "trials.pt"
    c = TrialCache(path, {"a": 1})
    c.put(0, {"x": np.arange(3)})
    c.put(2, {"x": 5})
    again = TrialCache(path, {"a": 1})
    assert sorted(again.records) == [0, 2] and 1 not in again and again[2] == {"x": 5}
    assert np.array_equal(again[0]["x"], np.arange(3))
    assert TrialCache(path, {"a": 2}).records == {}  # other settings, runs or code: nothing reused
    assert TrialCache(None, {"a": 1}).records == {}
    path.write_bytes(b"torn")
    assert TrialCache(path, {"a": 1}).records == {}


def test_planning_end_to_end(smoke_dirs, monkeypatch):
    # the decoding runs of seed 0 are reused; every planner plans in every trial and step count
    over = ["experiment=planning", "experiment.seeds=[0]", *smoke_dirs["common"]]
    res = run_experiment(over)
    assert all(r["reused"] for r in res["runs"])
    t = res["tables"]
    rows = t["rows"]
    names = {r["name"] for r in rows}
    assert names == {"densephysnet", "forward", "inverse", "pushnet", "true_physics", "prior"}
    assert {(r["family"], r["steps"]) for r in rows} == {(f, s) for f in ("common", "uncommon") for s in (0, 1)}
    for r in rows:
        assert set(r) >= {"name", "family", "steps", "error_m", "relative"}
        assert r["error_m"]["n"] == 1 and r["error_m"]["mean"] >= 0
        # relative = error / the mean target distance of the same trials
        d = t["mean_target_distance_m"][r["family"]]
        assert 0 < d <= t["radius_m"]
    at = {(r["name"], r["family"], r["steps"]): r["error_m"]["mean"] for r in rows}
    # the true-physics reference simulates exactly what is executed: no planner beats it
    for fam in ("common", "uncommon"):
        for s in (0, 1):
            assert at["true_physics", fam, s] <= min(v for (n, f, st), v in at.items() if f == fam and st == s) + 1e-9
    assert 0.03 < t["radius_m"] < 0.2 and t["radius_measured"]["n"] == 2
    out = smoke_dirs["base"] / "results" / "smoke"
    md = (out / "planning.md").read_text()
    assert "true physics (reference)" in md and "0.167" in md and "## Targets" in md
    assert (out / "planning.png").stat().st_size > 1000
    assert (out / "planning_demo_common_0.png").stat().st_size > 1000

    # a rerun resumes from the trial cache: the dropped trial alone is recomputed, and the tables are the same
    import torch

    from densephys.experiments import planning

    cache = smoke_dirs["base"] / "runs" / "experiments" / "planning-smoke" / "trials-common.pt"
    blob = torch.load(cache, weights_only=False)
    assert sorted(blob["records"]) == [0, 1]
    del blob["records"][1]
    torch.save(blob, cache)
    seeds, real = [], planning._trial
    monkeypatch.setattr(planning, "_trial", lambda *a, **k: seeds.append(a[4]) or real(*a, **k))
    again = run_experiment(over)
    assert seeds == [1001]  # experiment.seed + 1: trial 1 of the common family; the uncommon ones all reused
    assert again["tables"]["rows"] == rows and again["tables"]["skipped_trials"] == t["skipped_trials"]
    seeds.clear()
    run_experiment([*over, "experiment.reuse_trials=false"])
    assert seeds == [1000, 1001, 1000, 1001]


def test_novel_task_end_to_end(smoke_dirs, monkeypatch):
    # reuses the decoding runs; trains the slide-only DensePhysNet of the smoke scale
    over = ["experiment=novel_task", "experiment.seeds=[0]", *smoke_dirs["common"]]
    res = run_experiment(over)
    t = res["tables"]
    rows = {r["name"]: r for r in t["rows"]}
    assert set(rows) == {"densephysnet", "densephysnet_argmax", "densephysnet_slide", "inverse", "pushnet",
                         "true_properties", "prior"}
    for r in rows.values():
        assert r["error_m"]["n"] == 1 and r["error_m"]["mean"] >= 0
    # the search with the true properties executes what it simulated: nothing beats it by more than noise
    assert rows["true_properties"]["error_m"]["mean"] <= min(r["error_m"]["mean"] for r in rows.values()) + 1e-3
    near, far = t["target_range_m"]
    assert 0 <= near < far < 0.5 and t["target_range_measured"] == [near, far]
    assert t["search_ms_mean"] < 2000
    # with the same seeds, the paired gap's mean is the difference of the rows' means
    for other in ("densephysnet_slide", "inverse", "pushnet", "prior", "true_properties"):
        g = t["paired_gaps_m"][other]
        assert g["seeds"] == [0] and g["trials"] == 2
        assert g["mean"] == pytest.approx(rows[other]["error_m"]["mean"] - rows["densephysnet"]["error_m"]["mean"])
    md = (smoke_dirs["base"] / "results" / "smoke" / "novel_task.md").read_text()
    assert "true properties (reference)" in md and "## Targets" in md and "![novel_task](novel_task.png)" in md
    assert (smoke_dirs["base"] / "results" / "smoke" / "novel_task.png").stat().st_size > 1000

    # a rerun takes every trial from the trial cache: nothing is explored or searched again
    from densephys.experiments import novel_task

    def no_trial(*a, **k):
        raise AssertionError("the novel task recomputed a cached trial")

    monkeypatch.setattr(novel_task, "_trial", no_trial)
    assert run_experiment(over)["tables"]["rows"] == t["rows"]
    monkeypatch.undo()
    # a machine without the run folders: the four runs' trials come from their run records; only
    # the references are explored and searched again, and the table is the same
    base = smoke_dirs["base"]
    record = json.loads((base / "results" / "smoke" / "runs" / "slide-smoke" / "densephysnet-e1-s0.json").read_text())
    kept = record["metrics"]["products"]["novel_task"]["value"]
    assert len(kept["errors"]["densephysnet_slide"]) == 2 and len(kept["decoded"]) == 2
    again = run_experiment([*over, f"run_dir={base / 'elsewhere'}"])
    assert [r["reused"] for r in again["runs"]] == ["record"] * 4
    assert again["tables"]["rows"] == t["rows"]
    assert again["tables"]["decoded_mean_abs_error"] == t["decoded_mean_abs_error"]


def test_objects_end_to_end(smoke_dirs):
    res = run_experiment(["experiment=objects", "experiment.seeds=[0]", *smoke_dirs["common"]])
    rows = {r["objects"]: r for r in res["tables"]["rows"]}
    assert set(rows) == {2, 3, 4}
    for k, r in rows.items():
        for prop in ("friction", "mass"):
            assert r[prop]["n"] == 1 and 0 <= r[prop]["mean"] <= 29
        assert r["paper"]["friction"] is not None
    data = smoke_dirs["base"] / "data" / "two_objects-smoke"
    for k in (3, 4):  # collected with k objects on novel shapes
        meta = json.loads((data / f"test_{k}objects" / "densephys_dataset.json").read_text())
        assert meta["task"]["num_objects"] == k and meta["task"]["shape_split"] == "test"
    md = (smoke_dirs["base"] / "results" / "smoke" / "objects.md").read_text()
    assert "4.59" in md and "1 (decoding experiment" in md
    assert (smoke_dirs["base"] / "results" / "smoke" / "objects.png").stat().st_size > 1000
    # a machine without the run folder: its D_err per count comes from its run record
    again = run_experiment(["experiment=objects", "experiment.seeds=[0]", *smoke_dirs["common"],
                            f"run_dir={smoke_dirs['base'] / 'elsewhere'}"])
    assert [r["reused"] for r in again["runs"]] == ["record"]
    assert again["tables"]["rows"] == res["tables"]["rows"]


def test_ablation_end_to_end(smoke_dirs):
    # two training processes at once: the 4 new runs train in subprocesses (datasets collected first)
    res = run_experiment(["experiment=ablation", "experiment.seeds=[0]", "experiment.jobs=2", *smoke_dirs["common"]])
    for r in res["runs"]:
        if r["env"] not in ("slide_collide", "slide"):  # slide: trained by the novel-task test above
            assert not r["reused"] and "done in" in (Path(r["folder"]) / "train.log").read_text()
    rows = {r["name"]: r for r in res["tables"]["rows"]}
    assert set(rows) == {"slow_push", "slide", "collide", "slow_push_collide", "slide_collide"}
    md = (smoke_dirs["base"] / "results" / "smoke" / "ablation.md").read_text()
    assert "sliding + collision" in md and "8.87" in md and "## Targets" in md
    assert all(0 <= r["oracle"]["mass"] <= 29 for r in rows.values()) and "exact-motion oracle" in md
    # the slide_collide DensePhysNet run of the decoding experiment is reused, and so is the slide
    # run that the novel-task experiment trained
    assert [r["reused"] for r in res["runs"] if r["env"] in ("slide_collide", "slide")] == [True, True]

    # every run left its record beside the tables; with its folder gone (a new machine), the
    # ablation takes the run from its record, trains nothing and gives the same row
    records = smoke_dirs["base"] / "results" / "smoke" / "runs"
    assert {p.relative_to(records).as_posix() for p in records.rglob("*.json")} >= {
        f"{e}-smoke/densephysnet-e1-s0.json" for e in rows}
    # (its datasets gone too: the exact-motion oracle is kept in the record, nothing is collected)
    folder = Path(next(r["folder"] for r in res["runs"] if r["env"] == "collide"))
    data = smoke_dirs["base"] / "data" / "collide-smoke"
    assert json.loads((records / "collide-smoke" / "densephysnet-e1-s0.json").read_text())[
        "metrics"]["products"]["motion_oracle"]["value"] == rows["collide"]["oracle"]
    for path in (folder, data):
        path.rename(path.with_name(path.name + "-moved"))
    try:
        again = run_experiment(["experiment=ablation", "experiment.seeds=[0]", "experiment.train_missing=false",
                                *smoke_dirs["common"]])
        assert not data.exists()
    finally:
        for path in (folder, data):
            path.with_name(path.name + "-moved").rename(path)
    by_env = {r["env"]: r for r in again["runs"]}
    assert by_env["collide"]["reused"] == "record" and by_env["slide"]["reused"] is True and not again["missing"]
    assert {r["name"]: r for r in again["tables"]["rows"]}["collide"] == rows["collide"]
    assert "| record |" in (smoke_dirs["base"] / "results" / "smoke" / "ablation.md").read_text()


def test_materials_end_to_end(smoke_dirs):
    res = run_experiment(["experiment=materials", "experiment.seeds=[0]", "logger.mode=offline",
                          *smoke_dirs["common"][:-2], f"experiment.results_dir={smoke_dirs['base'] / 'results'}"])
    rows = {r["name"]: r for r in res["tables"]["rows"]}
    assert set(rows) == {"R_v", "R_p_slide", "R_p_slide_collide"}
    for r in rows.values():
        assert 0.0 <= r["accuracy"]["mean"] <= 1.0
        assert r["per_seed"][0]["train_pixels"] > 0 and r["per_seed"][0]["test_pixels"] > 0
    # the majority-class rate of each env's test sequences, measured (one number per env, not per run)
    by_env = res["tables"]["majority_by_env"]
    assert set(by_env) == {"materials", "materials_slide"} and res["tables"]["majority"] == by_env["materials"]
    assert 1 / 3 <= by_env["materials"] <= 1
    majority_line = next(ln for ln in (smoke_dirs["base"] / "results" / "smoke" / "materials.md").read_text().splitlines()
                         if ln.startswith("| majority class"))
    assert f"{by_env['materials'] * 100:.1f}% (materials)" in majority_line and "(n=" not in majority_line
    # OpenCV silhouettes agree with the simulator's segmentation
    assert res["tables"]["silhouette_iou"]["mean"] > 0.6
    out = smoke_dirs["base"] / "results" / "smoke"
    assert (out / "materials_tsne.png").stat().st_size > 1000
    assert "88%" in (out / "materials.md").read_text()
    # the exact-motion oracle beside the learned R_p rows (not for R_v)
    for name in ("R_p_slide", "R_p_slide_collide"):
        assert 0.0 <= rows[name]["oracle"]["linear_svm_accuracy"] <= 1.0
    assert rows["R_v"]["oracle"] is None and "exact-motion oracle" in (out / "materials.md").read_text()
    # the offline wandb run of the experiment
    assert list((smoke_dirs["base"] / "runs" / "experiments" / "materials-smoke" / "wandb").glob("offline-run-*"))
    # a machine without the run folders: the run records stand in, with the numbers kept in them
    # (the SVM accuracies, the t-SNE points, the oracle); the same tables and figure come back
    base = smoke_dirs["base"]
    elsewhere = ["experiment=materials", "experiment.seeds=[0]", "logger.mode=disabled", *smoke_dirs["common"][:-2],
                 f"run_dir={base / 'elsewhere'}", f"experiment.results_dir={base / 'results'}"]
    (out / "materials_tsne.png").unlink()
    again = run_experiment(elsewhere)
    assert [r["reused"] for r in again["runs"]] == ["record", "record"]
    assert again["tables"] == res["tables"]
    assert (out / "materials_tsne.png").stat().st_size > 1000
    assert not (base / "elsewhere" / "materials-smoke").exists()
    record = json.loads((out / "runs" / "materials-smoke" / "densephysnet-e1-s0.json").read_text())
    kept = record["metrics"]["products"]["materials"]
    assert kept["key"]["settings"]["test_pixels"] == 100 and kept["value"]["numbers"]["R_p"]["accuracy"] == \
        rows["R_p_slide_collide"]["accuracy"]["mean"]
    # other SVM settings: the records hold no numbers for them, so there is nothing to take
    with pytest.raises(ExperimentError, match="no finished runs"):
        run_experiment([*elsewhere, "experiment.test_pixels=50", "experiment.train_missing=false"])


def test_separation_of_means():
    from densephys.experiments.tables import separation as _separation

    a = {"mean": 5.0, "std": 0.1, "n": 3}
    assert "below by more than 2 standard errors" in _separation(a, {"mean": 6.0, "std": 0.1, "n": 3})
    assert "within 2 standard errors" in _separation(a, {"mean": 5.1, "std": 0.5, "n": 3})
    assert "within 2 standard errors" in _separation(a, {"mean": 4.9, "std": 0.5, "n": 3})
    # a clearly higher mean is not "less than 2 standard errors" away: it is above by more
    assert "above by more than 2 standard errors" in _separation(a, {"mean": 4.0, "std": 0.1, "n": 3})
    assert "spread unknown" in _separation(a, {"mean": 6.0, "std": 0.0, "n": 1})
