"""Fixed costs of single array operations that shaped the trainer and the simulator's hot paths.

Run by hand:  python benchmarks/bench_ops.py [--repeat 3000] [--busy-core]

``--busy-core`` keeps one other process spinning meanwhile (a second job on a 2-core machine).

Each line is the mean time of one call, measured side by side in one process, one thread:

* one multiply of two batch-sized vectors (256 float32) in torch and in numpy — why the update
  is numpy (``lcpipe/rl/gradients.py``);
* ReLU on a batch × hidden array (256 × 650) as ``np.maximum`` against the scalar 0 and against a
  zero array of the same shape (``NetArrays.activate``);
* the first layer's matrix product (256 × 11 @ 11 × 650) with OpenBLAS's own thread pool and
  bounded to one thread (``threadpool_limits``, as ``lcpipe.rl.trainer.train`` does);
* ``np.flatnonzero`` vs ``mask.nonzero()[0]``, and an array compared with an ``IntEnum`` member vs
  a numpy integer, on 100 elements (``lcpipe/sim``).
"""

from __future__ import annotations

import argparse
import enum
import multiprocessing
import timeit

import numpy as np
import torch
from threadpoolctl import threadpool_limits


class Status(enum.IntEnum):
    KEEPING = 0
    CHANGING = 1


def spin() -> None:
    while True:
        pass


def per_call_us(fn, repeat: int) -> float:
    fn()
    return timeit.timeit(fn, number=repeat) / repeat * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3000)
    ap.add_argument("--busy-core", action="store_true")
    args = ap.parse_args()
    n = args.repeat
    busy = multiprocessing.get_context("spawn").Process(target=spin, daemon=True)
    if args.busy_core:
        busy.start()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)

    a, b = rng.random(256, dtype=np.float32), rng.random(256, dtype=np.float32)
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    z = rng.normal(size=(256, 650)).astype(np.float32)
    h, zeros = np.empty_like(z), np.zeros_like(z)
    x1 = rng.normal(size=(256, 11)).astype(np.float32)
    w1 = rng.normal(size=(11, 650)).astype(np.float32)
    mask = rng.random(100) < 0.3
    status = rng.integers(0, 2, 100).astype(np.int8)
    changing = np.int8(Status.CHANGING)

    rows = [
        ("multiply 256 float32: torch", per_call_us(lambda: ta * tb, n)),
        ("multiply 256 float32: numpy", per_call_us(lambda: a * b, n)),
        ("ReLU 256x650: np.maximum(z, 0.0)", per_call_us(lambda: np.maximum(z, 0.0, out=h), n)),
        ("ReLU 256x650: np.maximum(z, zeros)", per_call_us(lambda: np.maximum(z, zeros, out=h), n)),
        ("matmul 256x11 @ 11x650: OpenBLAS threads", per_call_us(lambda: x1 @ w1, n)),
    ]
    with threadpool_limits(limits=1, user_api="blas"):
        rows.append(("matmul 256x11 @ 11x650: 1 BLAS thread", per_call_us(lambda: x1 @ w1, n)))
    rows += [
        ("np.flatnonzero(mask), 100", per_call_us(lambda: np.flatnonzero(mask), n)),
        ("mask.nonzero()[0], 100", per_call_us(lambda: mask.nonzero()[0], n)),
        ("status == IntEnum member, 100", per_call_us(lambda: status == Status.CHANGING, n)),
        ("status == numpy integer, 100", per_call_us(lambda: status == changing, n)),
    ]
    if args.busy_core:
        busy.terminate()
    for name, us in rows:
        print(f"{name:44s} {us:8.1f} us")


if __name__ == "__main__":
    main()
