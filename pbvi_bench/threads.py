"""How many threads a training or scoring process uses: torch's intra-op pool and the BLAS pools.

One thread each is the default everywhere (`pbvi-bench run`, `experts train`, every sweep
worker): on a shared two-core machine, two torch threads ran an epoch 4.5–34× slower than one.
"""

from __future__ import annotations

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
