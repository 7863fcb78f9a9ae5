"""Collect rollout datasets of the balanced-random policy, resumably, with several processes.

A dataset is a folder that ``tensordict.TensorDict.load_memmap(path)`` loads as one TensorDict
of batch size ``[num_sequences, steps_per_sequence]`` (the torchrl rollout layout: root
observations, ``("action", field)``, ``action_vector`` and the ``"next"`` entries; see
:mod:`densephys.keys`), plus:

- ``densephys_dataset.json``: the task config, steps, number of sequences, seed, camera
  intrinsics / extrinsics, package versions, storage dtypes;
- ``done/``: one empty marker file per finished sequence.

Depth and flow are stored as float16 (0.25 mm depth steps at 0.7 m; flow to ~1e-3 px):
cast to float32 before use (:func:`densephys.data.load_dataset` does).

Resuming: the storage is pre-allocated once; each sequence is written in place and only then
marked done, so a collection killed at any moment (kill -9 included) and run again with the
same arguments writes only the unmarked sequences. Sequences are generated in chunks of
``chunk_size``, each from a freshly built scene and in order, so the content of every
sequence depends only on ``(seed, index)`` and the result is bit-identical to an
uninterrupted run's, with any number of workers. A sequence in which an object left the workspace is discarded and drawn
again with the next attempt seed (deterministically). A folder holding a dataset of another
config is never overwritten: :class:`DatasetMismatchError`.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import queue
import shutil
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from densephys import keys
from densephys.data.integrity import file_sizes, write_chunk_checksums
from densephys.data.reader import DONE_DIR, META_FILE, finished
from densephys.io import write_json

FLOAT16_KEYS = (keys.DEPTH, keys.FLOW)
MAX_ATTEMPTS = 20


class DatasetMismatchError(ValueError):
    """The target folder holds a dataset made with another configuration."""


def sequence_seed(seed: int, index: int, attempt: int = 0) -> int:
    """Episode / policy seed of sequence ``index`` (attempt ``attempt``) of a dataset seeded ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(index), int(attempt)]).generate_state(1)[0] & 0x7FFFFFFF)


def rollout_sequence(env, policy, steps: int, seed: int, index: int) -> TensorDict:
    """Roll out sequence ``index``: ``[steps]`` TensorDict, re-drawn while an object leaves the workspace."""
    for attempt in range(MAX_ATTEMPTS):
        s = sequence_seed(seed, index, attempt)
        env.set_seed(s)
        policy.set_seed(s)
        td = env.rollout(steps, policy, auto_reset=True, break_when_any_done=True)
        if td.shape[0] != steps:
            raise RuntimeError(f"sequence {index}: the env ended after {td.shape[0]} of {steps} steps; it must be "
                               f"built with max_steps={steps}")
        if not bool(td.get((keys.NEXT, keys.OUT_OF_WORKSPACE)).any()):
            return _with_redraws(td, attempt)
    raise RuntimeError(f"sequence {index}: an object left the workspace in {MAX_ATTEMPTS} attempts; check the env config")


def _with_redraws(td: TensorDict, attempt: int) -> TensorDict:
    """Record in every step how often the sequence was re-drawn (``keys.REDRAWS``)."""
    td.set(keys.REDRAWS, torch.full(td.batch_size, attempt, dtype=torch.int64))
    return td


def to_storage(td: TensorDict) -> TensorDict:
    """A rollout as a dataset stores it: without the interaction counts, depth and flow in float16."""
    td = td.exclude(keys.INTERACTION_COUNTS, (keys.NEXT, keys.INTERACTION_COUNTS)).clone(False)
    for key in td.keys(True, True):
        k = key[-1] if isinstance(key, tuple) else key
        if k in FLOAT16_KEYS:
            td.set(key, td.get(key).to(torch.float16))
    return td


def _versions() -> dict:
    import mani_skill
    import sapien
    import tensordict
    import torchrl

    return {"torch": torch.__version__, "torchrl": torchrl.__version__, "tensordict": tensordict.__version__,
            "mani_skill": mani_skill.__version__, "sapien": sapien.__version__}


def _identity(task_config: dict, steps: int, num_sequences: int, seed: int, chunk_size: int) -> dict:
    return {"task": task_config, "steps_per_sequence": steps, "num_sequences": num_sequences, "seed": seed,
            "chunk_size": chunk_size}


def _check_existing(path: Path, ident: dict) -> bool:
    """True if ``path`` already holds (part of) this dataset; raises if it holds another."""
    if path.exists() and not path.is_dir():
        raise ValueError(f"dataset path {str(path)!r} is a file; expected a folder (or a path that does not exist)")
    meta = path / META_FILE
    if not meta.exists():
        if path.exists() and any(path.iterdir()):
            raise DatasetMismatchError(f"{path} exists and is not a densephys dataset; choose an empty or new folder")
        return False
    old = json.loads(meta.read_text())
    old_ident = {k: old.get(k) for k in ident}
    if old_ident != ident:
        diffs = []
        for k in ident:
            if k == "task":
                diffs += [f"task.{f}: {old_ident['task'].get(f)!r} -> {v!r}" for f, v in ident["task"].items()
                          if old_ident["task"].get(f) != v]
            elif old_ident[k] != ident[k]:
                diffs.append(f"{k}: {old_ident[k]!r} -> {ident[k]!r}")
        raise DatasetMismatchError(
            f"{path} holds a dataset made with another config ({'; '.join(diffs)}); "
            "use another data folder or delete it")
    return True


