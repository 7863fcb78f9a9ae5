"""densephys.training.report (report.md, its plots, the learning curves) and
densephys.training.pictures (flow colours). Unit tests on hand-built or committed inputs: no env, no training."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from densephys.training.pictures import flow_strip, flow_to_rgb, pyplot
from densephys.training.report import curve_rows, plot_learning_curves, write_report

ROOT = Path(__file__).resolve().parents[2]
RECORDS = ROOT / "results" / "cpu" / "runs" / "slide_collide-cpu"


# a DensePhysNet record that never changes, whose numbers the tests below assert: the previous cpu
# default's seed 0 (results/cpu/runs holds today's, rewritten whenever the decoding experiment re-runs)
PINNED = RECORDS.parents[1] / "before-2026-12-23" / "runs" / "slide_collide-cpu"


def _record(name: str, records: Path = RECORDS) -> dict:
    """The metrics of a committed run (as the pipeline's stage_report wrote them)."""
    return json.loads((records / f"{name}.json").read_text())["metrics"]


def _png_shape(path: Path) -> tuple[int, ...]:
    return pyplot().imread(str(path)).shape


# --------------------------------------------------------------------------------------------
# pictures
# --------------------------------------------------------------------------------------------


def test_flow_to_rgb_zero_flow_is_black_and_directions_have_their_hues():
    assert np.array_equal(flow_to_rgb(np.zeros((2, 3, 4))), np.zeros((3, 4, 3)))  # no NaN from 0 / 0
    # one pixel each: +x, +y (down the rows), -x, -y, all of magnitude 1 (the field's maximum)
    flow = np.array([[[1.0, 0.0, -1.0, 0.0]], [[0.0, 1.0, 0.0, -1.0]]])  # [2, 1, 4]
    rgb = flow_to_rgb(flow)[0]
    np.testing.assert_allclose(rgb[0], [1.0, 0.0, 0.0])   # hue 0: red
    np.testing.assert_allclose(rgb[1], [0.5, 1.0, 0.0])   # hue 1/4: chartreuse
    np.testing.assert_allclose(rgb[2], [0.0, 1.0, 1.0])   # hue 1/2: cyan
    np.testing.assert_allclose(rgb[3], [0.5, 0.0, 1.0])   # hue 3/4: violet


def test_flow_to_rgb_brightness_is_magnitude_over_the_scale_clipped_at_one():
    flow = np.array([[[1.0, 2.0, 4.0]], [[0.0, 0.0, 0.0]]])  # +x, magnitudes 1, 2, 4
    np.testing.assert_allclose(flow_to_rgb(flow)[0, :, 0], [0.25, 0.5, 1.0])  # default scale: the maximum, 4
    np.testing.assert_allclose(flow_to_rgb(flow, max_magnitude=2.0)[0, :, 0], [0.5, 1.0, 1.0])
    assert flow_to_rgb(flow).shape == (1, 3, 3)
    # direction does not depend on magnitude: (3, 4) and (6, 8) share a hue
    rgb = flow_to_rgb(np.array([[[3.0, 6.0]], [[4.0, 8.0]]]))[0]
    np.testing.assert_allclose(rgb[0], 0.5 * rgb[1])


def test_flow_strip_layout_white_separators_and_one_scale_per_step():
    t, h, w = 3, 4, 5
    gt = np.zeros((t, 2, h, w))
    pred = np.zeros((t, 2, h, w))
    gt[:, 0] = 2.0   # +x, 2 px everywhere
    pred[:, 0] = 1.0  # +x, 1 px: half as bright as the truth above it
    out = flow_strip(gt, pred)
    assert out.shape == (2 * h + 1, t * (w + 1) - 1, 3)
    assert np.array_equal(out[h], np.ones((t * (w + 1) - 1, 3)))  # the row between truth and prediction
    for i in range(1, t):
        assert np.array_equal(out[:, i * (w + 1) - 1], np.ones((2 * h + 1, 3)))  # between steps
    np.testing.assert_allclose(out[:h, :w], np.broadcast_to([1.0, 0.0, 0.0], (h, w, 3)))
    np.testing.assert_allclose(out[h + 1:, :w], np.broadcast_to([0.5, 0.0, 0.0], (h, w, 3)))


# --------------------------------------------------------------------------------------------
# curve rows and learning curves
# --------------------------------------------------------------------------------------------


def _curve_probe(d: float, middle: float = 7.5, reps=("R_p", "R_m")) -> dict:
    rec = {"d_err": d, "ridge": d - 1, "steps_mean_d_err": d + 0.5, "steps_mean_ridge": d - 2}
    return {**{r: {"friction": dict(rec), "mass": {k: v + 0.25 for k, v in rec.items()}} for r in reps},
            "middle": {"friction": middle, "mass": middle + 0.1}, "num_fit": 40, "num_scored": 16, "seconds": 1.0}


def _val_history(with_probe_at=(2, 3)) -> list[dict]:
    out = []
    for epoch in (1, 2, 3):
        h = {"epoch": epoch, "step": 10 * epoch, "epe": 3.0 / epoch, "zero_flow_epe": 9.0, "epe_ratio": 1 / (3 * epoch),
             "mse": 0.1, "epoch_seconds": 20.0, "train_seconds": 20.0 * epoch}
        if epoch in with_probe_at:
            h["probe"] = _curve_probe(9.0 - epoch, middle=4.5 + epoch)
        out.append(h)
    return out


def test_curve_rows_are_exactly_the_entries_with_a_probe_in_order():
    hist = _val_history(with_probe_at=(1, 3))
    rows = curve_rows(hist)
    assert rows == [hist[0], hist[2]]
    assert rows[0] is hist[0]  # the entries themselves, not copies
    assert curve_rows(_val_history(with_probe_at=())) == []
    assert curve_rows([]) == []


def test_plot_learning_curves_writes_a_png_of_its_figure_size_and_skips_a_run_without_curve_rows(tmp_path):
    both = plot_learning_curves(tmp_path / "two.png", {"a": _val_history(), "b": _val_history((1, 2, 3))})
    assert both == tmp_path / "two.png" and both.stat().st_size > 10_000
    assert _png_shape(both)[:2] == (540, 1080)  # figsize (4 x 3 panels, 6) inches at 90 dpi
    one = plot_learning_curves(tmp_path / "one.png", {"a": _val_history()})
    skipped = plot_learning_curves(tmp_path / "skipped.png", {"a": _val_history(), "none": _val_history(())})
    img = pyplot().imread
    assert np.array_equal(img(str(skipped)), img(str(one)))  # the run without rows adds nothing
    assert not np.array_equal(img(str(both)), img(str(one)))  # a second run with rows does


# --------------------------------------------------------------------------------------------
# write_report
# --------------------------------------------------------------------------------------------


def _train_history(n: int = 5) -> list[dict]:
    return [{"step": 10 * (i + 1), "loss": 1.0 / (i + 1), "flow_ratio": 1.0 / (i + 1)} for i in range(n)]


def _examples(seqs=(3, 8), steps: int = 2, size: int = 8) -> list[dict]:
    rng = np.random.default_rng(0)
    return [{"sequence": s, "step": t, "depth": rng.random((size, size)), "gt": rng.normal(size=(2, size, size)),
             "pred": rng.normal(size=(2, size, size))} for s in seqs for t in range(steps)]


def test_write_report_of_a_committed_densephysnet_run(tmp_path):
    m = _record("densephysnet-e7-s0", PINNED)
    history = {"train": _train_history(), "val": m["val_history"]}
    figures = write_report(tmp_path, m, history, _examples())
    assert set(figures) == {"loss", "flow_examples", "d_err", "d_err_per_step"}  # no curve probe in this run
    for name, path in figures.items():
        assert path == tmp_path / f"{name}.png" and path.stat().st_size > 5_000
    assert _png_shape(figures["loss"])[:2] == (360, 1000)
    assert _png_shape(figures["d_err"])[:2] == (360, 600)
    text = (tmp_path / "report.md").read_text()
    lines = text.splitlines()
    assert lines[0] == "# densephys run `slide_collide-cpu/densephysnet-e7-s0`"
    assert [ln for ln in lines if ln.startswith("## ")] == [
        "## Timings (this invocation)", "## Flow prediction (test split, novel shapes)",
        "## Property decoding (30-way linear decoders, D_err in bins)"]
    for expected in (
        "env `slide_collide`, scale `cpu`; 2000 train / 400 test sequences of 9 interactions at 64x64; "
        "wandb run id `f8hy790e` (invocation 1).",
        "879,458 parameters, 167.1 MMAC per frame. Trained 7 epochs (1750 steps) on cpu with 2 threads, 124 frames/s. "
        "The training flow MSE fell below 0.9 of zero flow's at step 80.",
        "| train | 1019.9 |", "| report | 1.5 |",
        "| densephysnet | 2.603 |", "| zero flow | 9.457 |", "| ratio | 0.275 |",
        "Object motion error (per object and step, |mean predicted - mean true flow| over its pixels): "
        "1.946 px, zero flow 9.320 px.",
        "Per step: t0: 2.81 / 9.33, t1: 2.52 / 8.90,",
        "| 1 | 250 | 4.035 | 9.358 | 0.431 | 240 |",
        "| R_p (last step) | 8.36 | 8.28 |", "| R_v (last step) | 9.70 | 9.57 |",
        "| predict the middle (these labels) | 7.29 | 7.56 |", "| predict the middle (uniform labels) | 7.50 | 7.50 |",
        "| random | 9.99 | 9.99 |",
        "| 0 | 9.71 | 10.21 | 7.30 | 7.59 |", "| 8 | 8.36 | 8.28 | 6.41 | 6.42 |",
        "![loss](loss.png)", "![flow](flow_examples.png)", "![d_err](d_err.png)",
        "![d_err per step](d_err_per_step.png)",
        "All numbers: `metrics.json`; training curve: `history.json`.",
    ):
        assert expected in text, expected
    epoch_rows = [ln for ln in lines if ln.startswith("| ") and ln.count("|") == 7 and ln[2].isdigit()]
    assert len(epoch_rows) == len(m["val_history"]) == 7
    assert "Learning curve" not in text and "learning_curve.png" not in text


def test_write_report_of_a_model_that_predicts_no_flow(tmp_path):
    m = _record("inverse-e7-s0")
    history = {"train": _train_history(), "val": m["val_history"]}
    figures = write_report(tmp_path, m, history, [])
    assert "flow_examples" not in figures and not (tmp_path / "flow_examples.png").exists()
    assert set(figures) >= {"loss", "d_err"}
    text = (tmp_path / "report.md").read_text()
    assert "## Validation (test split, novel shapes)" in text and "## Flow prediction" not in text
    assert "The model predicts no flow: its training loss on the test split, eval mode: 0.9987." in text
    assert "Model: `inverse` (InverseModel), channels 32, hidden 128, downsample 2, depth_scale 0.05; " \
           "52,921 parameters." in text
    assert "The training flow MSE never fell below 0.9 of zero flow's." in text
    assert "| epoch | step | val loss | epoch s |" in text and "| 1 | 250 | 1.5147 | 25 |" in text
    assert "R_v (last step)" not in text  # the inverse model has no R_v


def test_write_report_adds_the_learning_curve_section_for_per_epoch_probes(tmp_path):
    m = copy.deepcopy(_record("densephysnet-e7-s0", PINNED))
    m["probe"] = None  # the probe stage off: no decoding section, no d_err plots
    history = {"train": [], "val": _val_history(with_probe_at=(2, 3))}
    figures = write_report(tmp_path, m, history, [])
    assert set(figures) == {"loss", "learning_curve"}
    assert _png_shape(figures["learning_curve"])[:2] == (540, 1080)
    text = (tmp_path / "report.md").read_text()
    assert "## Property decoding" not in text
    assert "## Learning curve of the representation (per-epoch probe)" in text
    assert ("Decoders fit on 40 train-split sequences, scored on the 16 validation sequences of every epoch; "
            "D_err and ridge |bin error|, friction / mass (predict the middle on these labels: 7.50 / 7.60).") in text  # the last epoch's
    # epoch 2: D_err 7 / 7.25, ridge 6 / 6.25, steps-averaged ridge 5 / 5.25, for R_p and R_m alike
    row = "| 2 | 40 | " + " | ".join(["7.00 / 7.25 | 6.00 / 6.25 | 5.00 / 5.25"] * 2) + " |"
    assert row in text.splitlines()
    assert "| 1 | 20 |" not in text  # the epoch without a probe has no row
    assert "![learning curve](learning_curve.png)" in text


def test_write_report_with_an_empty_history_draws_no_loss_plot(tmp_path):
    m = _record("densephysnet-e7-s0", PINNED)
    figures = write_report(tmp_path, m, {"train": [], "val": []}, [])
    assert "loss" not in figures and not (tmp_path / "loss.png").exists()
    text = (tmp_path / "report.md").read_text()
    assert "![loss](loss.png)" not in text and "Per epoch" not in text
    assert "| densephysnet | 2.603 |" in text


@pytest.mark.parametrize("left_at, sentence", [
    (None, "The training flow MSE never fell below 0.9 of zero flow's."),
    (120, "The training flow MSE fell below 0.9 of zero flow's at step 120."),
])
def test_the_plateau_sentence_follows_the_metrics(tmp_path, left_at, sentence):
    m = copy.deepcopy(_record("densephysnet-e7-s0", PINNED))
    m["zero_flow_plateau"]["left_at_step"] = left_at
    write_report(tmp_path, m, {"train": [], "val": []}, [])
    assert sentence in (tmp_path / "report.md").read_text()
