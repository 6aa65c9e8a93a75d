"""Goals counted as they finish on the workers: a shard's task reports its finished rows at
chunk boundaries (`plan_batch`'s `on_chunk`) as Dask events on a topic of its run
(`Worker.log_event`), and the client adds them up (`Client.subscribe_topic`).

A task that runs again (its worker died, or it raised and is retried) reports from 0 again,
and events can arrive after the shard's result: the client keeps, per shard, the most rows
it has counted, so no goal is counted twice, and a shard that fails for good gives its
counted rows back. Events are rate-limited on the worker (`INTERVAL`), so that a run of small
chunks does not flood the scheduler.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable

INTERVAL = 0.2  # seconds between a task's progress events


def reporter(report, n: int) -> Callable | None:
    """`plan_batch`'s `on_chunk` for a shard of `n` rows whose progress goes to `report`
    ((topic, shard name), or None: no reports)."""
    if report is None:
        return None
    import distributed

    topic, name = report
    worker = distributed.get_worker()
    state = {"done": 0, "sent": -float("inf")}

    def on_chunk(start, chunk):
        state["done"] = max(state["done"], start + len(chunk.status))
        now = time.monotonic()
        if now - state["sent"] >= INTERVAL or state["done"] == n:
            state["sent"] = now
            worker.log_event(topic, [name, state["done"]])

    return on_chunk


class Progress:
    """The client's count of finished goals across the cluster, handed to `update(increment)`
    (under a lock: events arrive on the client's event-loop thread)."""

    def __init__(self, client, update: Callable):
        self.client, self.update = client, update
        self.topic = f"slidejax-progress-{uuid.uuid4().hex[:8]}"
        self.counted: dict[str, int] = {}
        self.closed: set[str] = set()
        self.lock = threading.Lock()
        client.subscribe_topic(self.topic, self._event)

    def report(self, name: str):
        """What a task of shard `name` needs to report (`reporter`)."""
        return (self.topic, name)

    def _event(self, event):
        name, done = event[1]
        self.reached(str(name), int(done))

    def reached(self, name: str, done: int):
        """Shard `name` has `done` rows finished (a report, or its result)."""
        with self.lock:
            before = self.counted.get(name, 0)
            if name in self.closed or done <= before:
                return
            self.counted[name] = done
            self.update(done - before)

    def delivered(self, name: str, rows: int):
        self.reached(name, rows)
        with self.lock:
            self.closed.add(name)

    def failed(self, name: str):
        with self.lock:
            self.closed.add(name)
            lost = self.counted.pop(name, 0)
            if lost:
                self.update(-lost)

    def close(self):
        self.client.unsubscribe_topic(self.topic)
