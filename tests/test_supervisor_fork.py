"""Children forked from a template (``Supervisor(forked=...)``, what ``fleet up`` starts its
per-UAV agents with): the same process a fresh interpreter would be — argv, environment, cwd,
stdin, log, own session, exit code — and supervised the same way: a killed child is restarted
with a new PID, a killed template takes its children with it and both come back, ``stop_all``
leaves nothing behind. Each forked test has its twin run as a fresh interpreter."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from fleet.operator.launch.supervisor import ForkedProcess, Supervisor
from tests.conftest import REPO, wait_until

CHILD = "tests.fork_child"


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False


@pytest.fixture
def sups() -> Iterator[list[Supervisor]]:
    """Supervisors a test makes; every one stopped at teardown (children and templates)."""
    made: list[Supervisor] = []
    try:
        yield made
    finally:
        for sup in made:
            pids = [*sup.pids().values(), *(t.proc.pid for t in sup.templates.values())]
            sup.stop_all(grace_s=2.0)
            for pid in pids:
                if alive(pid):
                    os.kill(pid, signal.SIGKILL)


def make(sups: list[Supervisor], run_dir: Path, forked: bool) -> Supervisor:
    sup = Supervisor(run_dir, env={"FORK_CHILD_VAR": "from the supervisor"},
                     forked={CHILD: (CHILD, "decimal")} if forked else None)
    sups.append(sup)
    return sup


def report(path: Path) -> dict[str, object]:
    wait_until(path.exists, 60, f"{path.name}")
    data: dict[str, object] = json.loads(path.read_text())
    return data


@pytest.mark.parametrize("forked", [True, False], ids=["forked", "fresh"])
def test_a_child_is_started_the_same_way_forked_or_fresh(
        tmp_path: Path, sups: list[Supervisor], forked: bool) -> None:
    sup = make(sups, tmp_path / "run", forked)
    out = tmp_path / "report.json"
    child = sup.start("c", sup.python_module(CHILD, str(out), "exit", "7"), restart=False)
    assert child.proc is not None
    assert isinstance(child.proc, ForkedProcess) == forked
    assert child.proc.wait(timeout=60) == 7
    got = report(out)
    assert got["name"] == "__main__"
    assert got["args"] == [str(out), "exit", "7"]
    assert got["env"] == "from the supervisor" and got["rust_log"] == "error"
    assert got["cwd"] == os.getcwd() and got["stdin"] == ""  # /dev/null
    assert got["pid"] == child.proc.pid == got["sid"] == got["pgid"]  # a session of its own
    assert got["preloaded"] == forked  # forked: the template had imported it
    if forked:
        assert got["ppid"] == sup.templates[CHILD].proc.pid
    else:
        assert got["ppid"] == os.getpid()
    log = (tmp_path / "run" / "logs" / "c.log").read_text().splitlines()
    assert sorted(log) == ["child stderr", "child stdout"]
    assert sup.pids() == {"c": child.proc.pid}  # the exit not seen yet: listed (twin)
    assert sup.poll() == [] and child.exits == [7]  # restart=False: not started again
    assert sup.pids() == {}  # exited and reaped: its PID may be reused, it is not listed
    assert json.loads((tmp_path / "run" / "pids.json").read_text()) == {}


@pytest.mark.parametrize("forked", [True, False], ids=["forked", "fresh"])
def test_a_killed_child_is_restarted_with_a_new_pid(
        tmp_path: Path, sups: list[Supervisor], forked: bool) -> None:
    sup = make(sups, tmp_path / "run", forked)
    out = tmp_path / "report.json"
    child = sup.start("c", sup.python_module(CHILD, str(out), "stay"))
    first = report(out)
    assert child.proc is not None and first["pid"] == child.proc.pid
    out.unlink()
    os.kill(child.proc.pid, signal.SIGKILL)
    restarted: list[str] = []
    wait_until(lambda: bool(restarted.extend(sup.poll()) or restarted), 30, "the restart")
    assert restarted == ["c"] and child.restarts == 1 and child.exits == [-signal.SIGKILL]
    second = report(out)
    assert second["pid"] == child.proc.pid != first["pid"] and alive(child.proc.pid)
    assert not alive(int(str(first["pid"])))
    assert json.loads((tmp_path / "run" / "pids.json").read_text()) == {"c": child.proc.pid}


def test_a_killed_template_takes_its_children_and_both_come_back(
        tmp_path: Path, sups: list[Supervisor]) -> None:
    sup = make(sups, tmp_path / "run", True)
    outs = [tmp_path / f"r{i}.json" for i in range(2)]
    children = [sup.start(f"c{i}", sup.python_module(CHILD, str(o), "stay"))
                for i, o in enumerate(outs)]
    before = [int(str(report(o)["pid"])) for o in outs]
    template = sup.templates[CHILD].proc
    for o in outs:
        o.unlink()
    template.kill()
    template.wait(timeout=10)
    restarted: set[str] = set()
    wait_until(lambda: bool(restarted.update(sup.poll())) or restarted == {"c0", "c1"}, 30,
               "both children to be restarted")
    assert not any(alive(pid) for pid in before)  # died with their template (PDEATHSIG)
    assert [c.exits for c in children] == [[-signal.SIGKILL]] * 2
    after = [report(o) for o in outs]
    assert sup.templates[CHILD].proc.pid != template.pid
    assert all(a["ppid"] == sup.templates[CHILD].proc.pid for a in after)
    assert all(alive(int(str(a["pid"]))) for a in after)


def test_stop_all_ends_forked_children_and_their_template(
        tmp_path: Path, sups: list[Supervisor]) -> None:
    sup = make(sups, tmp_path / "run", True)
    out = tmp_path / "report.json"
    child = sup.start("c", sup.python_module(CHILD, str(out), "stay"))
    pid = int(str(report(out)["pid"]))
    template = sup.templates[CHILD].proc
    assert alive(pid) and template.poll() is None  # the twin: both were running
    sup.stop_all(grace_s=5.0)
    assert child.proc is not None and child.proc.poll() == -signal.SIGTERM
    assert not alive(pid) and template.poll() is not None and sup.templates == {}


@pytest.mark.parametrize("forked", [True, False], ids=["forked", "fresh"])
def test_a_module_that_does_not_exist_fails_the_same_way(
        tmp_path: Path, sups: list[Supervisor], forked: bool) -> None:
    sup = Supervisor(tmp_path / "run", forked={"no_such_module": ("no_such_module",)}
                     if forked else None)
    sups.append(sup)
    child = sup.start("bad", sup.python_module("no_such_module"), restart=False)
    assert child.proc is not None and child.proc.wait(timeout=60) == 1
    assert isinstance(child.proc, ForkedProcess) == forked  # the template served it
    assert "No module named no_such_module" in \
        (tmp_path / "run" / "logs" / "bad.log").read_text()


def test_the_fork_template_runs_as_a_module_of_its_own() -> None:
    """The template is started by module name; end of its stdin ends it (exit 0)."""
    proc = subprocess.run([sys.executable, "-m", "fleet.operator.launch.forkserver", "json"],
                          input=b"", capture_output=True, cwd=REPO, timeout=60)
    assert proc.returncode == 0, proc.stderr.decode()


def test_start_many_forks_a_batch_from_one_template_and_starts_the_rest_fresh(
        tmp_path: Path, sups: list[Supervisor]) -> None:
    sup = make(sups, tmp_path / "run", True)
    outs = [tmp_path / f"r{i}.json" for i in range(4)]
    specs = [(f"c{i}", sup.python_module(CHILD, str(o), "exit", str(i)), False)
             for i, o in enumerate(outs[:3])]
    # the twin in the same batch: a command line that is not ``python -m`` runs fresh
    specs.append(("fresh", [sys.executable, "-X", "utf8", "-m", CHILD, str(outs[3]), "exit",
                            "3"], False))
    children = sup.start_many(specs)
    assert [c.name for c in children] == ["c0", "c1", "c2", "fresh"]
    assert [type(c.proc) for c in children] == [ForkedProcess] * 3 + [subprocess.Popen]
    assert [c.proc.wait(timeout=60) for c in children if c.proc is not None] == [0, 1, 2, 3]
    got = [report(o) for o in outs]
    assert [g["preloaded"] for g in got] == [True, True, True, False]
    assert len({g["pid"] for g in got}) == 4
    assert {g["ppid"] for g in got[:3]} == {sup.templates[CHILD].proc.pid}
    assert sup.pids() == {c.name: c.proc.pid for c in children if c.proc is not None}


def test_a_bad_request_does_not_end_the_template_and_imports_do_not_reach_the_replies(
        tmp_path: Path) -> None:
    """A template that dies takes every child of its role with it: a malformed request line
    is ignored (said on stderr) and the valid request after it is still served; what a
    preloaded module prints at import (``this`` prints the Zen of Python) goes to stderr,
    never into the JSON reply stream the supervisor reads."""
    with subprocess.Popen(
            [sys.executable, "-m", "fleet.operator.launch.forkserver", "this", "decimal", CHILD],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            cwd=REPO) as proc:
        assert proc.stdin is not None and proc.stdout is not None and proc.stderr is not None
        try:
            out = tmp_path / "r.json"
            good = {"id": 7, "module": CHILD, "args": [str(out), "exit", "0"],
                    "log": str(tmp_path / "child.log"), "env": dict(os.environ),
                    "cwd": str(REPO)}
            proc.stdin.write(b"not json\n" + b'{"no": "id"}\n' + json.dumps(good).encode()
                             + b"\n")
            proc.stdin.flush()
            # the first reply line: JSON, its imports done; then the fork
            assert json.loads(proc.stdout.readline()) == {"ready": True}
            forked = json.loads(proc.stdout.readline())
            assert forked["id"] == 7 and forked["pid"] > 0
            assert json.loads(proc.stdout.readline()) == {"exit": forked["pid"], "code": 0}
            assert report(out)["preloaded"] is True  # the valid twin: served, from the template
            proc.stdin.close()
            assert proc.wait(timeout=60) == 0
            err = proc.stderr.read().decode()
            assert err.count("bad request ignored") == 2 and "Zen of Python" in err
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)


def _children_of(ppid: int) -> list[int]:
    """The live processes whose parent is ``ppid``."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except (FileNotFoundError, ProcessLookupError):
                continue
            if int(fields[1]) == ppid and fields[0] not in ("Z", "X"):
                found.append(int(entry))
    return found


