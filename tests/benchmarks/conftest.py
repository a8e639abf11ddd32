"""Speed comparisons: a candidate and its reference are timed interleaved in the same run.

Selection: every test under `tests/benchmarks/` gets the `benchmark` marker (the collection hook
below), and the default `pytest` deselects it (`addopts` in pyproject.toml); run them with
`pytest -m benchmark`. pytest-benchmark reads the same marker's keyword arguments as its options,
so a test elsewhere that carries `@pytest.mark.benchmark(...)` would be selected too: timing tests
belong in this folder.

Clock: the measured code runs in this process, and most of it on the calling thread only
(MuJoCo's `mj_step`; torch, pinned to one intra-op thread for every benchmark by
`_one_torch_thread`, whose CPU autograd also runs on the calling thread). `speed_ratio` therefore
times each call by the CPU time of the calling thread (`time.thread_time()`), not by wall time:
the time the scheduler gives other processes on a busy machine does not count. It checks that
assumption: when under 90% of the process's CPU time is on the calling thread, it fails and asks
for `clock="process"` (`time.process_time()`, all threads of this process), which the
`gymnasium.make` benchmark uses because MuJoCo's model compiler runs worker threads (a quarter of
a make's CPU time is off the calling thread). What load still leaks into CPU time (shared caches,
memory bandwidth, an SMT sibling) is what interleaving candidate and reference blocks and taking
the fastest run are for; the ratio, not an absolute time, is asserted. Wall times are recorded in
`extra_info` for comparison only, and pytest-benchmark's own report times by process CPU time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects by marker
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    # `timer` is pytest-benchmark's option: its report counts CPU time too, of every thread.
    for item in items:
        if item.path.is_relative_to(HERE):
            item.add_marker(pytest.mark.benchmark(timer=time.process_time))


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """torch on one intra-op thread during each benchmark (restored after), so CPU time is all of it."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def fastest_seconds(
    fn: Callable[[], object], *, rounds: int, warmup: int = 2
) -> tuple[float, float, float, float]:
    """Fastest of `rounds` calls after `warmup` (thread CPU, process CPU, wall), and the thread share.

    The share is the calling thread's CPU time over the process's, summed over the rounds.
    """
    for _ in range(warmup):
        fn()
    thread_times, process_times, wall_times = [], [], []
    for _ in range(rounds):
        wall, process, thread = time.perf_counter(), time.process_time(), time.thread_time()
        fn()
        thread_times.append(time.thread_time() - thread)
        process_times.append(time.process_time() - process)
        wall_times.append(time.perf_counter() - wall)
    share = sum(thread_times) / sum(process_times) if sum(process_times) > 0 else 1.0
    return min(thread_times), min(process_times), min(wall_times), share


@pytest.fixture
def speed_ratio(benchmark):
    """`speed_ratio(candidate, reference, rounds)` -> candidate CPU time / reference CPU time.

    Both are timed in alternating blocks, and each side's fastest run counts (the run least
    disturbed by other load on the machine); the candidate is also run through pytest-benchmark
    for its report, and the CPU and wall times of both land in `extra_info`. `clock="thread"`
    (the default) counts the calling thread's CPU time and refuses code that spends more than a
    tenth of its CPU time on other threads; `clock="process"` counts every thread of this process
    (for code with its own worker threads, such as MuJoCo's model compiler).
    """

    def compare(
        candidate: Callable[[], object],
        reference: Callable[[], object],
        rounds: int = 7,
        blocks: int = 5,
        clock: str = "thread",
    ) -> float:
        column = {"thread": 0, "process": 1}[clock]
        candidate_times, reference_times = [], []
        for _ in range(blocks):
            candidate_times.append(fastest_seconds(candidate, rounds=rounds))
            reference_times.append(fastest_seconds(reference, rounds=rounds))
        cand, ref = (min(t[column] for t in times) for times in (candidate_times, reference_times))
        cand_wall, ref_wall = (min(t[2] for t in times) for times in (candidate_times, reference_times))
        share = min(t[3] for t in candidate_times + reference_times)
        benchmark.extra_info.update(
            {
                "clock": clock,
                "candidate_s": cand,
                "reference_s": ref,
                "ratio": cand / ref,
                "candidate_wall_s": cand_wall,
                "reference_wall_s": ref_wall,
                "wall_ratio": cand_wall / ref_wall,
                "thread_share": share,
            }
        )
        if clock == "thread" and share < 0.9:
            raise AssertionError(
                f"only {share:.0%} of the measured CPU time is on the calling thread: "
                'time this code with clock="process"'
            )
        benchmark.pedantic(candidate, rounds=rounds, iterations=1, warmup_rounds=1)
        return cand / ref

    return compare
