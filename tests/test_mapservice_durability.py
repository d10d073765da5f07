"""Durability: ``kill -9`` the map service in the middle of a burst of edits from several
clients; after a restart every acknowledged edit is there, no rejected one is, and the
revisions have no holes or repeats."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from fleet.contract.bus import open_session
from fleet.contract.messages import AddOp, EditOp, MapChange, RemoveOp
from fleet.services.map_client import MapClient, MapServiceError, MapServiceUnreachable
from fleet.services.zone_store import ZoneStore, replay
from tests.conftest import MapServiceRunner, Router, circle_zone, wait_until

CLIENTS = 4
EDITS_PER_CLIENT = 250
KILL_AFTER_ACKS = 300


@dataclass
class Outcome:
    op: str  # "add" | "remove" | "bad" | "pair" (a batch adding <id>a and <id>b)
    zone_id: str
    status: str = "unknown"  # "acked" | "rejected" | "unknown" (in flight at the kill)
    revision: int | None = None
    ops: list[EditOp] = field(default_factory=list)

    @property
    def request_id(self) -> str:
        return f"{self.op}-{self.zone_id}"


@dataclass
class ClientLog:
    outcomes: list[Outcome] = field(default_factory=list)

    def acked(self) -> list[Outcome]:
        return [o for o in self.outcomes if o.status == "acked"]


def _ops(outcome: Outcome, east_m: float, north_m: float) -> list[EditOp]:
    if outcome.op == "remove":
        return [RemoveOp(zone_id=outcome.zone_id)]
    if outcome.op == "pair":
        return [AddOp(zone=circle_zone(f"{outcome.zone_id}a", east_m, north_m, 10.0)),
                AddOp(zone=circle_zone(f"{outcome.zone_id}b", east_m, north_m + 20.0, 10.0))]
    radius_m = 0.0 if outcome.op == "bad" else 10.0  # radius 0: rejected on purpose
    return [AddOp(zone=circle_zone(outcome.zone_id, east_m, north_m, radius_m))]


def _client_burst(router: Router, fleet: str, index: int, log: ClientLog,
                  acks: list[int], lock: threading.Lock) -> None:
    with open_session(router.settings(fleet)) as session:
        client = MapClient(session, fleet, timeout_s=3.0)
        added: list[str] = []
        for step in range(EDITS_PER_CLIENT):
            if step % 7 == 3:
                outcome = Outcome("bad", f"c{index}-bad-{step}")
            elif step % 11 == 6:
                outcome = Outcome("pair", f"c{index}-pair-{step}")
            elif step % 5 == 4 and added:
                outcome = Outcome("remove", added.pop(0))
            else:
                outcome = Outcome("add", f"c{index}-{step}")
            outcome.ops = _ops(outcome, 40.0 * step, 500.0 * index)
            log.outcomes.append(outcome)
            try:
                reply = client.edit(outcome.ops, outcome.request_id)
            except (MapServiceUnreachable, MapServiceError):
                return  # killed: this edit's fate is unknown, and it is the last one
            outcome.status = "acked" if reply.accepted else "rejected"
            outcome.revision = reply.revision if reply.accepted else None
            if reply.accepted:
                with lock:
                    acks.append(reply.revision)
                if outcome.op == "add":
                    added.append(outcome.zone_id)


def test_kill9_mid_burst_loses_no_acknowledged_edit(
    router: Router, map_service: MapServiceRunner, map_client: MapClient
) -> None:
    fleet = map_client.fleet
    logs = [ClientLog() for _ in range(CLIENTS)]
    acks: list[int] = []
    lock = threading.Lock()
    threads = [
        threading.Thread(target=_client_burst, args=(router, fleet, i, logs[i], acks, lock))
        for i in range(CLIENTS)
    ]
    for thread in threads:
        thread.start()
    try:
        wait_until(lambda: len(acks) >= KILL_AFTER_ACKS, 60, f"{KILL_AFTER_ACKS} acks")
        map_service.kill9()
    finally:
        for thread in threads:
            thread.join(timeout=30)
    assert all(not thread.is_alive() for thread in threads)
    all_outcomes = [o for log in logs for o in log.outcomes]
    assert len(acks) < CLIENTS * EDITS_PER_CLIENT, "the kill came after the burst ended"

    # The journal, straight from the SQLite file the killed process left behind.
    with ZoneStore(map_service.db_path, fleet) as store:
        journal = list(store.journal())
    last_revision = len(journal)
    assert [c.revision for c in journal] == list(range(1, last_revision + 1))  # no holes
    assert [c.previous_revision for c in journal] == list(range(last_revision))
    acked_revisions = [o.revision for o in all_outcomes if o.status == "acked"]
    assert len(set(acked_revisions)) == len(acked_revisions)  # no repeats
    assert all(r is not None and r <= last_revision for r in acked_revisions)
    _check_journal_holds_acked_edits(journal, all_outcomes)

    # Restart on the same file: exact state, sequence continues.
    map_service.start(map_client)
    snapshot = map_client.snapshot()
    assert snapshot.revision == last_revision
    replayed = replay(journal)
    assert {z.id: z for z in snapshot.zones} == replayed.zones
    _check_final_zone_set(set(replayed.zones), logs)
    assert map_client.add(circle_zone("after-restart")).revision == last_revision + 1

    # Retrying the edits whose fate was unknown, with their request ids, is safe: each is
    # applied exactly once (an edit that had committed gets its original revision back).
    unknown = [o for o in all_outcomes if o.status == "unknown"]
    for outcome in unknown:
        reply = map_client.edit(outcome.ops, outcome.request_id)
        assert reply.accepted == (outcome.op != "bad"), reply
        in_journal = [c.revision for c in journal if c.request_id == outcome.request_id]
        assert in_journal in ([], [reply.revision])  # committed before the kill: same revision
    for outcome in all_outcomes:  # and a retry of an acknowledged edit changes nothing
        if outcome.status == "acked":
            assert map_client.edit(outcome.ops, outcome.request_id).revision == outcome.revision
    assert map_client.status().revision == last_revision + 1 + sum(
        1 for o in unknown if o.op != "bad" and not any(
            c.request_id == o.request_id for c in journal))


def _check_journal_holds_acked_edits(journal: list[MapChange], outcomes: list[Outcome]) -> None:
    for outcome in outcomes:
        if outcome.status != "acked":
            continue
        assert outcome.revision is not None
        change = journal[outcome.revision - 1]
        if outcome.op == "add":
            assert [z.id for z in change.upserted] == [outcome.zone_id]
        elif outcome.op == "pair":
            assert [z.id for z in change.upserted] == [f"{outcome.zone_id}{s}" for s in "ab"]
        else:
            assert change.removed == [outcome.zone_id]
    bad_ids = {o.zone_id for o in outcomes if o.op == "bad"}
    assert not any(z.id in bad_ids for change in journal for z in change.upserted)


def _check_final_zone_set(present: set[str], logs: list[ClientLog]) -> None:
    for log in logs:
        expected: set[str] = set()
        uncertain: set[str] = set()
        for outcome in log.outcomes:
            if outcome.op == "pair":  # atomic: both zones or neither, whatever the outcome
                pair = {f"{outcome.zone_id}a", f"{outcome.zone_id}b"}
                assert len(pair & present) in (0, 2)
                if outcome.status == "acked":
                    assert pair <= present
                    expected |= pair
                elif outcome.status == "unknown":
                    uncertain |= pair
                continue
            if outcome.status == "unknown":
                uncertain.add(outcome.zone_id)
            elif outcome.status == "acked" and outcome.op == "add":
                expected.add(outcome.zone_id)
            elif outcome.status == "acked" and outcome.op == "remove":
                expected.discard(outcome.zone_id)
            else:
                assert outcome.zone_id not in present  # rejected: never entered
        mine = {z for z in present if z.startswith(f"c{logs.index(log)}-")}
        assert expected - uncertain <= mine
        assert mine - expected <= uncertain
