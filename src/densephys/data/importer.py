"""Import a folder of real (or exported) depth sequences as a densephys dataset.

``python -m densephys.collect source=folder path=<folder> out=<dataset>`` (or :func:`import_folder`)
turns depth frames and the actions between them into the TensorDict memmap dataset the
simulator writes (:mod:`densephys.data.collect`: the same keys, shapes and dtypes, metadata,
``done/`` markers and per-chunk checksums), which :func:`densephys.data.load_dataset`,
:func:`densephys.data.sequences.load_sequences` and the main job read unchanged.

The folder (one sequence; or one sub-folder per sequence, all with the same number of frames)::

    <path>/camera.json        optional: {"intrinsic_cv": 3x3} or {"fx", "fy", "cx", "cy"};
                              optional "extrinsic_cv" (3x4 world to camera), kept in the metadata
    <path>/background.npy|png optional: depth of the empty table (else each frame's median)
    <seq>/depth_000.npy ...   frames 0..T, one per interaction boundary: frame t before interaction
                              t, frame T after the last; .npy float metres or 16-bit .png
                              millimetres (0 = no reading), one format per sequence
    <seq>/actions.json|csv    T actions: type (slide | collide | slow_push), object (slot), direction
                              (0-15), speed (0-3), side (0-1 or left / right); a field that does not
                              apply may be left out. JSON: a list of objects; CSV: a header row
    <seq>/objects.json        optional: {"positions": [[column, row], ...]} of each slot in frame 0
                              (else the silhouettes of frame 0 from left to right)
    <seq>/labels.json         optional: per slot "mass" (kg), "friction", "mass_bin", "friction_bin",
                              "material" (unknown: null / -1; bins from mass and friction if absent)

What is estimated from the images alone: the silhouettes (:func:`densephys.analysis.silhouettes.silhouettes`,
OpenCV background subtraction on the frames as read, a pixel without a reading taking its
neighbours' side; the stored depth is filled by OpenCV inpainting), their
slots (:func:`densephys.analysis.estimated_flow.track_silhouettes`) and the flow of each
interaction (:class:`densephys.analysis.estimated_flow.FlowEstimator`), stored as
``("next", "flow")`` and so, one step later, as the observed flow the model reads. Poses are
unknown (NaN), and so are properties without labels.

Bad input is refused before anything is written, with the file and the field named
(:class:`FolderError`): a missing frame, frames of different sizes or formats, depth in the wrong
unit (all zeros, or over 10 m), an action file of the wrong length, an unknown action type or a
field out of range, an acted-on object without a silhouette.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import time
from pathlib import Path

import cv2
import numpy as np

from densephys import actions as A

__all__ = ["FolderError", "MAX_DEPTH", "find_sequences", "fill_holes", "import_folder", "read_actions", "read_camera",
           "read_frames", "to_tensordict"]

MAX_DEPTH = 10.0
"""Metres: a frame with a larger reading is refused (the wrong unit, most likely)."""
_FRAME = re.compile(r"^depth_(\d+)\.(npy|png)$")
_FIELD_RANGES = {"direction": A.NUM_DIRECTIONS, "speed": A.NUM_SPEEDS, "side": A.NUM_SIDES}
_NEEDS = {"slide": ("direction", "speed"), "collide": ("side",), "slow_push": ("direction",)}


class FolderError(ValueError):
    """A folder that cannot be imported; the message names the file and the field."""


def find_sequences(path: str | Path) -> list[Path]:
    """The sequence folders under ``path``: itself if it holds frames, else its sub-folders that do."""
    path = Path(path)
    if not path.is_dir():
        raise FolderError(f"path={path}: not a folder")
    has_frames = lambda p: any(_FRAME.match(f.name) for f in p.iterdir())  # noqa: E731
    if has_frames(path):
        return [path]
    seqs = sorted(p for p in path.iterdir() if p.is_dir() and has_frames(p))
    if not seqs:
        raise FolderError(f"{path}: no depth frames (depth_<t>.npy or depth_<t>.png) in it or its sub-folders")
    return seqs


def _read_frame(path: Path) -> np.ndarray:
    """``[H, W]`` float32 metres of one frame file, its unit checked; no reading (0, NaN) -> 0."""
    if path.suffix == ".npy":
        d = np.load(path, allow_pickle=False)
        if d.ndim == 3 and d.shape[0] == 1:
            d = d[0]
        if d.ndim != 2 or not np.issubdtype(d.dtype, np.floating):
            raise FolderError(f"{path}: expected a [H, W] float array of metres, got {d.dtype} of shape {d.shape}")
        d = np.nan_to_num(d.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        unit = "metres (.npy)"
    else:
        d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if d is None or d.ndim != 2 or d.dtype != np.uint16:
            got = "unreadable" if d is None else f"{d.dtype} with shape {d.shape}"
            raise FolderError(f"{path}: expected a single-channel 16-bit PNG of millimetres, got {got}")
        d = d.astype(np.float32) / 1000.0
        unit = "millimetres (.png)"
    if (d < 0).any():
        raise FolderError(f"{path}: negative depth {float(d.min()):.3f}; expected {unit}, 0 where there is no reading")
    if not (d > 0).any():
        raise FolderError(f"{path}: depth is all zeros (no reading at all); expected {unit}")
    if d.max() > MAX_DEPTH:
        raise FolderError(f"{path}: depth up to {float(d.max()):.1f} m, over {MAX_DEPTH:g} m: the wrong unit? "
                          f"expected {unit}")
    return d


def read_frames(folder: Path) -> np.ndarray:
    """``[T + 1, H, W]`` float32 metres of a sequence folder's frames (checked: contiguous from 0,
    one format, one size)."""
    found = {}
    for f in folder.iterdir():
        if m := _FRAME.match(f.name):
            found.setdefault(m.group(2), {})[int(m.group(1))] = f
    if len(found) > 1:
        raise FolderError(f"{folder}: frames in both .npy and .png; use one format per sequence")
    (fmt, files), = found.items()
    last = max(files)
    missing = [f"depth_{t:03d}.{fmt}" for t in range(last + 1) if t not in files]
    if missing:
        raise FolderError(f"{folder}: missing frame {missing[0]} (frames 0..{last} expected, "
                          f"{len(missing)} missing)")
    if last < 1:
        raise FolderError(f"{folder}: one frame only; a sequence needs a frame before and after each interaction")
    frames = []
    for t in range(last + 1):
        d = _read_frame(files[t])
        if frames and d.shape != frames[0].shape:
            raise FolderError(f"{files[t]}: {d.shape[1]}x{d.shape[0]} (width x height), expected "
                              f"{frames[0].shape[1]}x{frames[0].shape[0]} like {files[0].name}")
        frames.append(d)
    return np.stack(frames)


def _action_rows(folder: Path) -> tuple[Path, list[dict]]:
    jf, cf = folder / "actions.json", folder / "actions.csv"
    if jf.exists():
        rows = json.loads(jf.read_text())
        rows = rows.get("actions") if isinstance(rows, dict) else rows
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise FolderError(f"{jf}: expected a list of actions (objects with type, object, direction, speed, side)")
        return jf, rows
    if cf.exists():
        with open(cf, newline="") as fh:
            return cf, [{k.strip(): v.strip() for k, v in r.items() if k is not None and v not in (None, "")}
                        for r in csv.DictReader(fh)]
    raise FolderError(f"{folder}: no actions.json or actions.csv")


def _int_field(file: Path, i: int, row: dict, field: str, limit: int | None) -> int:
    value = row.get(field)
    if field == "side" and isinstance(value, str) and value.lower() in ("left", "right"):
        return ("left", "right").index(value.lower())
    try:
        out = int(value)
        if out != float(value):
            raise ValueError
    except (TypeError, ValueError):
        raise FolderError(f"{file}: action {i}: field {field!r} is {value!r}; expected an integer") from None
    if out < 0 or (limit is not None and out >= limit):
        raise FolderError(f"{file}: action {i}: field {field!r} is {out}; expected 0..{(limit or 1) - 1}"
                          if limit else f"{file}: action {i}: field {field!r} is {out}; expected >= 0")
    return out


def read_actions(folder: Path, steps: int) -> tuple[Path, list[dict[str, int]]]:
    """The ``steps`` actions of a sequence folder as dicts of the action's integer fields (checked)."""
    file, rows = _action_rows(folder)
    if len(rows) != steps:
        raise FolderError(f"{file}: {len(rows)} actions for {steps + 1} frames; expected {steps} (one per "
                          "interaction, between consecutive frames)")
    out = []
    for i, row in enumerate(rows):
        kind = str(row.get("type", "")).strip()
        if kind not in A.INTERACTIONS:
            raise FolderError(f"{file}: action {i}: field 'type' is {row.get('type')!r}; expected one of "
                              f"{', '.join(A.INTERACTIONS)}")
        act = {"type": A.INTERACTIONS.index(kind), "object": _int_field(file, i, row, "object", None)}
        for field, limit in _FIELD_RANGES.items():
            needed = field in _NEEDS[kind]
            act[field] = _int_field(file, i, row, field, limit) if needed or row.get(field) is not None else 0
        out.append(act)
    return file, out


