"""experiment=exploration end to end at scale=smoke (one object, 2 steps): the four rows and the
extra one, the table and figure, resume from the trial cache; bad settings refused naming the field."""

import json

import numpy as np
import pytest

from densephys.analysis.observer import Belief


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    base = tmp_path_factory.mktemp("exploration")
    over = ["experiment=exploration", "experiment.seeds=[0]", "experiment.by_scale.smoke.objects=1", "scale=smoke",
            f"data_dir={base / 'data'}", f"run_dir={base / 'runs'}", "workers=1", "train.progress=false",
            "train.num_threads=1", "logger.mode=disabled", f"experiment.results_dir={base / 'results'}"]
    return base, over


def test_the_experiment_runs_end_to_end_writes_its_table_and_resumes(smoke, monkeypatch):
    from densephys.experiments import exploration as X
    from densephys.experiments.runner import run_experiment

    base, over = smoke
    res = run_experiment(over)
    t = res["tables"]
    assert t["trials"] == 1 and t["steps"] == 2 and set(t["rows"]) == set(X.ROWS)
    out = base / "results" / "smoke"
    for ext in ("md", "json", "png"):
        assert (out / f"exploration.{ext}").stat().st_size > 500
    md = (out / "exploration.md").read_text()
    for label in X.LABELS.values():
        assert label in md
    assert "## Targets" in md and "novel task" in md
    assert json.loads((out / "exploration.json").read_text())["tables"]["rows"] == json.loads(json.dumps(t["rows"]))
    for r in t["rows"].values():
        d = np.array(r["d_err_mean"])
        assert d.shape == (3, 2) and np.isfinite(d).all() and (d >= 0).all() and r["d_err_se"] is None
    # k = 0: the ideal observer's uniform prior; R_p's decoders read the same first frame on every exploration
    import torch

    rec = torch.load(base / "runs" / "experiments" / "exploration-smoke" / "trials-all.pt", weights_only=False)["records"][0]
    truth = (rec["truth"]["friction_bin"], rec["truth"]["mass_bin"])
    np.testing.assert_allclose(t["rows"]["random"]["d_err_mean"][0], Belief().d_err(*truth))
    assert t["rows"]["learned_random"]["d_err_mean"][0] == t["rows"]["learned_information"]["d_err_mean"][0]
    # the three explorations start from the same scene
    assert rec["random"]["poses"][0] == rec["information"]["poses"][0] == rec["information_learned"][0]["poses"][0]
    assert {d["reader"] for d in rec["downstream"]} == {"ideal", 0}
    assert {d["task"] for d in rec["downstream"]} == {"novel", "slide"}
    assert "slide to target" in md and t["slide_radius_m"] > 0.05

    def no_trial(*a, **k):
        raise AssertionError("a cached trial was recomputed")

    monkeypatch.setattr(X, "run_trial", no_trial)
    again = run_experiment(over)
    assert again["tables"]["rows"] == t["rows"] and again["runs"][0]["reused"]


@pytest.mark.parametrize("override, message", [
    ("experiment.candidates=0", "experiment.candidates=0: expected an integer >= 1"),
    ("experiment.samples=0", "experiment.samples=0: expected an integer >= 1"),
    ("experiment.steps=0", "experiment.steps=0: expected an integer >= 1"),
    ("experiment.objects=-1", "experiment.objects=-1: expected an integer >= 1"),
])
def test_bad_settings_are_refused_before_any_run_naming_the_field(tmp_path, override, message):
    from densephys.config import ConfigError
    from densephys.experiments.runner import run_experiment

    with pytest.raises(ConfigError, match=message):
        run_experiment(["experiment=exploration", override, "scale=smoke", f"run_dir={tmp_path}"])
    assert not any(tmp_path.iterdir())  # nothing trained


@pytest.mark.parametrize("by_scale, message", [
    ({"candidates": 0}, "experiment.candidates=0: expected an integer >= 1"),
    ({"samples": 0}, "experiment.samples=0"), ({"steps": 0}, "experiment.steps=0"),
    ({"stride": 30}, r"experiment.stride=30: observer.stride must be an integer in \[1, 29\]"),
])
def test_bad_per_scale_settings_are_refused_naming_the_field(by_scale, message):
    from omegaconf import OmegaConf

    from densephys.experiments import ExperimentError
    from densephys.experiments.exploration import _params

    exp = OmegaConf.create(dict(objects=3, steps=2, seed=0, candidates=2, samples=2, stride=2, downstream=False,
                                by_scale={"smoke": by_scale}))
    with pytest.raises(ExperimentError, match=message):
        _params(exp, "smoke")
    assert _params(exp, "cpu")["candidates"] == 2


