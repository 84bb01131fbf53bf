"""Timing helpers of the benchmarks: every figure a median over repeats, with its min and max."""

from __future__ import annotations

import statistics
import time

import jax


def timed(fn, repeats: int, keep: bool = False):
    """Median, min and max seconds of ``fn()`` over ``repeats``, after one
    warm-up; with ``keep``, also the warm-up's output."""
    out = jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    stats = {"median": statistics.median(times), "min": min(times), "max": max(times)}
    return (stats, out) if keep else stats


def first_call_s(fn) -> float:
    """Seconds of ``fn()``'s first call (tracing and compiling) beyond its second."""
    t = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(fn())
    return first - (time.perf_counter() - t)
