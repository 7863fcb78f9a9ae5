"""densephys.envs.config: the task's parameters, importable without the simulator."""

from __future__ import annotations

import subprocess
import sys

import pytest


def test_the_config_and_the_training_pipeline_import_without_the_simulator():
    """TaskConfig, the data splits, the hydra configs (their schema is TaskConfig) and the training
    pipeline load neither SAPIEN nor ManiSkill (only building a task does)."""
    code = ("import sys, densephys.training, densephys.envs.config, densephys.data.splits, densephys.conf, "
            "densephys.policies\n"
            "from densephys.compose import compose\n"
            "compose('config', ['env=slide_collide'])\n"
            "from densephys.envs import TaskConfig\n"
            "TaskConfig()\n"
            "loaded = [m for m in ('sapien', 'mani_skill') if m in sys.modules]\n"
            "assert not loaded, loaded")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]


def test_task_config_is_one_class_wherever_it_is_imported_from():
    from densephys.envs import TaskConfig as from_package
    from densephys.envs.config import TaskConfig
    from densephys.envs.task import TaskConfig as from_task

    assert from_package is TaskConfig and from_task is TaskConfig


def test_task_config_refuses_a_bad_value_naming_it():
    from densephys.envs.config import TaskConfig

    with pytest.raises(ValueError, match="resolution must be >= 16"):
        TaskConfig(resolution=8)
    with pytest.raises(ValueError, match=r"unknown env config field\(s\) \['resolutoin'\]"):
        TaskConfig.from_dict({"resolutoin": 32})
