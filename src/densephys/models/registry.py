"""The models the main job can train, by name (``python -m densephys.train model=<name>``).

A model is registered with its class and its config dataclass; :func:`build_model` makes one
from a name and a mapping of config fields (a hydra ``model`` node without its ``name``).

The contract a registered class follows (checked by :func:`register_model`):

- ``model_cls(config)`` builds it from an instance of its config dataclass;
- it is a tensordict module reading the ``[B, T]`` tensordict of
  :meth:`densephys.data.sequences.Sequences.training_input` (depth, action vector, ``is_init``,
  segmentation, ``("next", depth)``, ``("next", segmentation)``; ``("next", flow)`` only in
  the loss) and writing ``keys.R_P`` (and optionally ``keys.R_V``, ``keys.PRED_FLOW``);
- ``training_loss(td) -> (loss, stats: dict)``: the scalar loss of a batch of whole sequences;
- ``set_recurrent_mode(mode)``: a context manager (sequence mode when True);
- ``predicts_flow: bool``: whether it writes ``keys.PRED_FLOW`` (then its flow error is
  validated);
- optionally ``reads_what_if: bool`` (default False): whether ``training_loss`` reads the
  what-if actions ``training_input(..., what_if=k)`` adds (``train.what_if``).

Registered here: ``densephysnet`` (:class:`DensePhysNet`), ``forward``
(:class:`~densephys.models.baselines.ForwardModel`; both with :class:`DensePhysNetConfig`),
``inverse`` (:class:`~densephys.models.baselines.InverseModel`) and ``pushnet``
(:class:`~densephys.models.baselines.PushNetModel`; both with
:class:`~densephys.models.baselines.BaselineConfig`).

Example (a model of one's own; it needs ``conf/model/<name>.yaml`` to be chosen on the
command line)::

    from densephys.models import build_model, register_model
    register_model("mine", MyModel, MyConfig)
    model, cfg = build_model("mine", {"width": 16})
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from torch import nn

from densephys.models.baselines import BaselineConfig, ForwardModel, InverseModel, PushNetModel
from densephys.models.densephysnet import DensePhysNet, DensePhysNetConfig

__all__ = ["ModelSpec", "MODELS", "register_model", "available_models", "build_config", "build_model"]

_REQUIRED = ("training_loss", "set_recurrent_mode", "predicts_flow")


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """A registered model: its name, class and config dataclass."""

    name: str
    model_cls: type[nn.Module]
    config_cls: type


MODELS: dict[str, ModelSpec] = {}
"""Registered models by name (use :func:`register_model` to add one)."""


def register_model(name: str, model_cls: type[nn.Module], config_cls: type, *,
                   replace: bool = False) -> ModelSpec:
    """Register ``model_cls`` (built as ``model_cls(config_cls(**fields))``) under ``name``.

    Args:
        name: the name ``build_model`` and the ``model.name`` config key use.
        model_cls: an ``nn.Module`` class with ``training_loss``, ``set_recurrent_mode`` and a
            ``predicts_flow`` class attribute (module docs).
        config_cls: a dataclass whose fields are the model's config keys.
        replace: allow replacing a model already registered under ``name``.

    Raises:
        ValueError: ``name`` is taken (and not ``replace``) or not a non-empty string.
        TypeError: ``model_cls`` or ``config_cls`` does not follow the contract.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"register_model: name must be a non-empty string, got {name!r}")
    if name in MODELS and not replace:
        raise ValueError(f"register_model: a model is already registered as {name!r} "
                         f"({MODELS[name].model_cls.__name__}); pass replace=True to replace it")
    if not (isinstance(model_cls, type) and issubclass(model_cls, nn.Module)):
        raise TypeError(f"register_model({name!r}): model_cls must be an nn.Module class, got {model_cls!r}")
    missing = [a for a in _REQUIRED if not hasattr(model_cls, a)]
    if missing:
        raise TypeError(f"register_model({name!r}): {model_cls.__name__} lacks {missing} "
                        f"(every model needs {list(_REQUIRED)})")
    if not isinstance(model_cls.predicts_flow, bool):
        raise TypeError(f"register_model({name!r}): {model_cls.__name__}.predicts_flow must be a bool, "
                        f"got {model_cls.predicts_flow!r}")
    if not (isinstance(config_cls, type) and dataclasses.is_dataclass(config_cls)):
        raise TypeError(f"register_model({name!r}): config_cls must be a dataclass, got {config_cls!r}")
    spec = ModelSpec(name, model_cls, config_cls)
    MODELS[name] = spec
    return spec


def available_models() -> list[str]:
    """The registered model names, in registration order."""
    return list(MODELS)


def _spec(name: str) -> ModelSpec:
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; available models: {available_models()}")
    return MODELS[name]


def build_config(name: str, config: Mapping[str, Any] | Any | None = None) -> Any:
    """The config dataclass instance of model ``name`` from a mapping of its fields.

    Args:
        name: a registered model name.
        config: field values (missing fields keep the dataclass defaults; a ``name`` key, as in
            the hydra ``model`` node, must equal ``name`` and is dropped), an instance of the
            model's config dataclass (returned as is) or None (the defaults).

    Raises:
        ValueError: unknown model name (the message lists the available ones), unknown keys
            (named ``model.<key>``, with the accepted ones) or a bad value.
    """
    spec = _spec(name)
    if isinstance(config, spec.config_cls):
        return config
    d = dict(config or {})
    given = d.pop("name", name)
    if given != name:
        raise ValueError(f"model.name {given!r} does not match the model built, {name!r}")
    accepted = sorted(f.name for f in dataclasses.fields(spec.config_cls))
    unknown = sorted(set(d) - set(accepted))
    if unknown:
        raise ValueError(f"unknown config key(s) {[f'model.{k}' for k in unknown]} for model {name!r} "
                         f"({spec.config_cls.__name__}); model accepts {['name', *accepted]}")
    try:
        return spec.config_cls(**d)
    except (TypeError, ValueError) as e:
        raise ValueError(f"bad model config for {name!r}: {e}") from e


def build_model(name: str, config: Mapping[str, Any] | Any | None = None) -> tuple[nn.Module, Any]:
    """A new model ``name`` and its config dataclass instance (see :func:`build_config`).

    Raises:
        ValueError: as :func:`build_config`.
    """
    cfg = build_config(name, config)
    return _spec(name).model_cls(cfg), cfg


register_model("densephysnet", DensePhysNet, DensePhysNetConfig)
register_model("forward", ForwardModel, DensePhysNetConfig)
register_model("inverse", InverseModel, BaselineConfig)
register_model("pushnet", PushNetModel, BaselineConfig)
