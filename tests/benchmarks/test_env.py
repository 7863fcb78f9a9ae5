"""densephys.benchmarks.env: the benchmarks' summaries, on tiny workloads."""

from __future__ import annotations

import re

from densephys.benchmarks.env import bench_workers, collection_summary


def test_collection_summary_line():
    row = {"per_s": 150.0, "floor_per_s": 300.0, "resolution": 64}
    line = collection_summary(row, {1: 100.0, 2: 60.0})
    assert line == "collection: 150.0 interactions/s per process, 2.00x the floor (64x64); 2 workers 1.67x one"
    assert collection_summary(row, None) == "collection: 150.0 interactions/s per process, 2.00x the floor (64x64)"


def test_bench_workers_times_a_real_collection(tmp_path, capsys):
    out = bench_workers(sequences=2, workers=(1,), resolution=32, steps=2, folder=str(tmp_path))
    assert set(out) == {1} and out[1] > 0
    assert re.search(r"collect 2 x 2 at 32x32, 1 worker\(s\): [\d.]+ s", capsys.readouterr().out)
    assert not (tmp_path / "workers1").exists()  # each collection is removed after it is timed
