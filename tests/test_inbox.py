"""``fleet.contract.inbox.Inbox``: the queue-drain-dispatch loop of the planner node, the
coordinator node and the map service (their end-to-end tests run it on the bus)."""

from __future__ import annotations

import threading

from fleet.contract.inbox import Inbox


def test_take_returns_the_first_item_and_everything_already_queued_in_order() -> None:
    inbox: Inbox[tuple[str, int]] = Inbox()
    for i in range(5):
        inbox.put(("edit", i))
    assert inbox.take(None) == [("edit", i) for i in range(5)]
    assert inbox.take(0) == []  # nothing left: an empty batch, at once


def test_more_and_max_items_bound_a_batch_and_leave_the_rest_queued() -> None:
    inbox: Inbox[tuple[str, int]] = Inbox()
    for item in [("edit", 1), ("edit", 2), ("snapshot", 3), ("edit", 4), ("edit", 5),
                 ("edit", 6)]:
        inbox.put(item)
    def edits(batch: list[tuple[str, int]]) -> bool:
        return batch[-1][0] == "edit"

    assert inbox.take(0, more=edits, max_items=2) == [("edit", 1), ("edit", 2)]  # max_items
    assert inbox.take(0, more=edits, max_items=2) == [("snapshot", 3)]  # a non-edit ends it
    assert inbox.take(0, more=edits, max_items=2) == [("edit", 4), ("edit", 5)]
    assert inbox.take(0) == [("edit", 6)]  # the twin: unbounded, it drains


def test_feed_converts_callback_arguments() -> None:
    inbox: Inbox[tuple[str, int]] = Inbox()
    def convert(text: str) -> tuple[str, int]:
        return ("len", len(text))

    callback = inbox.feed(convert)
    callback("four")
    assert inbox.take(0) == [("len", 4)]


def test_a_wake_ends_a_blocked_take_and_is_never_an_item() -> None:
    inbox: Inbox[int] = Inbox()
    inbox.wake()
    assert inbox.take(None) == []  # would block forever without the wake
    inbox.put(1)
    inbox.wake()
    inbox.put(2)
    assert inbox.take(None) == [1, 2]


def test_serve_handles_every_batch_from_other_threads_then_stops() -> None:
    inbox: Inbox[int] = Inbox()
    stop = threading.Event()
    seen: list[int] = []
    handled = threading.Event()

    def handle(batch: list[int]) -> None:
        seen.extend(batch)
        if len(seen) == 100:
            handled.set()

    worker = threading.Thread(target=inbox.serve, args=(stop, handle))  # blocks: no timeout
    worker.start()
    def produce(k: int) -> None:
        for i in range(10):
            inbox.put(k * 10 + i)

    producers = [threading.Thread(target=produce, args=(k,)) for k in range(10)]
    for p in producers:
        p.start()
    for p in producers:
        p.join()
    assert handled.wait(30)
    stop.set()  # wakes the worker blocked on the empty inbox
    worker.join(30)
    assert not worker.is_alive()
    assert sorted(seen) == list(range(100))
    for k in range(10):  # each producer's items in its order
        mine = [x for x in seen if x // 10 == k]
        assert mine == sorted(mine)


def test_serve_handles_empty_batches_for_timed_duties_but_not_after_stop() -> None:
    inbox: Inbox[int] = Inbox()
    stop = threading.Event()
    batches: list[list[int]] = []

    def handle(batch: list[int]) -> None:
        batches.append(batch)
        if len(batches) == 3:
            stop.set()

    inbox.serve(stop, handle, lambda: 0)  # a duty always due: an empty batch each turn
    assert batches == [[], [], []]