def _allocate(path: Path, env, steps: int, num_sequences: int) -> dict:
    """Pre-allocate the memmap storage from one probe rollout's structure (zeros); returns the camera info."""
    from densephys.policies import BalancedRandomPolicy

    td = to_storage(_with_redraws(env.rollout(1, BalancedRandomPolicy(env.config), auto_reset=True), 0))
    template = td[0].zero_()
    storage = template.unsqueeze(0).unsqueeze(0).expand(num_sequences, steps).clone()
    storage.memmap_(path, num_threads=0)
    return env.camera_info()


def _collect_chunks(path: Path, task_config, steps: int, seed: int, chunks, on_done, on_chunk=None,
                    should_stop=None) -> None:
    """Generate the given chunks, each with a fresh env; write and mark unfinished sequences.

    PhysX keeps internal caches from one episode to the next (contact pairs, island order), so a
    rollout depends, at the 1e-5 m level, on what its scene simulated before. Each chunk of
    consecutive sequences therefore starts from a freshly built scene and runs its sequences in
    order: its content depends only on ``(seed, chunk)``, and a resumed chunk replays the
    finished sequences (without rewriting them) to reproduce the same state.

    ``on_done(i, steps)`` follows each sequence this call wrote, ``on_chunk(chunk)`` each chunk
    finished (written here or found marked), and ``should_stop()`` is asked before each chunk.
    """
    from densephys.envs.torchrl_env import DensePhysEnv
    from densephys.policies import BalancedRandomPolicy

    storage = TensorDict.load_memmap(path)
    done_dir = path / DONE_DIR
    env = None
    try:
        for chunk in chunks:
            if should_stop is not None and should_stop():
                return
            new = DensePhysEnv(task_config, max_steps=steps)  # built before the old one closes: no shader recompilation
            if env is not None:
                env.close()
            env = new
            policy = BalancedRandomPolicy(task_config)
            for i in chunk:
                td = rollout_sequence(env, policy, steps, seed, i)
                marker = done_dir / f"{i:07d}"
                if not marker.exists():
                    storage[i].update_(to_storage(td))
                    marker.touch()
                    on_done(i, steps)
            write_chunk_checksums(path, storage.shape[0], list(chunk))
            if on_chunk is not None:
                on_chunk(chunk)
    finally:
        if env is not None:
            env.close()


def _worker(path: str, task_config_dict: dict, steps: int, seed: int, todo, results, threads: int = 1) -> None:
    """A collection process: chunks from ``todo`` until ``None``; reports ``("seq", i, steps)`` per
    sequence written, ``("chunk", chunk)`` per chunk finished, ``("error", text)`` on failure.
    It stops by itself when its parent is gone (killed, say), instead of writing on as an orphan."""
    torch.set_num_threads(threads)
    from densephys.envs.config import TaskConfig

    cfg = TaskConfig.from_dict(task_config_dict)
    parent = os.getppid()

    def chunks():
        while True:
            chunk = todo.get()
            if chunk is None:
                return
            yield chunk

    try:
        _collect_chunks(Path(path), cfg, steps, seed, chunks(), lambda i, n: results.put(("seq", i, n)),
                        on_chunk=lambda ch: results.put(("chunk", list(ch))),
                        should_stop=lambda: os.getppid() != parent)
    except BaseException as e:  # report and stop
        results.put(("error", repr(e)))
        raise


