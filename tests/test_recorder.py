"""The launcher's recorder hears every UAV's path, also one whose sample was lost on the way.

Session 9's 100-UAV run: the recorder never heard the first path of 5 UAVs that their planners
had published and their vehicles flew (the vehicles' advanced subscribers recover a missed
sample from the planner's cache on its heartbeat; the recorder's plain subscriber could not),
so ``fleet up``'s "every UAV has its first path" and the bench waited for their timeouts. A
sample the router drops on a congested link to the launcher and one put while the router is
away are the same loss to a subscriber; the second is made here on purpose: a real router is
killed, a path put, the router restarted on the same port.
"""

from __future__ import annotations

import subprocess
from datetime import UTC, datetime
from pathlib import Path

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import declare_topic_publisher, open_session
from fleet.contract.geodesy import LocalFrame
from fleet.operator.launch.recorder import Recorder, UavView
from tests.conftest import Processes, Router, fleet_argv, free_port, port_open, wait_until

FRAME = LocalFrame(8.0, 47.0)
FLEET = "rec"


def _router(processes: Processes, port: int, log: Path) -> subprocess.Popen[bytes]:
    proc = processes.start(fleet_argv("router", "--listen", f"tcp/127.0.0.1:{port}"), log)
    wait_until(lambda: port_open(port) or proc.poll() is not None, 20, "the router")
    assert proc.poll() is None, log.read_text()[-2000:]
    return proc


def _path(uav: str, rev: int) -> bytes:
    legs = [wire.PathLeg(from_target=None, to_target=None, length_m=100.0,
                         waypoints=[FRAME.to_wgs84(0, 0), FRAME.to_wgs84(0, 100)])]
    return wire.to_json_bytes(wire.Path(
        fleet=FLEET, uav_id=uav, mission_id="m", mission_revision=1, path_revision=rev,
        map_revision=1, altitude_m=40.0, speed_m_s=10.0, legs=legs, targets=[],
        length_m=100.0, planned_at=datetime.now(UTC),
        repair=wire.RepairInfo(full_plan=True, compute_ms=1.0)))


def _revisions(rec: Recorder, uav: str) -> list[int]:
    with rec.lock:
        return [p.path_revision for _, p in rec.paths if p.uav_id == uav]


def test_a_path_lost_on_the_way_is_recovered_once_and_the_live_ones_heard_once(
        tmp_path: Path, processes: Processes) -> None:
    port = free_port()
    router = Router(f"tcp/127.0.0.1:{port}", _router(processes, port, tmp_path / "r1.log"))
    rec = Recorder(FRAME, {"u1": UavView("u1", []), "u2": UavView("u2", [])})
    rec.open(tmp_path)
    try:
        with open_session(router.settings(FLEET)) as planner, \
                open_session(router.settings(FLEET)) as launcher:
            subs = rec.subscribe(launcher, FLEET)
            pubs = {u: declare_topic_publisher(planner, keys.PATH, FLEET, u) for u in ("u1", "u2")}
            pubs["u1"].put(_path("u1", 1))
            # the valid twin: a path put while every link is up is heard, once
            wait_until(lambda: _revisions(rec, "u1") == [1], 10, "u1's first path")

            router.proc.kill()
            router.proc.wait()
            pubs["u1"].put(_path("u1", 2))  # no router: this sample reaches no subscriber
            _router(processes, port, tmp_path / "r2.log")
            # the lost one comes from u1's publisher cache (its heartbeat names sample 2)
            wait_until(lambda: _revisions(rec, "u1") == [1, 2], 40,
                       "u1's path put while the router was down")
            pubs["u1"].put(_path("u1", 3))
            wait_until(lambda: _revisions(rec, "u1") == [1, 2, 3], 10, "u1's third path")
            assert rec.views["u1"].paths == 3  # each path once: no duplicate from the cache
            assert not _revisions(rec, "u2")  # u2 published nothing: nothing recorded of it
            for d in (*subs, *pubs.values()):
                d.undeclare()
    finally:
        rec.close()
    lines = (tmp_path / "paths.jsonl").read_text().splitlines()
    assert len(lines) == 3  # what was folded in is what was written

