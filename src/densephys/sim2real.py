"""The sim-to-real check without a robot: ``python -m densephys.sim2real [dataset=...] [sequences=300]``.

Exports simulated sequences of a collected dataset as folders of depth frames
(:mod:`densephys.data.export`), exact and through a consumer depth camera's noise
(:mod:`densephys.data.depth_noise`), imports them back (:mod:`densephys.data.importer`) with each
flow estimator (:mod:`densephys.analysis.estimated_flow`), and measures the estimated flow's
endpoint error against the simulator's exact flow on the object pixels (segmentation at t), beside
zero flow's, the per-object mean-motion error and the silhouettes' agreement with the renderer's.
Writes ``<results>.md`` and ``<results>.json`` (default ``results/cpu/real_path``); the exported
folders and imported datasets stay in ``work_dir`` (delete it after).

Options (``key=value``): dataset, start (first finished sequence), sequences (``null``: all), methods,
noises (``none`` exports lossless .npy, ``kinect`` 16-bit millimetre PNG), work_dir, results.
``export_to=<folder>`` only exports (with the first of ``noises``) and measures nothing: simulated
data on estimated flow is that export, then ``python -m densephys.collect source=folder``.
``score=<run folder> train=<dataset> test=<dataset>`` scores a trained run on other datasets (for
example imported noisy ones): its flow error on ``test`` and its property probe, fit on ``train``
(:func:`densephys.training.score.score_run`); prints them and writes ``<results>.json``
(``results`` then defaults to ``<run folder>/score``).
"""

from __future__ import annotations

import dataclasses
import sys
import time

__all__ = ["CheckOptions", "main"]


@dataclasses.dataclass
class CheckOptions:
    dataset: str = "data/slide_collide-cpu/test"
    start: int = 0
    sequences: int | None = 300
    methods: list[str] = dataclasses.field(default_factory=lambda: ["rigid", "dis", "farneback"],
                                           metadata={"choices": ("rigid", "dis", "farneback")})
    noises: list[str] = dataclasses.field(default_factory=lambda: ["none", "kinect"],
                                          metadata={"choices": ("none", "kinect")})
    work_dir: str = "data/sim2real"
    results: str = "results/cpu/real_path"
    export_to: str | None = None
    score: str | None = None
    train: str | None = None
    test: str | None = None


def _rows(opts: CheckOptions, log) -> list[dict]:
    import shutil
    from pathlib import Path

    from densephys.analysis.estimated_flow import score_import
    from densephys.data.depth_noise import NOISE_MODELS
    from densephys.data.export import export_folder
    from densephys.data.importer import import_folder

    work = Path(opts.work_dir)
    rows = []
    for noise in opts.noises:
        fmt = "npy" if noise == "none" else "png"
        folder = work / f"folder-{noise}"
        shutil.rmtree(folder, ignore_errors=True)
        export_folder(opts.dataset, folder, opts.sequences, opts.start, NOISE_MODELS[noise], fmt=fmt)
        for method in opts.methods:
            out = work / f"imported-{noise}-{method}"
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            import_folder(folder, out, flow=method)
            seconds = time.perf_counter() - t0
            row = dict(score_import(opts.dataset, out), noise=noise, format=fmt, method=method,
                       import_seconds=seconds)
            log(f"noise {noise} ({fmt}), flow {method}: EPE {row['epe']:.3f} px on object pixels (zero flow "
                f"{row['zero_flow_epe']:.3f}), object motion {row['object_motion_error']:.3f} px, silhouette IoU "
                f"{row['silhouette_iou']:.4f}, {seconds:.0f} s")
            rows.append(row)
    return rows


def _score(opts: CheckOptions, args: list[str], log) -> int:
    """``score=<run>``: the run's flow error and probe on ``train`` / ``test`` (module docs)."""
    from pathlib import Path

    from densephys.io import write_json
    from densephys.training.score import score_run

    missing = [n for n in ("train", "test") if not getattr(opts, n)]
    if missing:
        print(f"error: score={opts.score} needs {' and '.join(f'{n}=<dataset>' for n in missing)}", file=sys.stderr)
        return 2
    try:
        res = score_run(opts.score, opts.train, opts.test)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    flow, rp = res["val"] or {}, res["probe"]["last_step"]["R_p"]
    log(f"{opts.score} on {opts.test}: EPE {flow.get('epe', float('nan')):.3f} px (zero flow "
        f"{flow.get('zero_flow_epe', float('nan')):.3f}); R_p D_err friction {rp['friction']['d_err']:.2f} mass "
        f"{rp['mass']['d_err']:.2f} ({res['probe']['protocol']})")
    out = Path(opts.results if "results=" in " ".join(args) else Path(opts.score) / "score").with_suffix(".json")
    write_json(out, dict(res, command=" ".join(["python -m densephys.sim2real", *args])), indent=1)
    log(f"written: {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from densephys.io import console
    from densephys.overrides import OptionError, check_overrides, parse_options

    args = list(sys.argv[1:] if argv is None else argv)
    if (code := check_overrides(args, __doc__)) is not None:
        return code
    try:
        opts = parse_options(CheckOptions, args)
    except OptionError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from densephys.analysis.estimated_flow import write_check_table

    log = console("densephys.sim2real")
    if opts.score:
        return _score(opts, args, log)
    if opts.export_to:
        from densephys.data.depth_noise import NOISE_MODELS
        from densephys.data.export import export_folder

        fmt = "npy" if opts.noises[0] == "none" else "png"
        out = export_folder(opts.dataset, opts.export_to, opts.sequences, opts.start, NOISE_MODELS[opts.noises[0]], fmt=fmt)
        log(f"exported {opts.dataset} -> {out} (noise {opts.noises[0]}, {fmt})")
        return 0
    rows = _rows(opts, log)
    md = write_check_table(rows, opts.results, dataclasses.asdict(opts), " ".join(["python -m densephys.sim2real", *args]))
    log(f"written: {md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