def collect(path: str | Path, task_config, steps: int, num_sequences: int, seed: int = 0, workers: int = 1,
            progress: bool = True, min_interactions_per_worker: int = 300, chunk_size: int = 64) -> Path:
    """Collect (or finish collecting) a dataset at ``path``; see the module docs.

    Args:
        path: dataset folder (created if missing).
        task_config: :class:`~densephys.envs.config.TaskConfig` of the env.
        steps: interactions per sequence (> 0).
        num_sequences: number of sequences (> 0).
        seed: dataset seed; sequence ``i`` uses :func:`sequence_seed` ``(seed, i, attempt)``.
        workers: env processes (1 runs in this process).
        progress: show a progress bar with interactions per second.
        chunk_size: sequences generated in order from one freshly built scene (see
            :func:`_collect_chunks`); part of the dataset's identity.
        min_interactions_per_worker: use fewer processes when there is less work than this per
            process (starting a process costs ~5-8 s: imports and shader compilation).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    from densephys.envs.config import TaskConfig

    if isinstance(task_config, dict):
        task_config = TaskConfig.from_dict(task_config)
    for name, val in (("steps", steps), ("num_sequences", num_sequences), ("workers", workers), ("chunk_size", chunk_size)):
        if not isinstance(val, (int, np.integer)) or val <= 0:
            raise ValueError(f"{name} must be a positive integer, got {val!r}")
    path = Path(path)
    ident = _identity(task_config.to_dict(), int(steps), int(num_sequences), int(seed), int(chunk_size))
    # A scene kept alive for the whole call: building an env while another is alive costs 0.2 s,
    # after every scene of the process is gone ~3-6 s (shader compilation).
    kept = []

    def keeper():
        if not kept:
            from densephys.envs.torchrl_env import DensePhysEnv

            kept.append(DensePhysEnv(task_config))
        return kept[0]

    try:
        return _collect(path, task_config, steps, num_sequences, seed, workers, progress, min_interactions_per_worker,
                        chunk_size, ident, keeper)
    finally:
        for env in kept:
            env.close()


def _collect(path, task_config, steps, num_sequences, seed, workers, progress, min_interactions_per_worker,
             chunk_size, ident, keeper) -> Path:
    if not _check_existing(path, ident):
        _create(path, ident, keeper, steps, num_sequences)
    (path / DONE_DIR).mkdir(exist_ok=True)
    done = set(finished(path).tolist())
    todo = [i for i in range(num_sequences) if i not in done]
    if not todo:
        return path
    bar = tqdm(total=num_sequences, initial=len(done), desc=f"collect {path.name}", unit="seq", disable=not progress,
               dynamic_ncols=True)
    t0, interactions = time.perf_counter(), 0

    def tick(n_steps):
        nonlocal interactions
        interactions += n_steps
        bar.update(1)
        bar.set_postfix_str(f"{interactions / max(time.perf_counter() - t0, 1e-9):.1f} interactions/s")

    todo_chunks = [list(range(c, min(c + chunk_size, num_sequences))) for c in range(0, num_sequences, chunk_size)]
    todo_chunks = [ch for ch in todo_chunks if any(i not in done for i in ch)]
    workers = max(1, min(workers, len(todo) * steps // max(1, min_interactions_per_worker), len(todo_chunks)))
    try:
        if workers == 1:
            keeper()
            _collect_chunks(path, task_config, steps, seed, todo_chunks, lambda i, n: tick(n))
        else:
            _collect_in_processes(path, task_config, steps, seed, todo_chunks, workers, tick)
    finally:
        bar.close()
    left = num_sequences - len(finished(path))
    if left:
        raise RuntimeError(f"collection of {path} ended with {left} of {num_sequences} sequences unfinished; "
                           "run it again to resume")
    return path


def _create(path: Path, ident: dict, keeper, steps: int, num_sequences: int) -> None:
    """A new dataset's pre-allocated storage and metadata at ``path`` (``keeper()``: the env whose
    rollout gives the layout): allocated in a hidden sibling folder, then moved into place in one rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in path.parent.glob(f".{path.name}.alloc-*"):
        shutil.rmtree(stale, ignore_errors=True)
    tmp = path.parent / f".{path.name}.alloc-{os.getpid()}"
    tmp.mkdir()
    camera = _allocate(tmp, keeper(), steps, num_sequences)
    (tmp / DONE_DIR).mkdir()
    meta = dict(ident, float16_keys=list(FLOAT16_KEYS), camera=camera, versions=_versions(),
                created=time.strftime("%Y-%m-%d %H:%M:%S"), files=file_sizes(tmp))
    write_json(tmp / META_FILE, meta)
    if path.exists():
        path.rmdir()  # empty, checked above
    os.replace(tmp, path)


def _collect_in_processes(path: Path, task_config, steps: int, seed: int, todo_chunks: list[list[int]], workers: int,
                          tick) -> None:
    """The chunks ``todo_chunks`` collected by ``workers`` spawned processes (:func:`_worker`);
    ``tick(steps)`` after each sequence."""
    ctx = mp.get_context("spawn")
    todo_q, res_q = ctx.Queue(), ctx.Queue()
    for chunk in todo_chunks:
        todo_q.put(chunk)
    for _ in range(workers):
        todo_q.put(None)
    procs = [ctx.Process(target=_worker, args=(str(path), task_config.to_dict(), steps, seed, todo_q, res_q),
                         daemon=True) for _ in range(workers)]
    for p in procs:
        p.start()
    # wait for every chunk (not every sequence: another process may have marked some of
    # them meanwhile), and never on a worker that died without a word (a crash, the OOM killer)
    remaining = len(todo_chunks)
    try:
        while remaining:
            try:
                msg = res_q.get(timeout=5.0)
            except queue.Empty:
                if not any(p.is_alive() for p in procs) and res_q.empty():
                    codes = [p.exitcode for p in procs]
                    raise RuntimeError(f"every collection worker exited (exit codes {codes}) with "
                                       f"{remaining} chunk(s) of {path} left; run the collection again "
                                       "to resume") from None
                continue
            if msg[0] == "error":
                raise RuntimeError(f"a collection worker failed: {msg[1]}")
            if msg[0] == "chunk":
                remaining -= 1
            else:
                tick(msg[2])
    finally:
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
