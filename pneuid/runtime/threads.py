"""One BLAS thread for work that runs small matrices on worker processes.

The tuner's verification and the robustness study multiply and solve matrices of tens of rows.  OpenBLAS's threads do not speed these up; they spin beside the worker
processes that already use every core, and that oversubscription cost more CPU than the solves
(benchmarks/RESULTS.md, "tuner" and "robustness").  Forked workers inherit the limit.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

__all__ = ["one_blas_thread"]


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Within the block, every loaded thread pool (numpy's and scipy's OpenBLAS, OpenMP) runs one thread."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield
