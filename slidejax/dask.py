"""Batches on a Dask cluster: an embedded `LocalCluster` by default, or any scheduler.

    pip install "slidejax[dask]"

`plan_batch` returns the same `Plan` as `slidejax.plan_batch`; `plan_file` writes a goal
file's plans through the resumable part writer of `slidejax batch` (`--dask` there). See the
docs' Dask page for the cluster set-ups, the faults handled and the scaling model.
"""

from slidejax._dask._api import SHARD_RANGE as SHARD_RANGE
from slidejax._dask._api import plan_batch as plan_batch
from slidejax._dask._runner import ShardFailure as ShardFailure
from slidejax._dask._runner import ShardsFailed as ShardsFailed
from slidejax._dask._to_file import plan_file as plan_file

__all__ = ["SHARD_RANGE", "ShardFailure", "ShardsFailed", "plan_batch", "plan_file"]
