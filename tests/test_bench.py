"""The ``densephys.bench`` app: one positional benchmark name, then ``key=value`` options."""

from __future__ import annotations

import re

import pytest

from densephys.bench import BENCHMARKS, main
from densephys.benchmarks.env import EnvOptions
from densephys.benchmarks.model import ModelOptions
from densephys.overrides import parse_options


def test_help_lists_the_benchmarks_and_each_ones_options(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(f"``{name}``" in out for name in BENCHMARKS)
    assert main(["model", "--help"]) == 0
    out = capsys.readouterr().out
    assert "scales=[cpu,paper]" in out and "max_batch_cpu=2" in out and "one of auto / cpu / cuda" in out
    assert main([]) == 2  # no benchmark named: the usage, and a failure


@pytest.mark.parametrize("args, match", [
    (["nonesuch"], "benchmark 'nonesuch': expected one of env, model, physics, planner, data, explore"),
    (["model", "scalez=cpu"], "model: scalez=cpu: no option 'scalez'; expected some of scales, threads"),
    (["model", "iters=abc"], "model: iters=abc: Value 'abc' of type 'str' could not be converted to Integer"),
    (["model", "device=tpu"], "model: device=tpu: expected auto / cpu / cuda"),
    (["model", "amp=[off,fp8]"], r"model: amp=\[off,fp8\]: expected a list of off / bf16"),
    (["env", "--resolutions", "64"], "env: arguments must be key=value"),
])
def test_a_bad_option_is_one_line_naming_it(args, match, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith("error: ")
    assert re.search(match, err), err


def test_every_old_option_is_an_override():
    o = parse_options(ModelOptions, ["scales=cpu", "threads=2", "iters=3", "batch_size=4", "max_batch_cpu=1",
                                     "device=cpu", "ref_batch=8", "json=out.json", "amp=off", "layers=true",
                                     "profile=false"])
    assert o == ModelOptions(scales=["cpu"], threads=[2], iters=3, batch_size=4, max_batch_cpu=1, device="cpu",
                             ref_batch=8, json="out.json", amp=["off"], layers=True, profile=False)
    assert parse_options(ModelOptions, ["threads=[1,2]", "scales=[cpu,paper]"]).threads == [1, 2]
    assert parse_options(ModelOptions, []) == ModelOptions()
    e = parse_options(EnvOptions, ["resolutions=64", "sequences=2", "steps=3", "worker_sequences=0", "workers=[1]"])
    assert e == EnvOptions(resolutions=[64], sequences=2, steps=3, worker_sequences=0, workers=[1])


def test_the_benchmark_gets_the_parsed_options(monkeypatch):
    got = []
    monkeypatch.setitem(BENCHMARKS, "physics", (BENCHMARKS["physics"][0], got.append))
    assert main(["physics", "shapes=4", "grid=2"]) == 0
    assert got[0].shapes == 4 and got[0].grid == 2


def test_bench_model_times_the_what_if_training_step(capsys):
    from densephys.benchmarks.model import what_if_cost

    out = what_if_cost("smoke", counts=(2,), iters=1)
    assert set(out["frames_per_s"]) == {0, 2} and all(v > 0 for v in out["frames_per_s"].values())
    assert "what-if K=2" in capsys.readouterr().out
    assert parse_options(ModelOptions, ["what_if=[1,3]"]).what_if == [1, 3]


def test_bench_model_times_a_lever_against_the_default(capsys):
    from densephys.benchmarks.model import variant_cost

    out = variant_cost("smoke", ["model.memory=evidence"], iters=1, rounds=1)
    assert set(out["frames_per_s"]) == {"(default)", "model.memory=evidence"}
    assert out["time_ratio"]["(default)"] == 1.0 and out["time_ratio"]["model.memory=evidence"] > 0
    assert "model.memory=evidence:" in capsys.readouterr().out
    opts = parse_options(ModelOptions, ["variants=[model.push_input=true model.memory=evidence]"])
    assert opts.variants == ["model.push_input=true model.memory=evidence"]


@pytest.mark.parametrize("variant, field", [("model.memory", "key=value"), ("env.task.resolution=48", "resolution")])
def test_bench_model_refuses_a_variant_it_cannot_compare(variant, field):
    from densephys.benchmarks.model import variant_cost

    with pytest.raises(ValueError, match=field):
        variant_cost("smoke", [variant], iters=1, rounds=1)
