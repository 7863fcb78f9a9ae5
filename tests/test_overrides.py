"""densephys.overrides: every app's key=value command line and its one-line errors."""

from __future__ import annotations

import dataclasses

import pytest

from densephys.overrides import OptionError, describe, parse_options, refuse_bad_overrides


@dataclasses.dataclass
class _Options:
    names: list[str] = dataclasses.field(default_factory=lambda: ["a"], metadata={"choices": ("a", "off")})
    count: int = 1
    where: str | None = None


def test_values_are_typed_lists_promoted_and_strings_kept_as_typed():
    assert parse_options(_Options, ["names=off", "count=3", "where=null"]) == _Options(["off"], 3, None)
    assert parse_options(_Options, ["names=[a,off]", "where=off"]) == _Options(["a", "off"], 1, "off")


@pytest.mark.parametrize("args, match", [
    (["count=x"], r"^count=x: Value 'x' of type 'str' could not be converted to Integer"),
    (["cont=2"], r"^cont=2: no option 'cont'; expected some of names, count, where$"),
    (["names=[a,b]"], r"^names=\[a,b\]: expected a list of a / off$"),
    (["3"], r"^arguments must be key=value"),
])
def test_a_bad_option_names_the_key_the_value_and_what_was_expected(args, match):
    with pytest.raises(OptionError, match=match):
        parse_options(_Options, args)


def test_a_bad_override_of_a_hydra_app_is_one_line(capsys):
    assert refuse_bad_overrides(["train.epochz=3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "train.epochz" in err and "+train.epochz=3" in err
    assert refuse_bad_overrides(["env=slide", "train.epochs=2"]) is None
    assert refuse_bad_overrides(["--help"]) is None  # hydra's own flags are hydra's


def test_describe_lists_the_options_of_a_missing_config():
    from hydra.errors import HydraException

    from densephys.compose import compose

    with pytest.raises(HydraException) as e:
        compose("config", ["env=nope"])
    line = describe(e.value)
    assert "\n" not in line and "env/nope" in line and "slide_collide" in line
