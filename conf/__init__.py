"""Hydra configs of densephys, shipped as package data (``pkg://densephys.conf``).

Importing this package (hydra does, to read the configs) registers the schema of every env's
``task`` node: :class:`densephys.envs.config.TaskConfig` as the structured config
``densephys_schema/task``, which each ``conf/env/*.yaml`` lists first in its defaults. So each
``TaskConfig`` default is written once (in the dataclass), every field can be overridden as
``env.task.<field>=...`` without ``+``, and a value of the wrong type is refused with the field
named. Likewise each registered model's config dataclass is ``densephys_schema/model_<name>``,
the first default of ``conf/model/<name>.yaml``, and the ``train`` and ``probe`` nodes are
:class:`densephys.config.TrainConfig` / :class:`~densephys.config.ProbeConfig`
(``densephys_schema/train`` and ``densephys_schema/probe``, listed in ``conf/config.yaml``). The
evaluation suite's ``experiment`` node is :class:`densephys.config.ExperimentConfig`
(``densephys_schema/experiment``), or for an experiment with settings of its own its subclass in
:data:`densephys.config.EXPERIMENT_CONFIGS` (``densephys_schema/experiment_<name>``): the first
default of each ``conf/experiment/<name>.yaml``.
"""

from hydra.core.config_store import ConfigStore


def _register() -> None:
    from densephys.config import EXPERIMENT_CONFIGS, ExperimentConfig, ProbeConfig, TrainConfig, schema_of
    from densephys.envs.config import TaskConfig
    from densephys.models import MODELS

    store = ConfigStore.instance()
    store.store(group="densephys_schema", name="task", node=TaskConfig)
    store.store(group="densephys_schema", name="train", node=schema_of(TrainConfig))
    store.store(group="densephys_schema", name="probe", node=schema_of(ProbeConfig))
    store.store(group="densephys_schema", name="experiment", node=schema_of(ExperimentConfig))
    for name, cls in EXPERIMENT_CONFIGS.items():  # conf/experiment/<name>.yaml lists densephys_schema/experiment_<name> first
        store.store(group="densephys_schema", name=f"experiment_{name}", node=schema_of(cls))
    for name, spec in MODELS.items():  # conf/model/<name>.yaml lists densephys_schema/model_<name> first
        store.store(group="densephys_schema", name=f"model_{name}", node=schema_of(spec.config_cls, name))


_register()
