"""How many threads a training or scoring process uses: torch's intra-op pool and the BLAS pools.

One thread each is the default everywhere (`pbvi-bench run`, `experts train`, every sweep
worker): on a shared two-core machine, two torch threads ran an epoch 4.5–34× slower than one.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from threadpoolctl import threadpool_limits

from pbvi_bench.checks import check_integer


def pin_threads(threads: int = 1) -> None:
    """Limit torch's intra-op threads and the BLAS/OpenMP thread pools (numpy, scipy) to `threads`.

    Raises:
        PbviError: `threads` is not an integer >= 1.
    """
    check_integer("--threads", threads, minimum=1)
    torch.set_num_threads(threads)
    threadpool_limits(limits=threads)


@contextmanager
def pinned_threads(threads: int = 1) -> Iterator[None]:
    """`pin_threads` for the block only: the caller's torch and BLAS thread counts come back after it.

    Raises:
        PbviError: `threads` is not an integer >= 1.
    """
    check_integer("--threads", threads, minimum=1)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with threadpool_limits(limits=threads):
            yield
    finally:
        torch.set_num_threads(before)
