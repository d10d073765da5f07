"""A child for tests/test_supervisor_fork.py: ``python -m tests.fork_child REPORT MODE [CODE]``.

Writes what a process can see of how it was started to the JSON file REPORT, prints a line on
stdout and one on stderr, then exits with CODE (MODE ``exit``) or sleeps (MODE ``stay``)."""

from __future__ import annotations

import json
import os
import sys
import time

#: True when ``decimal`` (which this module never imports) was imported before it ran: a
#: template preloaded it
PRELOADED = "decimal" in sys.modules


def main() -> int:
    report, mode, *code = sys.argv[1:]
    print("child stdout", flush=True)
    print("child stderr", file=sys.stderr, flush=True)
    info = {"name": __name__, "args": sys.argv[1:], "pid": os.getpid(), "ppid": os.getppid(),
            "sid": os.getsid(0), "pgid": os.getpgid(0), "cwd": os.getcwd(),
            "stdin": os.read(0, 16).decode(), "env": os.environ.get("FORK_CHILD_VAR"),
            "rust_log": os.environ.get("RUST_LOG"), "preloaded": PRELOADED}
    tmp = report + ".tmp"
    with open(tmp, "w") as f:
        json.dump(info, f)
    os.replace(tmp, report)
    if mode == "stay":
        time.sleep(600)
    return int(code[0]) if code else 0


if __name__ == "__main__":
    sys.exit(main())