@pytest.mark.parametrize("kind, only", [("random_collide", 1), ("information_collide", 1),
                                        ("random_slide", 0), ("information_slide", 0)])
def test_a_one_kind_exploration_acts_only_with_that_kind_and_is_read_every_step(env, kind, only):
    from densephys.experiments.exploration import explore

    p = {"steps": 2, "candidates": 6, "samples": 2, "stride": 29}
    rec = explore(env, kind, p, seed=3, learned={})
    assert [a["type"] for a in rec["actions"]] == [only, only]
    assert len(rec["readings"]["ideal"]["d_err"]) == 3


def test_an_unknown_exploration_kind_is_refused_naming_it(env):
    from densephys.experiments import ExperimentError
    from densephys.experiments.exploration import explore

    with pytest.raises(ExperimentError, match="exploration kind 'collide_only'"):
        explore(env, "collide_only", {"steps": 1, "candidates": 2, "samples": 2, "stride": 29}, seed=0, learned={})


def test_slide_to_target_scores_an_estimate_by_its_slide_executed_with_the_true_properties(env):
    from densephys.experiments.exploration import _Slides
    from densephys.policies.planners import prior_properties

    env.set_seed(5)
    env.reset()
    task = env.task
    phys = task.physics()
    truth = {"mass": float(phys["mass"][0]), "friction": float(phys["friction"][0])}
    target = _Slides(task, [0.0, 0.0]).true_ends[37]  # exactly where slide 37 leaves the object
    slides = _Slides(task, target)
    assert slides.error(None) == 0.0 and slides.error(truth) == 0.0  # a what-if restores the scene bit for bit
    assert slides.error(prior_properties()) >= 0.0
    # the true values passed explicitly (physics() reads them back as float32) move the ends by < 1 mm
    np.testing.assert_allclose(slides.ends(truth), slides.true_ends, atol=1e-3)


def test_an_observer_that_knows_friction_reads_it_exactly_from_the_start(env):
    from densephys.experiments.exploration import explore

    rec = explore(env, "random_collide", {"steps": 1, "candidates": 2, "samples": 2, "stride": 29}, seed=3,
                  learned={}, known_friction=True)
    d = np.array(rec["readings"]["ideal"]["d_err"])
    assert (d[:, 0] == 0).all() and d[0, 1] > 5  # friction known at every step; mass still uniform at k = 0


def test_the_downstream_gap_pairs_each_object_and_averages_the_learned_seeds():
    from densephys.experiments.exploration import downstream_gap

    def trial(info, rand3, rand7, learned=None):
        d = [{"task": "novel", "reader": "ideal", "exploration": "information", "k": 3, "error_m": info},
             {"task": "novel", "reader": "ideal", "exploration": "random", "k": 3, "error_m": rand3},
             {"task": "novel", "reader": "ideal", "exploration": "random", "k": 7, "error_m": rand7},
             {"task": "slide", "reader": "ideal", "exploration": "information", "k": 3, "error_m": 9.0}]
        for seed, (a, b) in enumerate(learned or []):
            d += [{"task": "novel", "reader": seed, "exploration": "information", "k": 3, "error_m": a},
                  {"task": "novel", "reader": seed, "exploration": "random", "k": 7, "error_m": b}]
        return {"downstream": d}

    trials = [trial(0.010, 0.5, 0.012, [(0.02, 0.01), (0.04, 0.01)]), trial(0.014, 0.5, 0.010, [(0.01, 0.01), (0.01, 0.01)])]
    g = downstream_gap(trials, "ideal")  # against the most random interactions (7), not 3; slides left out
    assert g["n"] == 2 and (g["k_information"], g["k_random"]) == (3, 7)
    assert g["mean"] == pytest.approx(0.001) and g["se"] == pytest.approx(0.003)  # diffs -0.002, +0.004
    learned = downstream_gap(trials, "learned")  # seeds averaged within a trial: +0.02, 0
    assert learned["mean"] == pytest.approx(0.01) and learned["se"] == pytest.approx(0.01)
    assert downstream_gap([{"downstream": None}], "ideal") is None