@pytest.mark.parametrize("stopped", [True, False], ids=["stopped", "running"])
@pytest.mark.parametrize("pad_kb", [0, 200], ids=["small", "over-a-pipe"])
def test_a_template_that_does_not_fork_in_time_neither_blocks_nor_forks_late(
        tmp_path: Path, sups: list[Supervisor], stopped: bool, pad_kb: int) -> None:
    """A stopped template (SIGSTOP) gets a batch: the supervisor neither blocks on the write
    (``over-a-pipe``: each request carries 200 KB of environment, the pipe holds 64 KB) nor
    waits past its fork timeout, and starts fresh interpreters instead; when the template
    resumes, the requests it had taken are forked late and killed at once (``small``), so no
    child runs twice. The twin (``running``): the same batch from a running template, forked
    within its timeout, children alive. No wall-clock race: the stopped template's deadline
    has already passed when the batch is sent (what the pipe takes at once is still written),
    the running one's is 60 s."""
    pad = {f"FORK_CHILD_PAD{i}": "p" * (pad_kb * 256) for i in range(4)}  # < 128 KB each
    sup = Supervisor(tmp_path / "run", env={"FORK_CHILD_VAR": "from the supervisor", **pad},
                     forked={CHILD: (CHILD, "decimal")}, fork_timeout_s=60.0)
    sups.append(sup)
    warm = sup.start("warm", sup.python_module(CHILD, str(tmp_path / "warm.json"), "stay"))
    report(tmp_path / "warm.json")  # the template has imported and forks
    assert isinstance(warm.proc, ForkedProcess)
    if stopped:
        sup.fork_timeout_s = 0.0  # expired at once: a stopped template cannot answer in time
    template = sup.templates[CHILD]
    outs = [tmp_path / f"r{i}.json" for i in range(2)]
    if stopped:
        os.kill(template.proc.pid, signal.SIGSTOP)
    try:
        children = sup.start_many([(f"c{i}", sup.python_module(CHILD, str(o), "stay"), False)
                                   for i, o in enumerate(outs)])
        got = [report(o) for o in outs]
        if not stopped:
            assert [type(c.proc) for c in children] == [ForkedProcess] * 2
            assert all(g["preloaded"] and g["ppid"] == template.proc.pid for g in got)
            assert not template.hung and template.killed_late == []
            assert sorted(_children_of(template.proc.pid)) == sorted(
                [warm.proc.pid, *(int(str(g["pid"])) for g in got)])
            return
        assert [type(c.proc) for c in children] == [subprocess.Popen] * 2
        assert all(not g["preloaded"] and g["ppid"] == os.getpid() for g in got)
        assert template.hung
    finally:
        if stopped:
            os.kill(template.proc.pid, signal.SIGCONT)
    if pad_kb == 0:  # it had both requests: it forks them now, and they are killed
        wait_until(lambda: len(template.killed_late) == 2, 30, "the late forks")
    wait_until(lambda: _children_of(template.proc.pid) == [warm.proc.pid], 30,
               "no late child left")
    assert all(c.proc is not None and c.proc.poll() is None for c in children)  # fresh: alive
    later = sup.start("later", sup.python_module(CHILD, str(tmp_path / "l.json"), "exit"),
                      restart=False)
    assert isinstance(later.proc, subprocess.Popen)  # a hung template is sent nothing more


