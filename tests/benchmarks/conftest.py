"""Speed comparisons: a candidate and its reference are timed interleaved in the same run."""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest


def fastest_seconds(fn: Callable[[], object], *, rounds: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


@pytest.fixture
def speed_ratio(benchmark):
    """`speed_ratio(candidate, reference, rounds)` -> candidate time / reference time.

    Both are timed in alternating blocks, and each side's fastest run counts (the run least
    disturbed by other load on the machine); the candidate is
    also run through pytest-benchmark for its report, and both times land in `extra_info`.
    """

    def compare(
        candidate: Callable[[], object], reference: Callable[[], object], rounds: int = 7, blocks: int = 5
    ) -> float:
        candidate_times, reference_times = [], []
        for _ in range(blocks):
            candidate_times.append(fastest_seconds(candidate, rounds=rounds))
            reference_times.append(fastest_seconds(reference, rounds=rounds))
        cand, ref = min(candidate_times), min(reference_times)
        benchmark.extra_info.update({"candidate_s": cand, "reference_s": ref, "ratio": cand / ref})
        benchmark.pedantic(candidate, rounds=rounds, iterations=1, warmup_rounds=1)
        return cand / ref

    return compare
