"""The exploration comparison (densephys.experiments.exploration): a tiny run, its table, resume."""

import json

import numpy as np
import pytest

from densephys.experiments import exploration as X
from densephys.analysis.observer import Belief

TINY = dict(objects=2, steps=2, candidates=2, samples=2, stride=29)


def test_a_tiny_run_writes_the_table_and_resumes_from_its_trials(tmp_path, capsys):
    settings = dict(TINY, out=str(tmp_path / "out"), cache=str(tmp_path / "cache"))
    table = X.run(settings, progress=False)
    for ext in ("md", "json", "png"):
        assert (tmp_path / "out" / f"exploration.{ext}").exists()
    assert json.loads((tmp_path / "out" / "exploration.json").read_text())["rows"] == table["rows"]
    rows = table["rows"]
    for c in X.POLICIES:
        d = np.array(rows[c]["d_err_mean"])
        assert d.shape == (3, 2)
        assert np.isfinite(d).all() and np.array(rows[c]["d_err_se"]).shape == (3, 2)
    # k = 0 is the uniform prior on both rows: the mean distance of the true bins to every bin
    cached = X.TrialCacheOf(settings)
    truths = [cached.records[i]["random"]["truth"] for i in range(2)]
    prior = np.mean([Belief().d_err(*t) for t in truths], 0)
    np.testing.assert_allclose(rows["random"]["d_err_mean"][0], prior)
    np.testing.assert_allclose(rows["information"]["d_err_mean"][0], prior)
    capsys.readouterr()
    again = X.run(settings, progress=False)
    assert "reusing 2 trial(s)" in capsys.readouterr().out
    assert again["rows"] == rows


@pytest.mark.parametrize("settings, message", [
    (dict(objects=0), "objects must be >= 1, got 0"),
    (dict(candidates="x"), "candidates must be an integer, got 'x'"),
    (dict(samples=0), "samples must be >= 1, got 0"),
    (dict(stride=30), r"observer\.stride must be an integer in \[1, 29\], got 30"),
    (dict(object=3), "unknown setting 'object'"),
])
def test_bad_settings_are_refused_naming_the_field(settings, message):
    with pytest.raises(ValueError, match=message):
        X.run(settings)
