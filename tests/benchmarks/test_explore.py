"""``bench explore``: the seconds of an information-seeking step, per candidate and sample count."""

import pytest

from densephys.benchmarks.explore import ExploreOptions, explore_benchmark
from densephys.overrides import OptionError, parse_options


def test_every_pair_is_timed_and_a_step_is_choice_plus_prediction(capsys):
    out = explore_benchmark(ExploreOptions(candidates=[1, 2], samples=[2], stride=29, repeats=1))
    assert [(r["candidates"], r["samples"]) for r in out["rows"]] == [(1, 2), (2, 2)]
    for r in out["rows"]:
        assert r["step_s"] == pytest.approx(r["choose_s"] + out["predict_s"]) and r["choose_s"] > 0
    assert "| 2 | 2 |" in capsys.readouterr().out


def test_a_bad_count_is_refused_naming_the_option():
    with pytest.raises(OptionError, match="candidates"):
        parse_options(ExploreOptions, ["candidates=x"])
