"""The experiment registry: one module per experiment, found by name."""

import pytest

from densephys.experiments import Analysis, ExperimentError, available_experiments, get_experiment, register_experiment


def test_builtin_experiments_are_registered():
    # every module of densephys.experiments (but the runner) is an experiment, each with its config
    from importlib.resources import files

    names = ["ablation", "decoding", "exploration", "materials", "novel_task", "objects", "planning"]
    assert available_experiments() == names
    conf = files("densephys.conf") / "experiment"
    assert all((conf / f"{n}.yaml").is_file() for n in names)
    assert callable(get_experiment("decoding"))


def test_unknown_experiment_names_the_choices():
    with pytest.raises(ExperimentError, match=r"experiment.name 'planing'.*\['ablation', 'decoding', 'exploration', 'materials', 'novel_task'"):
        get_experiment("planing")


def test_a_new_experiment_is_one_function():
    def analyse(exp, results, out_dir, seeds):
        return Analysis(tables={"rows": []}, targets=[], lines=["| x |"])

    register_experiment("test_only_dummy", analyse)
    try:
        assert get_experiment("test_only_dummy") is analyse
        register_experiment("test_only_dummy", analyse)  # the same function again: fine
        with pytest.raises(ValueError, match="already registered"):
            register_experiment("test_only_dummy", lambda *a: None)
    finally:
        from densephys import experiments

        experiments._REGISTRY.pop("test_only_dummy")
