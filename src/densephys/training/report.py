"""``report.md`` and its PNG plots in a run folder, readable without wandb.

:func:`write_report` takes the final metrics of the main job (``metrics.json``), the training
history and a few flow examples and writes:

- ``loss.png``: training loss per logged step, validation EPE and zero-flow EPE per epoch (the
  validation loss for models that predict no flow);
- ``flow_examples.png``: depth, ground-truth and predicted flow (colour-coded: hue = direction,
  brightness = magnitude, the same scale within a pair) of a few test sequences (models that
  predict flow);
- ``d_err.png``: D_err bars of R_p and R_v (where the model has one) for friction and mass
  beside random and predict-the-middle;
- ``d_err_per_step.png``: D_err after each step;
- ``learning_curve.png``: the per-epoch probe (``probe.curve``): D_err and the ridge read-out of
  R_p and the memory's state R_m per epoch, at the last step and on the steps averaged, against
  the training seconds;
- ``report.md``: the numbers and the plots.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from densephys.training.pictures import flow_to_rgb, pyplot

__all__ = ["write_report", "plot_learning_curves", "curve_rows"]


def _plot_loss(folder: Path, history: dict, flow: bool = True) -> Path | None:
    """Training loss and per-epoch validation: EPE (``flow``) or the validation loss."""
    train = history.get("train") or []
    val = history.get("val") or []
    if not train and not val:
        return None
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    if train:
        axes[0].plot([h["step"] for h in train], [h["loss"] for h in train], lw=1)
        if min(h["loss"] for h in train) > 0:
            axes[0].set_yscale("log")
    axes[0].set_xlabel("global step")
    axes[0].set_ylabel("training MSE (px^2)" if flow else "training loss")
    axes[0].set_title("training loss")
    if val:
        ep = [h["epoch"] for h in val]
        if flow:
            axes[1].plot(ep, [h["epe"] for h in val], "o-", label="model")
            axes[1].plot(ep, [h["zero_flow_epe"] for h in val], "k--", label="zero flow")
            axes[1].legend()
        else:
            axes[1].plot(ep, [h["loss"] for h in val], "o-")
        axes[1].set_ylim(bottom=0)
    axes[1].set_xlabel("epoch")
    axes[1].set_ylabel("EPE on object pixels (px)" if flow else "training loss, eval mode")
    axes[1].set_title("validation (test split, novel shapes)")
    fig.tight_layout()
    path = folder / "loss.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _plot_flow(folder: Path, examples: list[dict]) -> Path | None:
    """One block of three rows (depth, ground truth, prediction) per sequence, steps as columns."""
    if not examples:
        return None
    plt = pyplot()
    seqs: dict[int, list[dict]] = {}
    for ex in examples:
        seqs.setdefault(ex["sequence"], []).append(ex)
    steps = max(len(v) for v in seqs.values())
    rows = 3 * len(seqs)
    fig, axes = plt.subplots(rows, steps, figsize=(1.25 * steps + 0.6, 1.3 * rows), squeeze=False)
    for b, (seq, exs) in enumerate(seqs.items()):
        for t in range(steps):
            col = [axes[3 * b + r][t] for r in range(3)]
            for ax in col:
                ax.set_xticks([])
                ax.set_yticks([])
                if t >= len(exs):
                    ax.axis("off")
            if t >= len(exs):
                continue
            ex = exs[t]
            top = max(float(np.hypot(*ex["gt"]).max()), float(np.hypot(*ex["pred"]).max()), 1e-6)
            col[0].imshow(ex["depth"], cmap="viridis")
            col[1].imshow(flow_to_rgb(ex["gt"], top))
            col[2].imshow(flow_to_rgb(ex["pred"], top))
            col[0].set_title(f"t={ex['step']}", fontsize=7)
            col[1].set_xlabel(f"{np.hypot(*ex['gt']).max():.1f} px", fontsize=6, labelpad=1)
            col[2].set_xlabel(f"{np.hypot(*ex['pred']).max():.1f} px", fontsize=6, labelpad=1)
        axes[3 * b][0].set_ylabel(f"seq {seq}\ndepth", fontsize=7)
        axes[3 * b + 1][0].set_ylabel("true flow", fontsize=7)
        axes[3 * b + 2][0].set_ylabel("predicted", fontsize=7)
    fig.suptitle("depth, true and predicted flow\n(hue = direction, brightness = magnitude)", fontsize=8)
    fig.tight_layout()
    path = folder / "flow_examples.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _plot_d_err(folder: Path, probe: dict) -> Path:
    plt = pyplot()
    ls = probe["last_step"]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    props = ("friction", "mass")
    x = np.arange(len(props))
    groups = [(rep, [ls[rep][p]["d_err"] for p in props]) for rep in ("R_p", "R_v") if rep in ls]
    groups += [("predict the middle (labels)", [ls["R_p"][p]["middle"] for p in props]),
               ("random", [probe["random"]] * len(props))]
    width = 0.8 / len(groups)
    for i, (label, vals) in enumerate(groups):
        bars = ax.bar(x + (i - (len(groups) - 1) / 2) * width, vals, width, label=label)
        ax.bar_label(bars, fmt="%.2f", fontsize=7)
    ax.set_xticks(x, props)
    ax.set_ylabel("D_err (bins, lower is better)")
    ax.set_title("30-way property decoding, last step")
    ax.set_ylim(0, max(12.5, ax.get_ylim()[1] * 1.15))
    ax.legend(fontsize=7, ncol=2, loc="upper center")
    fig.tight_layout()
    path = folder / "d_err.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _plot_d_err_steps(folder: Path, probe: dict) -> Path | None:
    per = probe.get("per_step") or {}
    if not per:
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for rep, style in (("R_p", "-"), ("R_v", ":")):
        for prop, marker in (("friction", "o"), ("mass", "s")):
            if rep in per:
                ys = per[rep][prop]
                ax.plot(range(len(ys)), ys, style, marker=marker, label=f"{rep} {prop}")
    ax.axhline(probe["random"], color="gray", lw=0.8, ls="--", label="random")
    ax.axhline(probe["middle"], color="k", lw=0.8, ls="--", label="middle")
    ax.set_xlabel("interaction step")
    ax.set_ylabel("D_err")
    ax.set_ylim(bottom=0)
    ax.set_title("D_err after each step")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = folder / "d_err_per_step.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def write_report(folder: str | Path, metrics: dict, history: dict, examples: list[dict]) -> dict[str, Path]:
    """Write ``report.md`` and the plots into ``folder``; returns ``{name: png path}``."""
    folder = Path(folder)
    flow = metrics["val"]
    has_flow = flow.get("epe") is not None
    probe = metrics.get("probe")
    figures = _figures(folder, history, examples, probe, has_flow)
    name = metrics["model"].get("name", "densephysnet")
    lines = [*_header_section(metrics, name), *_validation_section(flow, history, name, has_flow)]
    if "loss" in figures:
        lines += ["![loss](loss.png)", ""]
    if "flow_examples" in figures:
        lines += ["Flow examples (hue = direction, brightness = magnitude):", "", "![flow](flow_examples.png)", ""]
    if probe:
        lines += _probe_section(probe, figures)
    lines += _curve_section(history, figures)
    lines += ["All numbers: `metrics.json`; training curve: `history.json`.", ""]
    (folder / "report.md").write_text("\n".join(lines))
    return figures


def _figures(folder: Path, history: dict, examples: list[dict], probe: dict | None, has_flow: bool) -> dict[str, Path]:
    figures: dict[str, Path] = {}
    for name, p in (("loss", _plot_loss(folder, history, has_flow)), ("flow_examples", _plot_flow(folder, examples))):
        if p is not None:
            figures[name] = p
    if any("probe" in h for h in history.get("val") or []):
        figures["learning_curve"] = plot_learning_curves(folder / "learning_curve.png", {"": history["val"]})
    if probe:
        figures["d_err"] = _plot_d_err(folder, probe)
        p = _plot_d_err_steps(folder, probe)
        if p is not None:
            figures["d_err_per_step"] = p
    return figures


def _plateau_line(plateau: dict | None) -> str:
    """Where training left the zero-flow plateau (``metrics.json["zero_flow_plateau"]``), as a sentence."""
    if not plateau:
        return ""
    if plateau.get("left_at_step") is None:
        return f" The training flow MSE never fell below {plateau['ratio']} of zero flow's."
    return f" The training flow MSE fell below {plateau['ratio']} of zero flow's at step {plateau['left_at_step']}."


def _header_section(m: dict, name: str) -> list[str]:
    mc = m["model"]["config"]
    if m["model"].get("macs_per_frame") is not None:  # a DensePhysNet config
        model_line = (f"{mc['channels']} channels, {mc['num_res_blocks']} residual blocks, "
                      f"downsample {mc['downsample']}, memory `{mc['memory']}`; {m['model']['parameters']:,} "
                      f"parameters, {m['model']['macs_per_frame'] / 1e6:.1f} MMAC per frame.")
    else:
        model_line = (", ".join(f"{k} {v}" for k, v in mc.items()) + f"; {m['model']['parameters']:,} parameters.")
    return [
        f"# densephys run `{m['run_name']}`",
        "",
        f"env `{m['env']}`, scale `{m['scale']}`; {m['train_sequences']} train / {m['test_sequences']} test "
        f"sequences of {m['steps_per_sequence']} interactions at {m['resolution'][0]}x{m['resolution'][1]}; "
        f"wandb run id `{m['run_id']}` (invocation {m['invocations']}).",
        "",
        f"Model: `{name}` ({m['model'].get('class', 'DensePhysNet')}), {model_line} Trained {m['epochs']} epochs "
        f"({m['global_step']} steps) on {m['device']} with {m['threads']} threads"
        + (f", {m['train_frames_per_s']:.0f} frames/s." if m.get("train_frames_per_s") else ".")
        + _plateau_line(m.get("zero_flow_plateau")),
        "",
        "## Timings (this invocation)",
        "",
        "Seconds per stage (`validate`: the final pass over the test split, whose features the probe "
        "reuses; `total_this_invocation`: from config to report, without the interpreter's start).",
        "",
        "| stage | seconds |",
        "|---|---|",
        *[f"| {k} | {v:.1f} |" for k, v in m["timings_s"].items()],
        "",
    ]


def _validation_section(flow: dict, history: dict, name: str, has_flow: bool) -> list[str]:
    if has_flow:
        lines = [
            "## Flow prediction (test split, novel shapes)",
            "",
            "Endpoint error (px) on object pixels (segmentation > 0 at t), eval mode, whole sequences.",
            "",
            "| | EPE (px) |",
            "|---|---|",
            f"| {name} | {flow['epe']:.3f} |",
            f"| zero flow | {flow['zero_flow_epe']:.3f} |",
            f"| ratio | {flow['epe_ratio']:.3f} |",
            "",
            *([f"Object motion error (per object and step, |mean predicted - mean true flow| over its pixels): "
               f"{flow['object_motion_error']:.3f} px, zero flow {flow['object_motion_zero_flow']:.3f} px.", ""]
              if "object_motion_error" in flow else []),
            "Per step: " + ", ".join(f"t{t}: {e:.2f} / {z:.2f}" for t, (e, z) in
                                     enumerate(zip(flow["epe_per_step"], flow["zero_flow_epe_per_step"])))
            + " (model / zero flow).",
            "",
        ]
    else:
        lines = [
            "## Validation (test split, novel shapes)",
            "",
            f"The model predicts no flow: its training loss on the test split, eval mode: {_fmt(flow.get('loss'), 4)}.",
            "",
        ]
    if history.get("val") and has_flow:
        lines += ["Per epoch (on `train.val_sequences` test sequences):", "",
                  "| epoch | step | val EPE | zero flow | ratio | epoch s |", "|---|---|---|---|---|---|"]
        lines += [f"| {h['epoch']} | {h['step']} | {h['epe']:.3f} | {h['zero_flow_epe']:.3f} | "
                  f"{h['epe_ratio']:.3f} | {h.get('epoch_seconds', 0):.0f} |" for h in history["val"]]
        lines.append("")
    elif history.get("val"):
        lines += ["Per epoch (on `train.val_sequences` test sequences):", "",
                  "| epoch | step | val loss | epoch s |", "|---|---|---|---|"]
        lines += [f"| {h['epoch']} | {h['step']} | {_fmt(h.get('loss'), 4)} | {h.get('epoch_seconds', 0):.0f} |"
                  for h in history["val"]]
        lines.append("")
    return lines


def _probe_section(probe: dict, figures: dict[str, Path]) -> list[str]:
    ls = probe["last_step"]
    reps_ls = [r for r in ("R_p", "R_v") if r in ls]
    if probe.get("feature_kind", {}).get("R_p") == "vector":
        feats = f"R_p is a vector, decoded as it is ({probe['feature_dim']} values)"
    else:
        feats = (f"Bounding-box features of slot 0 ({probe['feature_dim']} = channels x "
                 f"{probe['pool']}x{probe['pool']})")
    lines = [
        "## Property decoding (30-way linear decoders, D_err in bins)",
        "",
        f"{feats}; {probe['protocol']}. Lower is better.",
        "",
        "| representation | friction | mass |",
        "|---|---|---|",
        *[f"| {r} (last step) | {ls[r]['friction']['d_err']:.2f} | {ls[r]['mass']['d_err']:.2f} |"
          for r in reps_ls],
        f"| predict the middle (these labels) | {ls['R_p']['friction']['middle']:.2f} | "
        f"{ls['R_p']['mass']['middle']:.2f} |",
        f"| predict the middle (uniform labels) | {probe['middle']:.2f} | {probe['middle']:.2f} |",
        f"| random | {probe['random']:.2f} | {probe['random']:.2f} |",
        "",
        "Accuracy (exact bin): "
        + "; ".join(f"{r} friction {ls[r]['friction']['accuracy']:.3f}, mass {ls[r]['mass']['accuracy']:.3f}"
                    for r in reps_ls) + " (chance 0.033).",
        "",
    ]
    if all("ridge_abs_bin_error" in ls[r][p] for r in reps_ls for p in ("friction", "mass")):
        lines += ["A check beside D_err (not the paper's): ridge regression of the bin, mean |bin error| "
                  "(predict-the-middle on these labels above; lower means the features carry some of the property): "
                  + "; ".join(f"{r} friction {ls[r]['friction']['ridge_abs_bin_error']:.2f}, mass "
                              f"{ls[r]['mass']['ridge_abs_bin_error']:.2f}" for r in reps_ls) + ".", ""]
    if all("ridge_steps_mean_abs_bin_error" in ls[r][p] for r in reps_ls for p in ("friction", "mass")):
        lines += ["The same read-out of the features averaged over all steps (a memory check: below the "
                  "last step's where the steps carry the property but the memory does not gather it): "
                  + "; ".join(f"{r} friction {ls[r]['friction']['ridge_steps_mean_abs_bin_error']:.2f}, mass "
                              f"{ls[r]['mass']['ridge_steps_mean_abs_bin_error']:.2f}" for r in reps_ls) + ".", ""]
    if all("steps_mean_d_err" in ls[r][p] for r in reps_ls for p in ("friction", "mass")):
        lines += ["D_err of the 30-way decoders on those averaged features: "
                  + "; ".join(f"{r} friction {ls[r]['friction']['steps_mean_d_err']:.2f}, mass "
                              f"{ls[r]['mass']['steps_mean_d_err']:.2f}" for r in reps_ls) + ".", ""]
    if "d_err" in figures:
        lines += ["![d_err](d_err.png)", ""]
    per = probe.get("per_step") or {}
    reps = [r for r in ("R_p", "R_v") if r in per]
    ridge = probe.get("per_step_ridge") or {}
    if reps:
        steps = len(per[reps[0]]["friction"])
        cols = [(r, p, per) for r in reps for p in ("friction", "mass")]
        cols += [(r, p, ridge) for r in reps if r in ridge for p in ("friction", "mass")]
        lines += ["D_err after each step (one decoder per step)"
                  + (", and the ridge read-out's mean |bin error|" if ridge else "") + ":", "",
                  "| step | " + " | ".join(f"{r} {p}" + (" ridge" if src is ridge else "") for r, p, src in cols) + " |",
                  "|---|" + "---|" * len(cols)]
        for t in range(steps):
            lines.append(f"| {t} | " + " | ".join(f"{src[r][p][t]:.2f}" for r, p, src in cols) + " |")
        lines.append("")
        if "d_err_per_step" in figures:
            lines += ["![d_err per step](d_err_per_step.png)", ""]
    return lines


# ----------------------------------------------------------------------------- learning curves

CURVE_PANELS = (("d_err", "D_err, last step"), ("ridge", "ridge |bin error|, last step"),
                ("steps_mean_ridge", "ridge |bin error|, steps averaged"))


def curve_rows(val_history: list[dict]) -> list[dict]:
    """The per-epoch entries of a run's validation history that hold a curve probe."""
    return [h for h in val_history if "probe" in h]


