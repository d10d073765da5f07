"""A template process: imports an agent's modules once, then forks one child per agent.

``python -m fleet.operator.launch.forkserver MODULE...`` imports each ``MODULE`` (by name, like
``python -m``: ``fleet`` never imports the agents itself), then serves the supervisor on its
stdin/stdout, one JSON line per message:

- request ``{"id": N, "module": M, "args": [...], "log": PATH, "env": {...}, "cwd": DIR}``
  (optionally ``"nice": K``: the child adds K to its niceness, ``os.nice``, before it runs):
  fork a child that runs ``python -m M args...`` (``runpy``, as ``__main__``), with stdin from
  /dev/null and stdout and stderr appended to ``PATH``, in a session of its own, killed by the
  kernel when this template dies (``PR_SET_PDEATHSIG``); reply ``{"id": N, "pid": PID}``;
- ``{"ready": true}`` once, when its imports are done;
- report ``{"exit": PID, "code": C}`` when a child exits (C as ``Popen.returncode``: negative
  for a signal).

Why: every one of ``fleet up``'s 2 N agent processes used to start a fresh interpreter and
import numpy, shapely, pydantic, Zenoh and the wire models (about a second of CPU each, 200 of
them at 100 UAVs on 2 cores); a forked child starts with them already imported, and shares the
template's pages until it writes them. Each child is still its own OS process with its own PID,
signalled, supervised and restarted by PID like any other. End of stdin (the launcher gone, or
closing it) ends the template, and with it every child it forked.
"""

from __future__ import annotations

import atexit
import contextlib
import gc
import json
import os
import runpy
import select
import signal
import sys
import threading
import traceback
from importlib import import_module
from typing import Any

from fleet.operator.launch.supervisor import die_with_parent


def _run_child(req: dict[str, Any], template: int) -> None:
    """In the forked child: become the agent process; never returns."""
    code: int = 1
    try:
        os.setsid()
        die_with_parent(template)
        if req.get("nice"):
            os.nice(int(req["nice"]))
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a fresh interpreter's handlers
        signal.signal(signal.SIGINT, signal.default_int_handler)
        null = os.open(os.devnull, os.O_RDONLY)
        out = os.open(req["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        os.dup2(null, 0)
        if _REPLY_FD != 1:
            os.close(_REPLY_FD)  # the template's reply pipe is not the child's
        os.dup2(out, 1)  # the template's pipes to the supervisor are gone from the child
        os.dup2(out, 2)
        os.close(null)
        os.close(out)
        os.chdir(req["cwd"])
        os.environ.clear()
        os.environ.update(req["env"])
        sys.argv = [req["module"], *req["args"]]
        # run as ``python -m`` would: a fresh ``__main__`` (the template's copy of the module
        # itself is dropped, its imports stay)
        for name in (req["module"], f"{req['module']}.__main__"):
            sys.modules.pop(name, None)
        try:
            runpy.run_module(req["module"], run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as stop:
            code = _exit_code(stop.code)
        except BaseException:
            traceback.print_exc()
            code = 1
        # what the interpreter does at exit: wait for non-daemon threads, atexit, flush
        threading._shutdown()  # type: ignore[attr-defined]
        atexit._run_exitfuncs()
    except BaseException:
        traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):  # exiting anyway: nowhere left to report it
                stream.flush()
        os._exit(code)


def _exit_code(value: object) -> int:
    if value is None:
        return 0
    if isinstance(value, int):
        return value
    print(value, file=sys.stderr)  # sys.exit("message"): printed, exit 1, as the interpreter
    return 1


#: the replies to the supervisor: fd 1 at start, moved off 1 by :func:`serve` so that
#: anything an import prints goes to stderr, never into the reply stream
_REPLY_FD = 1


def _send(msg: dict[str, Any]) -> None:
    os.write(_REPLY_FD, (json.dumps(msg) + "\n").encode())


def serve(modules: list[str]) -> int:
    global _REPLY_FD
    _REPLY_FD = os.dup(1)
    os.dup2(2, 1)  # print() in an imported module: to the template's log, not the replies
    for name in modules:
        try:
            import_module(name)
        except Exception:  # the child imports it again and fails the way `python -m` would
            traceback.print_exc()
    gc.collect()
    gc.freeze()  # the imported objects: not scanned (nor written) by the children's GC
    _send({"ready": True})  # the supervisor's fork deadline starts now, not at our start
    template = os.getpid()
    buf = b""
    while True:
        ready, _, _ = select.select([0], [], [], 0.1)
        _reap()
        if not ready:
            continue
        chunk = os.read(0, 65536)
        if not chunk:  # the supervisor closed our stdin or died: so do we (and the children)
            return 0
        buf += chunk
        *lines, buf = buf.split(b"\n")
        for line in lines:
            if not line.strip():
                continue
            try:  # one bad request or a failed fork must not end the template (and the
                req = json.loads(line)  # children it took down with it)
                rid = req["id"]
            except (ValueError, KeyError, TypeError) as bad:
                print(f"forkserver: bad request ignored: {bad}", file=sys.stderr, flush=True)
                continue
            try:
                pid = os.fork()
            except OSError as failed:
                _send({"id": rid, "error": str(failed)})
                continue
            if pid == 0:
                _run_child(req, template)
            _send({"id": rid, "pid": pid})


def _reap() -> None:
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        _send({"exit": pid, "code": os.waitstatus_to_exitcode(status)})


if __name__ == "__main__":
    sys.exit(serve(sys.argv[1:]))
