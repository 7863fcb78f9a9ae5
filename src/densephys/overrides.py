"""The command line of every app: hydra-style ``key=value`` overrides, ``--help``, one-line errors.

- The main job and the collector (``densephys.train``, ``densephys.collect``) are ``@hydra.main``
  apps; :func:`refuse_bad_overrides` composes their overrides first, so that a bad key or value
  ends the app with one line naming it, as in every other app.
- The evaluation suite and the oracle compose the same config (:func:`densephys.compose.compose`):
  :func:`check_overrides` answers ``--help`` and refuses anything but ``key=value``, and
  :func:`describe` turns hydra's error into one line.
- The benchmarks and the diagnosis take their own options, one dataclass each:
  :func:`parse_options` reads ``key=value`` arguments into it (lists as ``key=[a,b]``, or one
  value ``key=a``; ``null`` for None) and raises :class:`OptionError`, one line naming the key,
  the value and what was expected.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any, TypeVar

__all__ = ["OptionError", "check_overrides", "describe", "options_help", "parse_options", "refuse_bad_overrides"]

T = TypeVar("T")


class OptionError(ValueError):
    """A bad ``key=value`` argument of an app (the message names the key, the value and what was expected)."""


def check_overrides(args: list[str], doc: str | None) -> int | None:
    """Print ``doc`` for ``-h``/``--help`` (exit code 0) or refuse non-``key=value`` arguments (2).

    Returns:
        The exit code to return at once, or ``None`` when ``args`` are all hydra overrides.
    """
    if any(a in ("-h", "--help") for a in args):
        print(doc)
        return 0
    bad = [a for a in args if "=" not in a]
    if bad:
        print(f"error: arguments must be hydra overrides key=value, got {bad}", file=sys.stderr)
        return 2
    return None


def _first_line(e: BaseException | None) -> str:
    return "" if e is None else next((ln.strip() for ln in str(e).splitlines() if ln.strip()), type(e).__name__)


def describe(e: Exception) -> str:
    """One line of a config error: hydra's (composition, a bad override) or any other's first line
    and that of its cause; for a missing config option, the options there are."""
    from hydra.errors import MissingConfigException

    if isinstance(e, MissingConfigException) and e.options:
        return f"{_first_line(e)}; expected one of {', '.join(sorted(e.options))}"
    head, cause = _first_line(e), _first_line(e.__cause__)
    hints = [ln.strip() for ln in str(e).splitlines()[1:] if ln.strip().startswith("To append")]
    return "; ".join(part.rstrip(".") for part in (head, cause, *hints) if part)


def refuse_bad_overrides(args: list[str], config_name: str = "config") -> int | None:
    """For a ``@hydra.main`` app: compose ``args`` first; on a bad override print one line naming it
    (``error: ...``) and return the exit code 2, else None (hydra then runs the app). Arguments that
    are not overrides (``--help``, ``--cfg job``, ``-m``) are left to hydra."""
    if any("=" not in a or a.startswith("-") for a in args):
        return None
    from hydra.errors import HydraException

    from densephys.compose import compose

    try:
        compose(config_name, args)
    except HydraException as e:
        print(f"error: {describe(e)}", file=sys.stderr)
        return 2
    return None


def _as_list(field: dataclasses.Field, value: Any) -> Any:
    """One value given for a list option (its type ``list[...]``) becomes a list of it."""
    is_list = "list[" in str(field.type)
    return [value] if is_list and value is not None and not isinstance(value, list) else value


def _value(field: dataclasses.Field, text: str) -> Any:
    """The value of ``key=text``: text as it is for a string option (``off`` stays ``"off"``), a list of
    texts for ``[a,b]`` of a list of strings; hydra's grammar otherwise (numbers, ``true``, ``[1,2]``)."""
    from omegaconf import OmegaConf

    kind = str(field.type).replace(" ", "")
    if text == "null":
        return None
    if kind in ("str", "str|None"):
        return text
    if kind.startswith("list[str]"):
        return [t.strip() for t in text.strip("[]").split(",") if t.strip()] if text.startswith("[") else text
    value = OmegaConf.from_dotlist([f"v={text}"])["v"]
    return OmegaConf.to_container(value) if OmegaConf.is_config(value) else value


def _check_choices(cls: type, out: Any, raw: dict[str, str]) -> None:
    for f in dataclasses.fields(cls):
        choices = f.metadata.get("choices")
        if choices is None:
            continue
        value = getattr(out, f.name)
        values = value if isinstance(value, list) else [value]
        bad = [v for v in values if v not in choices]
        if bad:
            kind = "a list of " if isinstance(value, list) else ""
            raise OptionError(f"{f.name}={raw.get(f.name, value)}: expected {kind}{' / '.join(map(str, choices))}")


def parse_options(cls: type[T], args: list[str]) -> T:
    """``key=value`` arguments -> an instance of the dataclass ``cls`` (its defaults for the keys not
    given); a field's ``metadata={"choices": (...)}`` lists its allowed values (each value, for a list).

    Raises:
        OptionError: naming the key, the value and what was expected (the keys of ``cls``, the type,
            the choices, or a required key not given).
    """
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    names = [f.name for f in dataclasses.fields(cls)]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    bad = [a for a in args if "=" not in a]
    if bad:
        raise OptionError(f"arguments must be key=value, got {bad} (keys: {', '.join(names)})")
    given: dict[str, Any] = {}
    raw: dict[str, str] = {}
    for a in args:
        key, _, text = a.partition("=")
        raw[key] = text
        if key not in fields:
            raise OptionError(f"{a}: no option {key!r}; expected some of {', '.join(names)}")
        given[key] = _as_list(fields[key], _value(fields[key], text))
    try:
        cfg = OmegaConf.merge(OmegaConf.structured(cls), OmegaConf.create(given))
        out = cls(**OmegaConf.to_container(cfg, throw_on_missing=True))
    except OmegaConfBaseException as e:
        key = (getattr(e, "full_key", None) or "").split("[")[0]
        shown = f"{key}={raw[key]}: " if key in raw else (f"{key}: " if key else "")
        raise OptionError(f"{shown}{_first_line(e)} (keys: {', '.join(names)})") from None
    _check_choices(cls, out, raw)
    return out


def options_help(cls: type) -> str:
    """One line per option of the dataclass ``cls``: ``key=<default>``, its choices and its help."""
    lines = []
    for f in dataclasses.fields(cls):
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        shown = "null" if default is None else ("[" + ",".join(map(str, default)) + "]" if isinstance(default, list)
                                                else str(default).lower() if isinstance(default, bool) else default)
        extra = [f"one of {' / '.join(f.metadata['choices'])}" if "choices" in f.metadata else "",
                 f.metadata.get("help", "")]
        lines.append(f"  {f.name}={shown}" + "".join(f"  ({e})" if i == 0 else f"  {e}"
                                                      for i, e in enumerate(extra) if e))
    return "\n".join(lines)