def plot_learning_curves(path: str | Path, runs: dict[str, list[dict]]) -> Path:
    """One figure of per-epoch probe curves (friction and mass by rows, :data:`CURVE_PANELS` by
    columns) of one or more runs, ``{label: val_history}``, against the training seconds (the
    probe's own time not counted); R_p solid, R_m dashed; predict-the-middle dotted."""
    plt = pyplot()
    path = Path(path)
    fig, axes = plt.subplots(2, len(CURVE_PANELS), figsize=(4 * len(CURVE_PANELS), 6), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (label, hist) in enumerate(runs.items()):
        rows = curve_rows(hist)
        if not rows:
            continue
        x = [h.get("train_seconds", h["epoch"]) for h in rows]
        for i, prop in enumerate(("friction", "mass")):
            for j, (field, title) in enumerate(CURVE_PANELS):
                ax = axes[i][j]
                for rep, ls in (("R_p", "-"), ("R_m", "--")):
                    ys = [h["probe"][rep][prop][field] for h in rows if rep in h["probe"]]
                    if len(ys) == len(x):
                        ax.plot(x, ys, ls, marker="o", ms=3, color=colors[k % len(colors)],
                                label=f"{label} {rep}".strip())
                ax.plot(x, [h["probe"]["middle"][prop] for h in rows], ":", color=colors[k % len(colors)], lw=0.8)
                ax.set_title(f"{prop}: {title}", fontsize=9)
                ax.set_xlabel("training seconds")
    axes[0][0].legend(fontsize=7)
    fig.suptitle("per-epoch probe (dotted: predict the middle); lower is better", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _curve_section(history: dict, figures: dict[str, Path]) -> list[str]:
    rows = curve_rows(history.get("val") or [])
    if not rows:
        return []
    reps = [r for r in ("R_p", "R_m") if r in rows[-1]["probe"]]
    first = rows[-1]["probe"]
    lines = ["## Learning curve of the representation (per-epoch probe)", "",
             f"Decoders fit on {first['num_fit']} train-split sequences, scored on the {first['num_scored']} "
             "validation sequences of every epoch; D_err and ridge |bin error|, friction / mass "
             f"(predict the middle on these labels: {first['middle']['friction']:.2f} / {first['middle']['mass']:.2f}).",
             "", "| epoch | train s | " + " | ".join(f"{r} D_err | {r} ridge | {r} ridge, steps avg" for r in reps) + " |",
             "|---|---|" + "---|---|---|" * len(reps)]
    for h in rows:
        cells = []
        for r in reps:
            p = h["probe"][r]
            cells += [f"{p['friction'][f]:.2f} / {p['mass'][f]:.2f}" for f in ("d_err", "ridge", "steps_mean_ridge")]
        lines.append(f"| {h['epoch']} | {h.get('train_seconds', 0):.0f} | " + " | ".join(cells) + " |")
    lines.append("")
    if "learning_curve" in figures:
        lines += ["![learning curve](learning_curve.png)", ""]
    return lines