@pytest.mark.parametrize("whose", ["the-templates", "unrelated"])
def test_a_late_fork_is_killed_only_while_it_is_the_templates_running_child(
        tmp_path: Path, sups: list[Supervisor], whose: str) -> None:
    """A late fork's PID is killed only if ``/proc`` shows it is still the template's running
    child: a PID that the template already reaped and an unrelated process took (``unrelated``:
    a process of the test's own) is left alone. The twin (``the-templates``): the template's
    running child is killed."""
    sup = make(sups, tmp_path / "run", True)
    child = sup.start("c", sup.python_module(CHILD, str(tmp_path / "c.json"), "stay"),
                      restart=False)
    report(tmp_path / "c.json")
    template = sup.templates[CHILD]
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        assert child.proc is not None
        pid = child.proc.pid if whose == "the-templates" else other.pid
        with template._cond:
            template._kill_late(pid)
        if whose == "the-templates":
            assert template.killed_late == [pid]
            wait_until(lambda: not alive(pid), 30, "the late child to die")
        else:
            assert template.killed_late == [] and other.poll() is None and alive(pid)
            assert alive(child.proc.pid)
    finally:
        other.kill()
        other.wait()


@pytest.mark.parametrize("fd", [None, 1500], ids=["low-fd", "fd-over-1024"])
def test_a_batch_is_written_to_a_template_whatever_its_pipes_fd(
        tmp_path: Path, sups: list[Supervisor], fd: int | None) -> None:
    """A batch over a pipe's size (the write waits for the template to read) reaches the
    template whatever its stdin's fd number (``select`` refused fds >= 1024, which turned the
    template hung and every later child a fresh interpreter). Twin: the usual low fd."""
    pad = {f"FORK_CHILD_PAD{i}": "p" * (200 * 256) for i in range(4)}
    sup = Supervisor(tmp_path / "run", env={"FORK_CHILD_VAR": "from the supervisor", **pad},
                     forked={CHILD: (CHILD, "decimal")}, fork_timeout_s=60.0)
    sups.append(sup)
    warm = sup.start("warm", sup.python_module(CHILD, str(tmp_path / "warm.json"), "stay"))
    report(tmp_path / "warm.json")
    assert isinstance(warm.proc, ForkedProcess)
    template = sup.templates[CHILD]
    if fd is not None:
        os.dup2(template._stdin, fd)  # the same pipe, as fd 1500 only
        os.set_blocking(fd, False)
        low = template.proc.stdin
        assert low is not None
        template.proc.stdin, template._stdin = os.fdopen(fd, "wb", buffering=0), fd
        low.close()
    outs = [tmp_path / f"r{i}.json" for i in range(2)]
    children = sup.start_many([(f"c{i}", sup.python_module(CHILD, str(o), "stay"), False)
                               for i, o in enumerate(outs)])
    assert [type(c.proc) for c in children] == [ForkedProcess] * 2 and not template.hung
    assert all(report(o)["ppid"] == template.proc.pid for o in outs)


