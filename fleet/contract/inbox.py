"""One typed inbox: the queue-drain-dispatch loop of every bus node, written once.

Zenoh runs subscriber and queryable callbacks on its own threads; a node's callbacks only
:meth:`Inbox.put` (or :meth:`Inbox.feed`) an item, and one worker thread takes them in arrival
order, in batches, and handles them (so a node's state has one writer and needs no lock):

- :meth:`Inbox.take` blocks for the first item up to a timeout (``None``: until one comes,
  ``0``: not at all), then drains what is already queued without blocking, while the batch
  may grow (``more``) and up to ``max_items``. An empty batch: the timeout passed (or a
  :meth:`~Inbox.wake`).
- :meth:`Inbox.serve` is the loop: take a batch, hand it to the node's ``handle``, until
  ``stop`` is set; a stop request wakes a worker blocked on an empty inbox at once.

``T`` is the node's own item type (e.g. ``tuple[str, payload]``); the batch policy (coalesce
map states, group-commit edits) stays the node's, in ``handle`` and ``more``.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")
A = TypeVar("A")


class _Wake:
    """The item :meth:`Inbox.wake` puts: it ends a blocked take and is never returned."""


_WAKE = _Wake()


class Inbox(Generic[T]):
    """Items from any thread, taken by one worker."""

    def __init__(self) -> None:
        self._queue: queue.Queue[T | _Wake] = queue.Queue()

    def put(self, item: T) -> None:
        self._queue.put(item)

    def feed(self, convert: Callable[[A], T]) -> Callable[[A], None]:
        """A callback (for a subscriber or queryable) that puts ``convert(arg)``."""
        def callback(arg: A) -> None:
            self._queue.put(convert(arg))

        return callback

    def wake(self) -> None:
        """End a :meth:`take` blocked on the empty inbox (it returns what it has)."""
        self._queue.put(_WAKE)

    def wake_on(self, stop: threading.Event) -> threading.Thread:
        """A daemon thread that wakes the worker when ``stop`` is set."""
        def wait_then_wake() -> None:
            stop.wait()
            self.wake()

        waker = threading.Thread(target=wait_then_wake, name="inbox-stop", daemon=True)
        waker.start()
        return waker

    def take(self, timeout_s: float | None, *, more: Callable[[list[T]], bool] | None = None,
             max_items: int | None = None) -> list[T]:
        """The first item (waiting up to ``timeout_s``), then every item already queued while
        ``more(batch)`` holds and the batch is shorter than ``max_items``; [] on a timeout."""
        try:
            first = (self._queue.get(timeout=timeout_s) if timeout_s is None or timeout_s > 0
                     else self._queue.get_nowait())
        except queue.Empty:
            return []
        batch: list[T] = [] if isinstance(first, _Wake) else [first]
        while (batch and (max_items is None or len(batch) < max_items)
               and (more is None or more(batch))):
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if not isinstance(item, _Wake):
                batch.append(item)
        return batch

    def serve(self, stop: threading.Event, handle: Callable[[list[T]], None],
              timeout_s: Callable[[], float | None] = lambda: None, *,
              more: Callable[[list[T]], bool] | None = None,
              max_items: int | None = None) -> None:
        """Until ``stop``: take a batch (waiting up to ``timeout_s()``) and ``handle`` it; an
        empty batch is handled too (a timed duty fell due), except once ``stop`` is set."""
        self.wake_on(stop)
        while not stop.is_set():
            batch = self.take(timeout_s(), more=more, max_items=max_items)
            if not batch and stop.is_set():
                return
            handle(batch)
