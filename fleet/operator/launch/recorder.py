"""The launcher's recorder: what the fleet publishes during a ``fleet up`` run.

Every telemetry, progress, path, mission, intent and allocation sample goes, as received (with
its monotonic receive time), to ``<name>.jsonl`` in the run directory, and is folded into the
launcher's view of each UAV (:class:`UavView`, the live table and the summary), the telemetry
tracks, the paths and the intents. The bus callbacks run on Zenoh's threads: one lock guards
it all.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import declare_topic_subscriber
from fleet.contract.geodesy import LocalFrame
from fleet.operator.launch.incursions import TrackPoint

#: The run directory's ``<name>.jsonl`` files.
FILES = ("telemetry", "progress", "paths", "events", "missions", "allocation", "intents")


@dataclass
class UavView:
    """What the launcher knows of one UAV (for the live table and the summary)."""

    id: str
    assigned: list[str]
    state: str = "starting"
    targets_done: set[str] = field(default_factory=set)
    path_revision: int = 0
    map_revision: int = -1  # the map revision the latest path was made for
    paths: int = 0
    repairs: int = 0
    complete: bool = False
    unreachable: list[str] = field(default_factory=list)
    last_seen: float = 0.0


@dataclass
class ZoneEventRecord:
    at_s: float
    what: str  # "add" or "remove"
    zone_id: str
    accepted_at: float = math.nan  # monotonic wall time
    revision: int = -1
    error: str = ""



class Recorder:
    """The run's record; :meth:`open` the files before the first sample, :meth:`close` them
    after the last."""

    def __init__(self, frame: LocalFrame, views: dict[str, UavView]) -> None:
        self.frame = frame
        self.views = views
        self.tracks: dict[str, list[TrackPoint]] = {uav: [] for uav in views}
        self.paths: list[tuple[float, wire.Path]] = []
        self.intents: list[wire.Intent] = []
        self.lost: set[str] = set()
        self.unassigned: dict[str, str] = {}
        self.lock = threading.Lock()
        self._files: dict[str, IO[str]] = {}

    def open(self, run_dir: Path) -> None:
        for name in FILES:
            self._files[name] = open(run_dir / f"{name}.jsonl", "w", buffering=1)  # noqa: SIM115

    def close(self) -> None:
        for f in self._files.values():
            f.close()

    def write(self, name: str, entry: dict[str, Any]) -> None:
        """One line of ``<name>.jsonl`` (the launcher's own records: zone events)."""
        with self.lock:
            self._files[name].write(json.dumps(entry) + "\n")

    def record(self, name: str, payload: bytes) -> None:
        now = time.monotonic()
        try:
            msg = wire.parse_message(payload)
        except ValueError:
            return
        with self.lock:
            self._files[name].write(json.dumps({"t": now, "msg": json.loads(payload)}) + "\n")
            if isinstance(msg, wire.Telemetry) and msg.uav_id in self.views:
                v = self.views[msg.uav_id]
                v.state, v.path_revision, v.last_seen = msg.state.value, msg.path_revision, now
                v.targets_done |= set(msg.targets_done)
                self.tracks[msg.uav_id].append(TrackPoint(now, *self.frame.to_local(
                    *msg.position)))
            elif isinstance(msg, wire.Progress) and msg.uav_id in self.views:
                v = self.views[msg.uav_id]
                if msg.event == "target_reached" and msg.target_id:
                    v.targets_done.add(msg.target_id)
                if msg.event == "mission_complete":
                    v.complete = True
            elif isinstance(msg, wire.Mission) and msg.uav_id in self.views:
                v = self.views[msg.uav_id]  # the new mission, and what it visited before
                ids = [t.id for t in msg.targets]
                v.assigned = ids + [t for t in v.assigned if t in v.targets_done
                                    and t not in ids]
                if not set(ids) <= v.targets_done:
                    v.complete = False
            elif isinstance(msg, wire.CoordinatorStatus):
                self.lost = {u.uav_id for u in msg.uavs if u.state == "lost"}
                self.unassigned = {t.id: t.reason for t in msg.unassigned}
            elif isinstance(msg, wire.Path) and msg.uav_id in self.views:
                v = self.views[msg.uav_id]
                v.paths += 1
                v.map_revision = msg.map_revision
                v.repairs += 0 if msg.repair.full_plan else 1
                v.unreachable = list(msg.unreachable)
                self.paths.append((now, msg))
            elif isinstance(msg, wire.Intent) and msg.uav_id in self.views:
                self.intents.append(msg)

    def subscribe(self, session: zenoh.Session, fleet: str) -> list[Any]:
        """The recorder's subscribers, one per topic for every UAV at once (``uav/*/<topic>``
        wildcards, however many UAVs); the caller undeclares them. Paths, missions and the
        allocation (small and rare; a lost first path held ``fleet up``'s event clock and the
        bench to their timeouts) are heard as the agents hear them, through an advanced
        subscriber: a sample lost on the way (the router drops a ``DATA`` sample on a
        congested link, or a link was down) is recovered from the publisher's cache on its
        next heartbeat, each sample delivered once (tests/test_recorder.py). Telemetry and
        progress have no cache to recover from; the intents (larger, re-published on every
        plan) stay as they were: a lost one only thins the intent-conformance report."""
        subs: list[Any] = [
            session.declare_subscriber(topic.every(fleet), self.callback(name))
            for topic, name in ((keys.TELEMETRY, "telemetry"), (keys.PROGRESS, "progress"),
                                (keys.INTENT, "intents"))]
        subs += [declare_topic_subscriber(session, topic.every(fleet), self.callback(name))
                 for topic, name in ((keys.PATH, "paths"), (keys.MISSION, "missions"))]
        subs.append(declare_topic_subscriber(session, keys.coordinator_allocation(fleet),
                                             self.callback("allocation")))
        return subs

    def callback(self, name: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            self.record(name, sample.payload.to_bytes())

        return on_sample
