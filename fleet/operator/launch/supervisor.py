"""Start, watch and stop the fleet's processes; restart the ones that crash.

Every child is its own OS process, started by module name (``python -m agents.planner``), so
``fleet`` never imports the agents; ``<run_dir>/pids.json`` lists their current PIDs. Each
child writes its stdout and stderr to ``<run_dir>/logs/<name>.log`` (appended across restarts;
nothing is piped, so a chatty child can never block on a full pipe). Children are started in
their own process group, so that the launcher decides when they stop: on shutdown each gets
SIGTERM, then SIGKILL after a grace period, by PID. On Linux each child also asks the kernel
(``prctl(PR_SET_PDEATHSIG, SIGKILL)``) to be killed when the launcher dies, however it dies
(SIGKILL, a lost terminal): no orphans.

Modules named in ``forked`` (the per-UAV agents: two processes per UAV) are not started as a
fresh interpreter but forked from a *template* process (``forkserver``) that imported them once:
the child is the same ``python -m MODULE args`` with its own PID, log, session and restart, only
without paying the imports again. The template runs in its own session too, dies with the
launcher, and its children die with it (they are restarted, with a new template, like any
crashed child). Anything the template cannot do falls back to a fresh interpreter.

Modules named in ``nice`` (module -> K) run K steps nicer than the launcher (``os.nice(K)`` in
the child, forked or fresh): ``fleet up`` starts its per-UAV agents so, so that on a saturated
machine the router, the map service and the coordinator, which every agent waits on, get the
CPU first. Niceness needs no privilege to raise, and a child cannot lower it again.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import json
import logging
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger("fleet.supervisor")
_PR_SET_PDEATHSIG = 1


#: libc, loaded once at import: looking it up (``ctypes.util.find_library`` runs
#: ``/sbin/ldconfig``) after a fork cost every child a subprocess, and a ``preexec_fn`` in a
#: threaded launcher must not start one. ``CDLL(None)``: the symbols already in the process.
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def _child_setup(parent_pid: int, nice: int = 0) -> None:
    """A fresh interpreter's ``preexec_fn``: :func:`die_with_parent`, then ``os.nice``."""
    die_with_parent(parent_pid)
    if nice:
        os.nice(nice)


def die_with_parent(parent_pid: int) -> None:
    """Runs in the child after fork (before exec): SIGKILL me when my parent dies."""
    if _LIBC is None:
        return
    _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


#: How long the supervisor waits for a template to fork a child before it starts a fresh
#: interpreter instead (seconds; a template answers in milliseconds).
FORK_TIMEOUT_S = 30.0
#: How long a new template may take to import its modules (from its start) before the fork
#: deadline starts (review7 #18: on 2 loaded cores a planner template's imports, scipy and
#: shapely, can take longer than FORK_TIMEOUT_S; counted in it, a whole batch fell back to
#: fresh interpreters and the template was never used again).
IMPORT_TIMEOUT_S = 120.0


class ForkedProcess:
    """A child forked by a template: the parts of :class:`subprocess.Popen` the supervisor, the
    launcher and the tests use (``pid``, ``returncode``, ``poll``, ``wait``, signals). Its exit
    code comes from the template, which is its parent and reaps it."""

    def __init__(self, template: Template, pid: int, argv: list[str]) -> None:
        self.template = template
        self.pid = pid
        self.args = argv
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            code = self.template.exit_code(self.pid)
            if code is None and self.template.dead and not _alive(self.pid):
                code = -signal.SIGKILL  # its template died: the kernel killed it (PDEATHSIG)
            self.returncode = code
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
            time.sleep(0.01)
        return code

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _alive(pid: int) -> bool:
    """Running (a zombie is not: an orphan waits for its new parent to reap it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False


def _stat_of(pid: int) -> tuple[str, int] | None:
    """``("running" | "zombie", parent PID)`` of ``pid`` (None: no such process)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return ("zombie" if fields[0] in ("Z", "X") else "running", int(fields[1]))
    except (FileNotFoundError, ProcessLookupError, IndexError, ValueError):
        return None


