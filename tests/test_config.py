"""densephys.config: the train / probe nodes, typed; the keys a resumed run may change."""

import pytest

from densephys.config import ConfigError, TrainConfig, non_semantic_fields, probe_config_from, train_config_from
from densephys.training.folders import NON_SEMANTIC_KEYS, config_differences


@pytest.mark.parametrize("node, message", [
    ({"lr": "abc"}, r"train\.lr must be a number, got 'abc' \(str\)"),
    ({"epochs": 2.5}, r"train\.epochs must be an integer, got 2\.5 \(float\)"),
    ({"progress": "yes"}, r"train\.progress must be true or false, got 'yes'"),
    ({"grad_clip": "x"}, r"train\.grad_clip must be a number or null"),
    ({"betas": 0.9}, r"train\.betas must be a list"),
    ({"epoch": 3}, r"unknown config key\(s\) \['train\.epoch'\]"),
    ({"what_if": -1}, r"train\.what_if must be"),
    ({"what_if": 1.5}, r"train\.what_if must be an integer"),
])
def test_bad_train_values_name_the_field_and_the_type(node, message):
    with pytest.raises(ConfigError, match=message):
        train_config_from(node)


def test_good_values_pass_and_ints_count_as_numbers():
    cfg = train_config_from({"lr": 1, "grad_clip": None, "num_threads": 2, "betas": [0.9, 0.99]})
    assert cfg.lr == 1 and cfg.betas == (0.9, 0.99)
    with pytest.raises(ConfigError, match=r"probe\.pool must be an integer"):
        probe_config_from({"pool": "4"})


def test_non_semantic_keys_follow_the_field_metadata():
    fields = non_semantic_fields(TrainConfig)
    assert set(fields) == {"num_threads", "device", "eval_batch_size", "log_every", "flow_examples", "progress", "stream_data",
                           "checkpoint_every", "debug_nan_at_step"}
    assert {f"train.{f}" for f in fields} <= set(NON_SEMANTIC_KEYS)
    assert "train.lr" not in NON_SEMANTIC_KEYS
    stored = {"train": {"lr": 1e-3, "num_threads": 1}, "workers": 1}
    asked = {"train": {"lr": 2e-3, "num_threads": 2}, "workers": 2}
    assert config_differences(stored, asked) == [("train.lr", 1e-3, 2e-3)]


def test_every_task_field_can_be_overridden_and_is_typed():
    """TaskConfig is the structured config of every env's task node (conf/__init__.py)."""
    from densephys.compose import compose
    from densephys.envs import TaskConfig, available_envs

    cfg = compose("config", ["env.task.striker_mass=0.1", "env.task.slide_speeds=[0.3,0.5,0.7,0.9]"])
    assert cfg.env.task.striker_mass == 0.1 and list(cfg.env.task.slide_speeds) == [0.3, 0.5, 0.7, 0.9]
    assert cfg.env.task.ramp_height == TaskConfig().ramp_height  # the default, written once, in the dataclass
    for env in available_envs():
        assert set(compose("config", [f"env={env}"]).env.task) == {f for f in TaskConfig.__dataclass_fields__}, env
    with pytest.raises(Exception, match="env.task.ramp_height"):
        compose("config", ["env.task.ramp_height=abc"])


def test_every_model_field_comes_from_its_dataclass_and_is_typed():
    """Each registered model's config dataclass is the schema of its model node (conf/__init__.py)."""
    import dataclasses

    from densephys.compose import compose
    from densephys.models import MODELS

    for name, spec in MODELS.items():
        node = compose("config", [f"model={name}", "scale=paper"]).model
        assert set(node) == {"name"} | {f.name for f in dataclasses.fields(spec.config_cls)}, name
    # a default written once, in the dataclass, and every field overridable without +
    from densephys.models import DensePhysNetConfig

    assert compose("config", ["scale=paper"]).model.action_dim == DensePhysNetConfig().action_dim
    assert compose("config", ["model.object_weight=3"]).model.object_weight == 3.0
    with pytest.raises(Exception, match="model.channels"):
        compose("config", ["model.channels=abc"])


# The paper's network at the cpu scale's sizes: the overrides the README and docs/design.md name.
PAPER_AT_CPU_SIZE = ["model.memory=paper", "model.observed_flow=false", "model.push_input=false",
                     "model.flow_head=bilinear", "model.evidence_by_kind=false"]


def test_the_papers_network_is_one_override_away_from_the_cpu_default():
    """Every field the cpu scale sets beyond sizes goes back to the dataclass's (the paper's) value."""
    import dataclasses

    from densephys.compose import compose
    from densephys.config import model_config_from
    from densephys.models import DensePhysNetConfig, build_model

    paper = DensePhysNetConfig()
    # the sizes, and the norm and memory format the cpu scale keeps for speed (conf/model_scale/densephysnet_cpu.yaml)
    kept = {"channels", "num_res_blocks", "downsample", "norm", "channels_last", "image_size"}

    def not_the_papers(node) -> set[str]:
        return {f.name for f in dataclasses.fields(paper) if f.name not in kept and node[f.name] != getattr(paper, f.name)}

    assert {"memory", "observed_flow", "push_input", "flow_head", "evidence_by_kind"} <= not_the_papers(
        compose("config", ["scale=cpu"]).model)
    node = compose("config", ["scale=cpu", *PAPER_AT_CPU_SIZE]).model
    assert not_the_papers(node) == set()
    build_model("densephysnet", model_config_from(node))  # a valid config