def read_camera(path: Path, shape: tuple[int, int]) -> dict | None:
    """``camera.json`` of the folder as dataset metadata (``intrinsic_cv`` and, if given,
    ``extrinsic_cv`` / ``cam2world_gl``), or None without one."""
    f = Path(path) / "camera.json"
    if not f.exists():
        return None
    info = json.loads(f.read_text())
    if "intrinsic_cv" in info:
        k = np.asarray(info["intrinsic_cv"], dtype=np.float64)
    elif all(n in info for n in ("fx", "fy", "cx", "cy")):
        k = np.array([[info["fx"], 0, info["cx"]], [0, info["fy"], info["cy"]], [0, 0, 1]], dtype=np.float64)
    else:
        raise FolderError(f"{f}: expected 'intrinsic_cv' (3x3) or 'fx', 'fy', 'cx', 'cy'")
    if k.shape != (3, 3) or not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise FolderError(f"{f}: field 'intrinsic_cv' must be a 3x3 camera matrix with positive focal lengths")
    h, w = shape
    for name, size in (("width", w), ("height", h)):
        if name in info and int(info[name]) != size:
            raise FolderError(f"{f}: field {name!r} is {info[name]}, but the frames are {w}x{h}")
    out = {"width": w, "height": h, "intrinsic_cv": k.tolist()}
    for name, shp in (("extrinsic_cv", (3, 4)), ("cam2world_gl", (4, 4))):
        if name in info:
            if np.asarray(info[name]).shape != shp:
                raise FolderError(f"{f}: field {name!r} must be {shp[0]}x{shp[1]}")
            out[name] = np.asarray(info[name], dtype=np.float64).tolist()
    return out