class Template:
    """One ``python -m fleet.operator.launch.forkserver MODULE...`` process and its pipes."""

    def __init__(self, modules: Sequence[str], env: dict[str, str], log: Path,
                 import_timeout_s: float = IMPORT_TIMEOUT_S) -> None:
        parent = os.getpid()
        #: monotonic time by which it should have said it is ready (its imports done)
        self.ready_by = time.monotonic() + import_timeout_s
        self.ready = False
        with open(log, "ab") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "fleet.operator.launch.forkserver", *modules],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, env=env,
                start_new_session=True, preexec_fn=lambda: die_with_parent(parent))
        self.dead = False
        #: it did not take or answer a batch in time: nothing more is sent to it (it is not
        #: closed before :meth:`Supervisor.stop_all`: it still reaps its earlier children)
        self.hung = False
        assert self.proc.stdin is not None
        self._stdin = self.proc.stdin.fileno()
        os.set_blocking(self._stdin, False)  # written with a deadline (:meth:`_write_by`)
        self._next = 0
        self._write = threading.Lock()
        self._cond = threading.Condition()
        self._pids: dict[int, int | None] = {}  # request id -> pid (None: not forked)
        self._exits: dict[int, int] = {}  # pid -> exit code
        #: requests given up on (timed out): a child the template forks for one of them later
        #: is killed at once, never left running beside the fresh interpreter started for it
        self._abandoned: set[int] = set()
        self.killed_late: list[int] = []  # the PIDs of those late children
        self._reader = threading.Thread(target=self._read, name="template-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            with self._cond:
                if msg.get("ready"):  # its imports are done: it forks from now on
                    self.ready = True
                elif "exit" in msg:
                    self._exits[int(msg["exit"])] = int(msg["code"])
                elif "error" in msg:  # the template could not fork it: a fresh interpreter
                    log.warning("template could not fork request %s: %s", msg.get("id"),
                                msg["error"])
                    if int(msg["id"]) not in self._abandoned:
                        self._pids[int(msg["id"])] = None
                    self._abandoned.discard(int(msg["id"]))
                elif int(msg["id"]) in self._abandoned:  # forked after its timeout
                    self._abandoned.discard(int(msg["id"]))
                    self._kill_late(int(msg["pid"]))
                else:
                    pid = int(msg["pid"])
                    self._exits.pop(pid, None)  # a reused PID: not the exit of this child
                    self._pids[int(msg["id"])] = pid
                self._cond.notify_all()
        self.proc.stdout.close()
        self.proc.wait()
        with self._cond:
            self.dead = True
            self._cond.notify_all()

    def fork(self, requests: Sequence[tuple[str, list[str], Path, list[str]]],
             env: dict[str, str], timeout_s: float | None = None, nice: int = 0
             ) -> list[ForkedProcess | None]:
        """Fork ``python -m module args`` for each ``(module, args, log, argv)``, all the
        requests sent at once (one wake of the template, not one per child); None for a child
        the template did not fork within ``timeout_s`` (default :data:`FORK_TIMEOUT_S`), from
        the first byte written to the last reply: a template that is stopped or hangs never
        blocks the caller longer (the requests are written with that deadline, not a blocking
        write into a full pipe), and a child it forks after that is killed on arrival. A
        template still importing is waited for first, until its ``ready_by``. ``nice``: each
        child's niceness increment (``os.nice`` after the fork)."""
        with self._cond:
            self._cond.wait_for(lambda: self.ready or self.dead,
                                max(self.ready_by - time.monotonic(), 0.0))
        deadline = time.monotonic() + (FORK_TIMEOUT_S if timeout_s is None else timeout_s)
        cwd = os.getcwd()
        with self._write:
            ids = list(range(self._next + 1, self._next + 1 + len(requests)))
            self._next += len(requests)
            if self.hung or self.dead:
                return [None] * len(requests)
            lines = [json.dumps({"id": rid, "module": module, "args": args, "log": str(log),
                                 "env": env, "cwd": cwd, **({"nice": nice} if nice else {})})
                     + "\n"
                     for rid, (module, args, log, _) in zip(ids, requests, strict=True)]
            written = self._write_by("".join(lines).encode(), deadline)
        with self._cond:
            if written:
                self._cond.wait_for(lambda: all(rid in self._pids for rid in ids) or self.dead,
                                    max(deadline - time.monotonic(), 0.0))
            pids = [self._pids.pop(rid, None) for rid in ids]
            late = [rid for rid, pid in zip(ids, pids, strict=True) if pid is None]
            if late and not self.dead:
                self.hung = True  # a partial line may be in the pipe: send it nothing more
                self._abandoned.update(late)
        return [None if pid is None else ForkedProcess(self, pid, req[3])
                for pid, req in zip(pids, requests, strict=True)]

    def _write_by(self, data: bytes, deadline: float) -> bool:
        """Write all of ``data`` to the template's stdin before ``deadline`` (monotonic);
        False if it did not take it all by then or its pipe is closed. What the pipe takes at
        once is written even past the deadline (a non-blocking write never waits)."""
        view = memoryview(data)
        while True:
            try:
                view = view[os.write(self._stdin, view):]
            except BlockingIOError:
                pass
            except OSError:  # BrokenPipeError: the template is gone
                return False
            if not view:
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            try:  # poll, not select: any fd number (select refuses fds >= 1024)
                poller = select.poll()
                poller.register(self._stdin, select.POLLOUT)
                poller.poll(max(1, math.ceil(remaining * 1000)))
            except (OSError, ValueError):
                return False

    def _kill_late(self, pid: int) -> None:
        """A child forked for a request already given up on (under ``_cond``). Killed only
        while it is still the template's running child: one that already exited may have been
        reaped by the template, and its PID reused by an unrelated process."""
        if _stat_of(pid) != ("running", self.proc.pid):
            log.warning("the template forked %d after its request timed out; it has already "
                        "exited", pid)
            return
        log.warning("the template forked %d after its request timed out; killing it", pid)
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        self.killed_late.append(pid)

    def exit_code(self, pid: int) -> int | None:
        with self._cond:
            return self._exits.get(pid)

    def close(self, grace_s: float = 5.0) -> None:
        """End the template (end of its stdin), SIGKILL after ``grace_s``."""
        with contextlib.suppress(OSError):
            if self.proc.stdin is not None:
                self.proc.stdin.close()
        try:
            self.proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
        self._reader.join(timeout=5)


@dataclass
class Child:
    name: str
    argv: list[str]
    restart: bool = True
    proc: subprocess.Popen[bytes] | ForkedProcess | None = None
    restarts: int = 0
    exits: list[int] = field(default_factory=list)
    started_at: float = 0.0  # the supervisor's clock when it was last started
    quick_exits: int = 0  # exits in a row, each within RESTART_STABLE_S of its start
    #: when :meth:`Supervisor.poll` restarts it (None: running; inf: it is not restarted);
    #: an exited child (not None) has no PID in :meth:`Supervisor.pids` (it may be reused)
    restart_at: float | None = None


#: A child that ran this long before it exited is restarted at once; one that exits sooner
#: again and again is restarted after RESTART_BACKOFF_S[0], doubling up to [1] (seconds): a
#: child that cannot start (a bus that refuses it, a bad flag) is not restarted ten times a
#: second, and a whole role's restarts (a template's death) do not come back as one storm.
RESTART_STABLE_S = 10.0
RESTART_BACKOFF_S = (0.5, 10.0)


def restart_delay_s(quick_exits: int) -> float:
    """The wait before a restart after ``quick_exits`` quick exits in a row (the first: 0)."""
    if quick_exits <= 1:
        return 0.0
    first, cap = RESTART_BACKOFF_S
    return float(min(first * 2 ** (quick_exits - 2), cap))


class Supervisor:
    """Owns the children; :meth:`poll` restarts any that exited while not stopping."""

    def __init__(self, run_dir: Path, env: dict[str, str] | None = None,
                 forked: Mapping[str, Sequence[str]] | None = None,
                 fork_timeout_s: float = FORK_TIMEOUT_S,
                 clock: Callable[[], float] = time.monotonic,
                 nice: Mapping[str, int] | None = None) -> None:
        """``forked``: module -> the modules its template imports (see the module docstring);
        a ``python -m`` child of such a module is forked from that template, or started as a
        fresh interpreter if the template has not forked it within ``fork_timeout_s``.
        ``clock``: the time restarts are paced by (:data:`RESTART_STABLE_S`). ``nice``: module
        -> the niceness increment of its ``python -m`` children (see the module docstring);
        negative increments are refused (they need privilege)."""
        self.nice = {m: int(k) for m, k in (nice or {}).items() if k}
        for module, k in self.nice.items():
            if not 0 < k <= 19:
                raise ValueError(f"nice for {module}: {k} (expected 0..19)")
        self._clock = clock
        self.run_dir = run_dir
        self.log_dir = run_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.children: dict[str, Child] = {}
        self.stopping = False
        self._env = {**os.environ, "RUST_LOG": "error", **(env or {})}
        self.forked = dict(forked or {})
        self.fork_timeout_s = fork_timeout_s
        self.import_timeout_s = IMPORT_TIMEOUT_S  # a new template's imports (see there)
        self.templates: dict[str, Template] = {}
        self._no_fork: set[str] = set()  # modules whose template failed: fresh interpreters

    def start_templates(self) -> None:
        """Start every template now (they import while the caller starts other things), so
        that the first fork does not wait for the imports; :meth:`start` does it otherwise."""
        for module in self.forked:
            self._template(module)

    def _template(self, module: str) -> Template:
        template = self.templates.get(module)
        if template is None or template.dead or template.proc.poll() is not None:
            if template is not None:
                template.close(grace_s=0.0)  # its pipes (it is dead)
            template = self.templates[module] = Template(
                self.forked[module], self._env, self.log_dir / f"template-{module}.log",
                self.import_timeout_s)
        return template

    @staticmethod
    def python_module(module: str, *args: str) -> list[str]:
        return [sys.executable, "-m", module, *args]

    def start(self, name: str, argv: list[str], restart: bool = True) -> Child:
        return self.start_many([(name, argv, restart)])[0]

    def start_many(self, specs: Sequence[tuple[str, list[str], bool]]) -> list[Child]:
        """Start several children (``(name, argv, restart)`` each) at once: the forked ones
        in one request per template."""
        children = []
        for name, argv, restart in specs:
            child = self.children.get(name)
            if child is None:
                child = self.children[name] = Child(name, argv, restart)
            else:  # the same name again (e.g. a new run): the new command line
                child.argv, child.restart = argv, restart
                child.quick_exits = 0
            children.append(child)
        self._spawn(children)
        return children

    def _spawn(self, children: list[Child]) -> None:
        parent = os.getpid()
        forked = self._fork(children)
        for child in children:
            proc: subprocess.Popen[bytes] | ForkedProcess | None = forked.get(child.name)
            if proc is None:
                setup = functools.partial(_child_setup, parent, self._nice_of(child.argv))
                with open(self.log_dir / f"{child.name}.log", "ab") as out:
                    proc = subprocess.Popen(child.argv, stdin=subprocess.DEVNULL,
                                            stdout=out, stderr=out, env=self._env,
                                            start_new_session=True,
                                            preexec_fn=setup)
            child.proc = proc
            child.started_at, child.restart_at = self._clock(), None
        self._write_pids()

    def _nice_of(self, argv: list[str]) -> int:
        """The niceness increment of a child started with ``argv`` (0 unless python -m M with
        M in :attr:`nice`)."""
        if len(argv) >= 3 and argv[:2] == [sys.executable, "-m"]:
            return self.nice.get(argv[2], 0)
        return 0

    def _fork(self, children: list[Child]) -> dict[str, ForkedProcess]:
        """Fork what can be forked; name -> process."""
        by_module: dict[str, list[Child]] = {}
        for child in children:
            argv = child.argv
            if len(argv) >= 3 and argv[:2] == [sys.executable, "-m"] \
                    and argv[2] in self.forked and argv[2] not in self._no_fork:
                by_module.setdefault(argv[2], []).append(child)
        out: dict[str, ForkedProcess] = {}
        for module, group in by_module.items():
            template = self._template(module)
            procs = template.fork([(module, c.argv[3:], self.log_dir / f"{c.name}.log",
                                    c.argv) for c in group], self._env,
                                  self.fork_timeout_s, self.nice.get(module, 0))
            out.update((c.name, p) for c, p in zip(group, procs, strict=True) if p is not None)
            if None in procs and not template.dead:  # it hangs: do not wait for it again
                log.warning("the %s template did not fork every child; starting fresh "
                            "interpreters from now on", module)
                self._no_fork.add(module)
        return out

    def _write_pids(self) -> None:
        """``<run_dir>/pids.json``: every child's current PID (for operators and tests)."""
        tmp = self.run_dir / "pids.json.tmp"
        tmp.write_text(json.dumps(self.pids(), indent=1))
        os.replace(tmp, self.run_dir / "pids.json")

    def poll(self) -> list[str]:
        """Restart children that died (unless stopping), all that are due in one batch (see
        :data:`RESTART_STABLE_S`: one that keeps exiting soon after its start waits longer
        each time). Returns the names restarted."""
        now = self._clock()
        due = []
        exited = False
        for child in self.children.values():
            if self.stopping:
                break
            if child.restart_at is None:  # running, as far as we know
                code = None if child.proc is None else child.proc.poll()
                if code is None:
                    continue
                child.exits.append(code)
                exited = True
                quick = now - child.started_at < RESTART_STABLE_S
                child.quick_exits = child.quick_exits + 1 if quick else 0
                child.restart_at = (now + restart_delay_s(child.quick_exits) if child.restart
                                    else math.inf)
                if child.restart and child.restart_at > now:
                    log.warning("%s exited with %s, %d times in a row soon after starting; "
                                "restarting in %.1f s", child.name, code, child.quick_exits,
                                child.restart_at - now)
            if child.restart and child.restart_at <= now:
                child.restarts += 1
                log.warning("%s exited with %s; restarting (restart %d)", child.name,
                            child.exits[-1], child.restarts)
                due.append(child)
        if due:
            self._spawn(due)  # writes pids.json
        elif exited:
            self._write_pids()  # without the exited (reaped: reusable) PIDs
        return [child.name for child in due]

    def pids(self) -> dict[str, int]:
        """The running children's PIDs (not one that exited, waiting for its restart)."""
        return {c.name: c.proc.pid for c in self.children.values()
                if c.proc is not None and c.restart_at is None}

    def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM every child (newest first), then SIGKILL what is left; reap them all."""
        self.stopping = True
        live = [c.proc for c in reversed(list(self.children.values()))
                if c.proc is not None and c.proc.poll() is None]
        for proc in live:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for proc in live:
            try:
                proc.wait(timeout=max(deadline - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        for template in self.templates.values():
            template.close()
        self.templates.clear()
