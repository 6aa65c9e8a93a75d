"""Batches on a Dask cluster: the embedded local cluster or any scheduler (`slidejax.dask`).

Modules: `_cluster` (which cluster, worker environment), `_plugin` (XLA's threads on a
cluster started elsewhere), `_tasks` (what a worker runs), `_runner` (shards in flight,
faults), `_progress` (goals counted as the workers finish them), `_api` (`plan_batch`),
`_to_file` (`plan_file`, and `slidejax batch --dask`).
"""
