"""The worker plugin that limits XLA's threads on a cluster started elsewhere."""

from __future__ import annotations

import os
import sys

from distributed import WorkerPlugin

import slidejax._dask._cluster as _cluster


class LimitThreads(WorkerPlugin):
    """XLA's threads limited to the worker's own (`nthreads`), when JAX has not started yet
    in that process (an embedded cluster's workers start with the limit in place)."""

    idempotent = True
    name = "slidejax-xla-threads"

    def setup(self, worker):
        if "jax" not in sys.modules:
            os.environ["XLA_FLAGS"] = _cluster.xla_flags(
                worker.state.nthreads, os.environ.get("XLA_FLAGS", "")
            )