def read_background(path: Path, shape: tuple[int, int]) -> np.ndarray | None:
    """The empty table's depth (``background.npy`` / ``background.png``), or None."""
    for name in ("background.npy", "background.png"):
        f = Path(path) / name
        if f.exists():
            d = _read_frame(f)
            if d.shape != shape:
                raise FolderError(f"{f}: {d.shape[1]}x{d.shape[0]}, expected {shape[1]}x{shape[0]} like the frames")
            return fill_holes(d)
    return None


def fill_holes(depth: np.ndarray) -> np.ndarray:
    """``[H, W]`` depth with the pixels without a reading (0) filled by OpenCV inpainting
    (Navier-Stokes; OpenCV's Telea method gives values far out of range on float images), clipped
    to the range of the readings."""
    holes = depth <= 0
    if not holes.any():
        return depth
    filled = cv2.inpaint(depth.astype(np.float32), holes.astype(np.uint8), 2, cv2.INPAINT_NS)
    valid = depth[~holes]
    return np.where(holes, np.clip(filled, valid.min(), valid.max()), depth).astype(np.float32)


def _read_labels(folder: Path, slots: int) -> dict[str, np.ndarray]:
    """Per-slot labels (``labels.json``; unknown: NaN / -1), bins from values where not given."""
    from densephys.envs.properties import Properties

    f = folder / "labels.json"
    raw = json.loads(f.read_text()) if f.exists() else {}
    if not isinstance(raw, dict):
        raise FolderError(f"{f}: expected an object with per-slot lists (mass, friction, mass_bin, friction_bin, material)")

    def column(name: str, fill, dtype):
        vals = list(raw.get(name) or [])
        if len(vals) > slots:
            raise FolderError(f"{f}: field {name!r} has {len(vals)} values for {slots} object slot(s)")
        vals = [fill if v is None else v for v in vals] + [fill] * (slots - len(vals))
        return np.asarray(vals, dtype=dtype)

    out = {"mass": column("mass", np.nan, np.float32), "friction": column("friction", np.nan, np.float32)}
    props = Properties(out["mass"].astype(np.float64), out["friction"].astype(np.float64), np.zeros(slots))
    for name, derived, known in (("mass_bin", props.mass_bin, out["mass"]), ("friction_bin", props.friction_bin,
                                                                              out["friction"])):
        given = column(name, -1, np.int64)
        out[name] = np.where(given >= 0, given, np.where(np.isfinite(known), derived, -1)).astype(np.int64)
    out["material"] = column("material", -1, np.int64)
    out["shape_id"] = column("shape_id", -1, np.int64)
    return out


def _first_positions(folder: Path) -> np.ndarray | None:
    f = folder / "objects.json"
    if not f.exists():
        return None
    pos = json.loads(f.read_text()).get("positions")
    try:
        arr = np.asarray([[np.nan, np.nan] if p is None else p for p in pos], dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.ndim != 2 or arr.shape[1] != 2:
        raise FolderError(f"{f}: field 'positions' must be a list of [column, row] pixel positions, one per slot")
    return arr


def _read_sequence(folder: Path, background, silhouette_kw: dict, max_objects: int | None) -> dict:
    """One sequence folder read and checked, its silhouettes found and numbered (no flow yet)."""
    from densephys.analysis.estimated_flow import track_silhouettes
    from densephys.analysis.silhouettes import silhouettes

    frames = read_frames(folder)
    afile, acts = read_actions(folder, len(frames) - 1)
    positions = _first_positions(folder)
    depth = np.stack([fill_holes(f) for f in frames])
    # the silhouettes from the frames as read: a lost pixel takes its valid neighbours' side (the
    # inpainted depth between an object and the table would put every lost table pixel beside it
    # in the object); the model reads the filled depth
    comps = [silhouettes(f, background=background, **silhouette_kw) for f in frames]
    n_slots = len(positions) if positions is not None else int(comps[0].max())
    if max_objects is not None and n_slots > max_objects:
        raise FolderError(f"{folder}: {n_slots} objects in frame 0, more than max_objects={max_objects}")
    slots = track_silhouettes(comps, [a["object"] for a in acts], n_slots, positions)
    for t, a in enumerate(acts):
        if a["object"] >= n_slots or not (slots[t] == a["object"] + 1).any():
            raise FolderError(f"{afile}: action {t}: field 'object' is {a['object']}, but frame {t} has no "
                              f"silhouette of that slot ({n_slots} object(s) found in frame 0)")
    return {"folder": folder, "depth": depth, "slots": slots, "flow_slots": grow_into_holes(slots, frames <= 0),
            "actions": acts, "num_slots": n_slots,
            "labels": _read_labels(folder, n_slots), "holes": float((frames <= 0).mean()),
            "missing": int(sum((~np.isin(np.arange(1, n_slots + 1), s)).sum() for s in slots))}


def grow_into_holes(slots: np.ndarray, holes: np.ndarray) -> np.ndarray:
    """Slot images ``[T, H, W]`` grown by one pixel into the pixels without a reading (``holes``):
    where the flow is estimated. A lost pixel beside an object may be the object's or the table's
    (the silhouette keeps the side its neighbours vote for); it moves with the object, as its
    pixels may, rather than keep a flow of 0 on an object pixel."""
    kernel = np.ones((3, 3), np.uint8)
    grown = [np.where(h & (s == 0), cv2.dilate(s.astype(np.uint8), kernel), s).astype(s.dtype)
             for s, h in zip(slots, holes)]
    return np.stack(grown)


def _estimate(seq: dict, estimator, intrinsic, background) -> np.ndarray:
    """``[T, 2, H, W]`` estimated flow of each interaction of a sequence (on its slots grown into
    the holes beside them, :func:`grow_into_holes`)."""
    d, s = seq["depth"], seq["flow_slots"]
    k = None if intrinsic is None else np.asarray(intrinsic)
    return np.stack([estimator(d[t], d[t + 1], s[t], s[t + 1], k, background) for t in range(len(d) - 1)])


def _physics(seqs: list[dict], slots: int, steps: int):
    import torch

    def field(name, fill, dtype):
        arr = np.full((len(seqs), slots), fill, dtype=dtype)
        for i, q in enumerate(seqs):
            arr[i, :q["num_slots"]] = q["labels"][name]
        return torch.from_numpy(arr)[:, None].expand(-1, steps, -1).clone()

    present = np.zeros((len(seqs), slots), dtype=bool)
    for i, q in enumerate(seqs):
        present[i, np.unique(q["slots"][0][q["slots"][0] > 0]) - 1] = True
    from densephys import keys

    return {keys.MASS: field("mass", np.nan, np.float32), keys.FRICTION: field("friction", np.nan, np.float32),
            keys.MATERIAL: field("material", -1, np.int64), keys.MASS_BIN: field("mass_bin", -1, np.int64),
            keys.FRICTION_BIN: field("friction_bin", -1, np.int64), keys.SHAPE_ID: field("shape_id", -1, np.int64),
            keys.PRESENT: torch.from_numpy(present)[:, None].expand(-1, steps, -1).clone()}


def to_tensordict(seqs: list[dict], flows: list[np.ndarray], slots: int):
    """The ``[N, T]`` TensorDict of imported sequences, in the simulator's layout (:mod:`densephys.keys`)."""
    import torch
    from tensordict import TensorDict

    from densephys import keys
    from densephys.data.sequences import observed_flow

    n, steps = len(seqs), len(seqs[0]["actions"])
    depth = torch.from_numpy(np.stack([q["depth"] for q in seqs]))[:, :, None]  # [N, T + 1, 1, H, W]
    seg = torch.from_numpy(np.stack([q["slots"] for q in seqs]))  # [N, T + 1, H, W]
    flow = torch.from_numpy(np.stack(flows))  # [N, T, 2, H, W]
    is_init = torch.zeros(n, steps, 1, dtype=torch.bool)
    is_init[:, 0] = True
    last = torch.zeros(n, steps, 1, dtype=torch.bool)
    last[:, -1] = True
    false = torch.zeros(n, steps, 1, dtype=torch.bool)
    action = TensorDict({f: torch.tensor([[a[f] for a in q["actions"]] for q in seqs], dtype=torch.int64)
                         for f in A.FIELD_NAMES}, batch_size=[n, steps])
    pose = torch.full((n, steps, slots, 7), float("nan"))
    physics = _physics(seqs, slots, steps)
    td = TensorDict({
        keys.DEPTH: depth[:, :-1], keys.SEGMENTATION: seg[:, :-1], keys.FLOW: observed_flow(flow, is_init),
        keys.OBJECT_POSE: pose, keys.OUT_OF_WORKSPACE: false, keys.IS_INIT: is_init, keys.DONE: false,
        keys.TERMINATED: false, keys.TRUNCATED: false, keys.PHYSICS: physics, keys.ACTION: action,
        keys.ACTION_VECTOR: A.encode_action(action, seg[:, :-1], slots),
        keys.REDRAWS: torch.zeros(n, steps, dtype=torch.int64),
        keys.NEXT: {keys.DEPTH: depth[:, 1:], keys.SEGMENTATION: seg[:, 1:], keys.FLOW: flow,
                    keys.OBJECT_POSE: pose.clone(), keys.OUT_OF_WORKSPACE: false, keys.IS_INIT: false,
                    keys.REWARD: torch.zeros(n, steps, 1), keys.DONE: last, keys.TERMINATED: false,
                    keys.TRUNCATED: last, keys.PHYSICS: {k: v.clone() for k, v in physics.items()}},
    }, batch_size=[n, steps])
    return td


def _versions() -> dict:
    import tensordict
    import torch

    return {"torch": torch.__version__, "tensordict": tensordict.__version__, "opencv": cv2.__version__}


def _write_dataset(out: Path, td, meta: dict, chunk_size: int) -> None:
    """``td`` stored at ``out`` as a collected dataset (memmaps, done markers, checksums, metadata),
    written in a hidden sibling folder and moved into place in one rename."""
    from densephys.data.collect import FLOAT16_KEYS, to_storage
    from densephys.data.integrity import file_sizes, write_chunk_checksums
    from densephys.data.reader import DONE_DIR, META_FILE
    from densephys.io import write_json

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.import-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        to_storage(td).memmap_(tmp, num_threads=0)
        n = td.shape[0]
        (tmp / DONE_DIR).mkdir()
        for i in range(n):
            (tmp / DONE_DIR / f"{i:07d}").touch()
        for c in range(0, n, chunk_size):
            write_chunk_checksums(tmp, n, list(range(c, min(c + chunk_size, n))))
        write_json(tmp / META_FILE, dict(meta, float16_keys=list(FLOAT16_KEYS), versions=_versions(),
                                         created=time.strftime("%Y-%m-%d %H:%M:%S"), files=file_sizes(tmp)))
        if out.exists():
            out.rmdir()  # empty, checked before
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _check_alike(seqs: list[dict]) -> None:
    first = seqs[0]
    for q in seqs[1:]:
        if q["depth"].shape != first["depth"].shape:
            (t1, h1, w1), (t0, h0, w0) = q["depth"].shape, first["depth"].shape
            raise FolderError(f"{q['folder']}: {t1} frames of {w1}x{h1}, expected {t0} frames of {w0}x{h0} like "
                              f"{first['folder'].name} (every sequence of a dataset has the same length and size)")


def _meta(path: Path, seqs: list[dict], slots: int, camera, estimator, silhouette_kw: dict) -> dict:
    from dataclasses import asdict

    from densephys.data.export import read_source

    source = read_source(path)
    ident = dict((source or {}).get("identity") or {})
    task = ident.get("task") or {"resolution": int(seqs[0]["depth"].shape[-1]), "max_objects": slots}
    return {"task": task, "steps_per_sequence": len(seqs[0]["actions"]), "num_sequences": len(seqs),
            "seed": ident.get("seed", 0), "chunk_size": int(ident.get("chunk_size") or 64), "camera": camera,
            "imported": {"path": str(path), "flow": asdict(estimator), "silhouettes": silhouette_kw,
                         "exported_from": source, "sequences": [str(q["folder"].relative_to(path)) for q in seqs],
                         "pixels_without_reading": float(np.mean([q["holes"] for q in seqs])),
                         "slot_frames_without_silhouette": int(sum(q["missing"] for q in seqs))}}


def import_folder(path: str | Path, out: str | Path, flow: str = "rigid", max_objects: int | None = None,
                  min_height: float = 0.005, min_area: int = 3, progress: bool = False, estimator=None) -> Path:
    """Import the folder ``path`` (layout: module docs) as a dataset at ``out``.

    Args:
        path: the folder of frames (one sequence, or one sub-folder per sequence).
        out: the dataset folder to write (must not exist or be empty).
        flow: the flow estimator's method (:data:`densephys.analysis.estimated_flow.METHODS`).
        max_objects: object slots of the dataset (default: the exported source's, else the most
            objects a sequence has).
        min_height / min_area: silhouettes: metres above the table, smallest component in pixels.
        estimator: a :class:`~densephys.analysis.estimated_flow.FlowEstimator` (overrides ``flow``).

    Raises:
        FolderError: bad input, naming the file and the field; nothing is written then.
    """
    from tqdm.auto import tqdm

    from densephys.analysis.estimated_flow import FlowEstimator
    from densephys.data.export import read_source

    path, out = Path(path), Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FolderError(f"out={out}: exists and is not an empty folder; choose a new one")
    estimator = estimator or FlowEstimator(method=flow)
    folders = find_sequences(path)
    shape = read_frames(folders[0]).shape[1:]
    background = read_background(path, shape)
    camera = read_camera(path, shape)
    src_task = ((read_source(path) or {}).get("identity") or {}).get("task") or {}
    max_objects = max_objects or src_task.get("max_objects")
    kw = {"min_height": float(min_height), "min_area": int(min_area)}
    seqs = [_read_sequence(f, background, kw, max_objects) for f in tqdm(folders, desc="read", disable=not progress)]
    _check_alike(seqs)
    slots = int(max_objects or max(q["num_slots"] for q in seqs))
    intrinsic = None if camera is None else camera["intrinsic_cv"]
    flows = [_estimate(q, estimator, intrinsic, background) for q in tqdm(seqs, desc="flow", disable=not progress)]
    td = to_tensordict(seqs, flows, slots)
    meta = _meta(path, seqs, slots, camera, estimator, kw)
    _write_dataset(out, td, meta, meta["chunk_size"])
    return out
