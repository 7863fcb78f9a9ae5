"""The materials table's target lines (issue 11's cpu-scale targets)."""

from densephys.experiments.materials import _materials_targets


def _tables(sc, sl, rv, majority=0.38):
    row = lambda name, acc: {"name": name, "accuracy": {"mean": acc, "std": None, "n": 1}}  # noqa: E731
    return {"rows": [row("R_v", rv), row("R_p_slide", sl), row("R_p_slide_collide", sc)], "majority": majority}


def test_targets_judge_each_row_against_its_bound():
    lines = _materials_targets(_tables(sc=0.92, sl=0.70, rv=0.40))
    assert lines == ["- R_p (slide + collide) at least 90%: 92.0%: **yes**",
                     "- R_p (slide only) 60-75%: 70.0%: **yes**",
                     "- R_v within 10 points of the majority class (38.0% of the test sequences): 40.0%: **yes**"]
    lines = _materials_targets(_tables(sc=0.89, sl=0.76, rv=0.49))
    assert [line.endswith("**no**") for line in lines] == [True, True, True], lines
    assert _materials_targets(_tables(sc=0.9, sl=0.59, rv=0.28))[1].endswith("**no**")
