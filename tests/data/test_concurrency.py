"""Processes writing into one dataset at once take turns; none corrupts it."""

from __future__ import annotations

import multiprocessing
import traceback

from lcpipe.data import add_shard, create_dataset, load_manifest, verify_dataset
from lcpipe.errors import DatasetError

from .conftest import CONFIG_JSON, make_steps, write_steps

CTX = multiprocessing.get_context("fork")


def _writer(folder, indices, barrier, errors):
    try:
        barrier.wait(timeout=30)
        for k in indices:  # write a shard, then record it, as a simulate worker does
            path = write_steps(folder / "shards" / f"shard_{k:05d}.mcap", make_steps(6, seed=k),
                               chunk_size=4096, seed=7, shard_index=k)  # fmt: skip
            add_shard(folder, path, seed=7, shard_index=k)
    except BaseException:
        errors.put(traceback.format_exc())


def test_two_processes_adding_shards_at_once_keep_both(tmp_path):
    folder = tmp_path / "ds"
    create_dataset(folder, "ds", CONFIG_JSON, "pd")
    barrier, errors = CTX.Barrier(2), CTX.Queue()
    procs = [
        CTX.Process(target=_writer, args=(folder, range(i, 16, 2), barrier, errors))
        for i in range(2)
    ]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=60)
    assert errors.empty(), errors.get()
    assert all(p.exitcode == 0 for p in procs)
    assert [s.shard_index for s in load_manifest(folder).shards] == list(range(16))
    assert verify_dataset(folder) == []


def _simulate(folder, barrier, results):
    from lcpipe.sim.runner import simulate_dataset
    from tests.conftest import TINY, make_scenario

    cfg = make_scenario(*TINY, "run.duration_s=2")
    barrier.wait(timeout=30)
    try:
        simulate_dataset(cfg, folder, shards=2, workers=1)
        results.put("ok")
    except DatasetError as exc:
        results.put(str(exc))


def test_two_simulate_runs_into_one_folder_one_is_refused(tmp_path):
    folder = tmp_path / "ds"
    barrier, results = CTX.Barrier(2), CTX.Queue()
    procs = [CTX.Process(target=_simulate, args=(folder, barrier, results)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=60)
    outcomes = sorted(results.get(timeout=5) for _ in procs)
    assert outcomes[1] == "ok" and "already exists" in outcomes[0], outcomes
    assert len(load_manifest(folder).shards) == 2
    assert verify_dataset(folder) == []
