"""The launcher's :class:`~fleet.operator.launch.supervisor.Supervisor` (what ``fleet up`` runs
every part with): a chatty child never blocks on a full pipe.

On PX4 SITL, ``fleet up`` used to pipe each agent's stdout and never read it: ~11.5 KB of JSON
events per 4 minutes filled the 64 KB pipe after ~20 minutes, and the agent blocked in
``print``. The supervisor now sends each child's stdout and stderr to
``<run_dir>/logs/<name>.log``. These children print far more than a pipe holds (1 MiB on each
stream: 16 times a pipe's capacity, 12 times the ~86 KB the agent prints in a 30-minute flight)
and must finish, or go on running, with every byte in the log.
"""

from __future__ import annotations

import fcntl
import json
import os
import sys
from pathlib import Path

import pytest

from fleet.operator.launch.supervisor import Supervisor
from tests.conftest import Processes, wait_until

#: bytes printed on each of stdout and stderr (a JSON line is 64 bytes with its newline)
STREAM_BYTES = 1 << 20
LINE_BYTES = 64
LINES = STREAM_BYTES // LINE_BYTES

#: what the child runs: 1 MiB of JSON lines on stdout and on stderr, interleaved, then a marker
#: file (so a child that keeps running can be seen to have got past its printing)
CHATTY = f"""
import json, sys, time
from pathlib import Path
for i in range({LINES}):
    pad = {LINE_BYTES} - 1 - len(json.dumps({{"event": "phase", "seq": i, "p": ""}}))
    line = json.dumps({{"event": "phase", "seq": i, "p": "x" * pad}})
    print(line, flush=True)
    print(line, file=sys.stderr)
sys.stdout.flush()
Path(sys.argv[1] + ".tmp").write_text("printed")
Path(sys.argv[1] + ".tmp").replace(sys.argv[1])  # seen whole or not at all
if sys.argv[2] == "stay":
    time.sleep(600)
"""


def _pipe_capacity() -> int:
    read, write = os.pipe()
    try:
        return int(fcntl.fcntl(write, fcntl.F_GETPIPE_SZ))
    finally:
        os.close(read)
        os.close(write)


def _start(sup: Supervisor, processes: Processes, name: str, marker: Path, mode: str) -> None:
    child = sup.start(name, [sys.executable, "-c", CHATTY, str(marker), mode], restart=False)
    assert child.proc is not None
    processes.started.append(child.proc)  # killed at teardown even if the test fails


def _check_log(log: Path) -> None:
    data = log.read_bytes()
    assert len(data) == 2 * STREAM_BYTES, f"{log}: {len(data)} bytes"
    lines = data.splitlines()
    assert len(lines) == 2 * LINES
    assert all(len(line) == LINE_BYTES - 1 for line in lines)
    # every line of each stream is there (stdout and stderr share the file, interleaved)
    expected = []
    for i in range(LINES):
        pad = LINE_BYTES - 1 - len(json.dumps({"event": "phase", "seq": i, "p": ""}))
        expected += [json.dumps({"event": "phase", "seq": i, "p": "x" * pad}).encode()] * 2
    assert sorted(lines) == sorted(expected)


def test_a_child_printing_far_more_than_a_pipe_holds_finishes(
        tmp_path: Path, processes: Processes) -> None:
    capacity = _pipe_capacity()
    assert capacity * 16 <= STREAM_BYTES  # a piped, unread child would block 16 times over
    sup = Supervisor(tmp_path / "run")
    marker = tmp_path / "printed"
    try:
        _start(sup, processes, "chatty", marker, "exit")
        child = sup.children["chatty"]
        assert child.proc is not None
        assert child.proc.wait(timeout=120) == 0
        assert marker.read_text() == "printed"
        assert sup.poll() == []  # restart=False: it is not started again
        assert child.exits == [0]
    finally:
        sup.stop_all(grace_s=2.0)
    _check_log(tmp_path / "run" / "logs" / "chatty.log")


def test_a_chatty_child_goes_on_running_and_stops_on_request(
        tmp_path: Path, processes: Processes) -> None:
    """A long-lived child (an agent in a long flight) past 2 MiB of output is still alive and
    answering; ``stop_all`` then ends it."""
    sup = Supervisor(tmp_path / "run")
    marker = tmp_path / "printed"
    try:
        _start(sup, processes, "agent", marker, "stay")
        proc = sup.children["agent"].proc
        assert proc is not None
        wait_until(lambda: marker.exists() or proc.poll() is not None, 120,
                   "the child to print its 2 MiB")
        assert proc.poll() is None, "the child exited"
        assert marker.read_text() == "printed"
        assert sup.pids() == {"agent": proc.pid}
    finally:
        sup.stop_all(grace_s=2.0)
    assert proc.poll() is not None
    _check_log(tmp_path / "run" / "logs" / "agent.log")


@pytest.mark.parametrize("ran_s", [0.0, 20.0], ids=["exits-at-once", "ran-a-while"])
def test_a_child_that_keeps_exiting_at_start_is_restarted_later_each_time(
        tmp_path: Path, processes: Processes, ran_s: float) -> None:
    """A child that exits soon after each start (``exits-at-once``) is restarted at once the
    first time, then after 0.5 s, 1 s, 2 s... of the supervisor's clock, not on every poll;
    the twin (``ran-a-while``: 20 s pass on the clock between each start and its exit) is
    restarted at once every time."""
    now = [1000.0]
    sup = Supervisor(tmp_path / "run", clock=lambda: now[0])
    try:
        child = sup.start("crashy", [sys.executable, "-c", "raise SystemExit(3)"])

        def exited() -> None:
            assert child.proc is not None
            processes.started.append(child.proc)  # type: ignore[arg-type]
            child.proc.wait(timeout=60)
            now[0] += ran_s

        def listed() -> tuple[dict[str, int], dict[str, int]]:
            return sup.pids(), json.loads((tmp_path / "run" / "pids.json").read_text())

        waits = []
        for _ in range(4):
            exited()
            waited = 0.0
            while not sup.poll():
                assert waited <= 10.0, "never restarted"
                assert listed() == ({}, {})  # waiting: its reaped PID is listed nowhere
                now[0] += 0.25
                waited += 0.25
            waits.append(waited)
            assert child.proc is not None  # restarted: its new PID is listed
            assert listed() == ({"crashy": child.proc.pid},) * 2
        assert waits == ([0.0, 0.5, 1.0, 2.0] if ran_s == 0 else [0.0] * 4)
        assert child.restarts == 4 and child.exits == [3] * 4
        if ran_s == 0:  # a fifth quick exit: not restarted at once, counted once
            exited()
            assert sup.poll() == [] and sup.poll() == [] and child.exits == [3] * 5
            assert listed() == ({}, {})
    finally:
        sup.stop_all(grace_s=2.0)