@pytest.mark.parametrize("limit_s", [None, 0.3], ids=["imports-slowly", "past-its-limit"])
def test_the_fork_deadline_starts_when_the_template_has_imported(
        tmp_path: Path, sups: list[Supervisor], limit_s: float | None) -> None:
    """Review7 #18: a new template that takes 2 s to import (more than the 0.5 s fork
    deadline) still forks the batch sent while it imports: the deadline starts at its
    ``ready`` line. Twin (``past-its-limit``): a template not ready within its import limit is
    treated as hung, as before, and the child starts as a fresh interpreter."""
    (tmp_path / "slow_import.py").write_text("import time\ntime.sleep(2.0)\n")
    sup = Supervisor(tmp_path / "run", env={"FORK_CHILD_VAR": "from the supervisor",
                                            "PYTHONPATH": f"{tmp_path}:{REPO}"},
                     forked={CHILD: (CHILD, "decimal", "slow_import")}, fork_timeout_s=0.5)
    if limit_s is not None:
        sup.import_timeout_s = limit_s
    sups.append(sup)
    out = tmp_path / "c.json"
    child = sup.start("c", sup.python_module(CHILD, str(out), "stay"))  # template starts now
    got = report(out)
    template = sup.templates[CHILD]
    if limit_s is None:
        assert isinstance(child.proc, ForkedProcess) and got["preloaded"]
        assert template.ready and not template.hung
    else:
        assert isinstance(child.proc, subprocess.Popen) and not got["preloaded"]
        assert template.hung