def test_amp_modes():
    from densephys.compose import compose
    from densephys.config import ConfigError, train_config_from

    assert train_config_from(compose("config", []).train).amp == "off"
    assert train_config_from(compose("config", ["train.amp=bf16", "train.device=cpu"]).train).amp == "bf16"
    with pytest.raises(ConfigError, match=r"train.amp must be one of \('off', 'bf16'\)"):
        train_config_from(compose("config", ["train.amp=fp8"]).train)


def test_cosine_schedule_anneals_from_lr_to_lr_min_within_the_epochs():
    from densephys.training.pipeline import lr_factor
    cfg = train_config_from({"lr": 1e-3, "epochs": 4, "lr_schedule": "cosine", "lr_min": 1e-5})
    factors = [lr_factor(cfg, e) for e in range(6)]
    assert factors[0] == pytest.approx(1.0)
    assert factors[2] == pytest.approx(0.5 * (1 + 1e-2))  # half way: the mean of lr and lr_min
    assert factors[4] == pytest.approx(1e-2) and factors[5] == pytest.approx(1e-2)  # held at the floor after
    assert all(a > b for a, b in zip(factors[:4], factors[1:5]))
    exp = train_config_from({"lr": 1e-3, "lr_decay": 0.9})
    assert [lr_factor(exp, e) for e in range(3)] == pytest.approx([1.0, 0.9, 0.81])


@pytest.mark.parametrize("node, message", [
    ({"lr_schedule": "step"}, r"train\.lr_schedule must be one of \('exponential', 'cosine'\), got 'step'"),
    ({"lr_min": -1e-5}, r"train\.lr_min must be in \[0, train\.lr"),
    ({"lr": 1e-3, "lr_min": 1e-3}, r"train\.lr_min must be in \[0, train\.lr"),
])
def test_bad_schedule_values_name_the_field(node, message):
    with pytest.raises(ConfigError, match=message):
        train_config_from(node)


EXPERIMENTS = ["ablation", "decoding", "materials", "novel_task", "objects", "planning"]


@pytest.mark.parametrize("scale", ["smoke", "cpu"])
def test_every_experiment_node_is_its_schema(scale):
    """Each conf/experiment/<name>.yaml lists its schema first: densephys.config.ExperimentConfig, or its
    subclass of EXPERIMENT_CONFIGS (conf/__init__.py); every value passes experiment_config_from."""
    import dataclasses

    from omegaconf import OmegaConf

    from densephys.compose import compose
    from densephys.config import EXPERIMENT_CONFIGS, ExperimentConfig, experiment_config_from
    from densephys.experiments.runner import _run_overrides

    for name in EXPERIMENTS:
        exp = compose("evaluate", [f"experiment={name}"]).experiment
        cls = EXPERIMENT_CONFIGS.get(name, ExperimentConfig)
        assert OmegaConf.get_type(exp).__name__ == f"{cls.__name__}Schema", name
        assert set(exp) == {f.name for f in dataclasses.fields(cls)}, name
        cfg = experiment_config_from(exp)
        assert type(cfg) is cls and cfg.name == name
        assert all(isinstance(o, str) for o in _run_overrides(exp, scale, [f"scale={scale}"]))


def test_experiment_defaults_come_from_the_dataclass():
    import dataclasses

    from omegaconf import OmegaConf

    from densephys.compose import compose
    from densephys.config import ExperimentConfig

    decoding = compose("evaluate", ["experiment=decoding"]).experiment  # its YAML sets none of these
    for f in dataclasses.fields(ExperimentConfig):
        if f.name in ("name", "title", "runs", "paper"):  # set by every experiment's YAML
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        got = OmegaConf.to_container(decoding[f.name]) if OmegaConf.is_config(decoding[f.name]) else decoding[f.name]
        assert got == (list(default) if isinstance(default, tuple) else default), f.name
    assert decoding.use_records is ExperimentConfig.use_records
    # planning keeps its own value where it differs (it plans with the trained models: no run records)
    assert compose("evaluate", ["experiment=planning"]).experiment.use_records is False
    assert compose("evaluate", ["experiment=decoding", "experiment.jobs=2"]).experiment.jobs == 2


def test_experiment_typos_and_bad_values_are_refused_naming_the_key():
    from densephys.compose import compose
    from densephys.config import ConfigError, experiment_config_from

    with pytest.raises(Exception, match=r"experiment\.seed\b|Key 'seed'"):
        compose("evaluate", ["experiment=decoding", "experiment.seed=[0]"])  # the key is seeds
    with pytest.raises(Exception, match=r"experiment\.jobs"):
        compose("evaluate", ["experiment=decoding", "experiment.jobs=abc"])  # not an int: hydra refuses
    with pytest.raises(Exception, match=r"experiment\.trials"):
        compose("evaluate", ["experiment=planning", "experiment.trials=many"])  # an experiment's own key, typed
    for override, message in (("experiment.jobs=0", r"experiment\.jobs=0: expected an integer >= 1"),
                              ("experiment.seeds=[]", r"experiment\.seeds=\[\]: expected a non-empty list"),
                              ("experiment.runs=[]", r"experiment\.runs=\[\]: expected a non-empty list"),
                              ("experiment.run_overrides.cpu=[epochs]", r"experiment\.run_overrides\.cpu=")):
        exp = compose("evaluate", ["experiment=materials", override]).experiment
        with pytest.raises(ConfigError, match=message):
            experiment_config_from(exp)
