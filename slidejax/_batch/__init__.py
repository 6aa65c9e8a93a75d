"""The batch engine: `plan_batch`, waves and warm starts, entry order, lanes, threads and
processes, and the chunked path."""

from ._api import plan_batch, stack_bodies

__all__ = ["plan_batch", "stack_bodies"]
