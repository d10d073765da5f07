"""The one logging setup of every process (``fleet.contract.errors.configure_logging``): UTC
ISO 8601 stamps whatever the machine's time zone, or JSON lines. The services' real log lines
are checked in ``test_operator_loop_attach`` (a real ``fleet up``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from datetime import UTC, datetime, timedelta

from tests.conftest import REPO
from tests.test_operator_loop_attach import LOCAL_STAMP, LOG_LINE

SNIPPET = ("import logging, sys; from fleet.contract.errors import configure_logging; "
           "configure_logging('INFO', as_json=sys.argv[1] == 'json'); "
           "logging.getLogger('fleet.test').info('hello %d', 1); "
           "logging.getLogger('fleet.test').debug('not shown')")


def _log(mode: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(REPO), "TZ": "Asia/Kolkata"}  # UTC+05:30
    done = subprocess.run([sys.executable, "-c", SNIPPET, mode], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return done.stderr


def _near_now(stamp: str) -> bool:
    at = datetime.fromisoformat(stamp.removesuffix("Z")).replace(tzinfo=UTC)
    return abs(datetime.now(UTC) - at) < timedelta(minutes=5)  # not 5 h 30 min off


def test_log_lines_are_stamped_in_utc_in_any_time_zone() -> None:
    (line,) = _log("text").splitlines()
    match = LOG_LINE.match(line)
    assert match and line.endswith(" INFO fleet.test: hello 1"), line
    assert _near_now(match[1]) and not LOCAL_STAMP.match(line)


def test_json_log_lines() -> None:
    (line,) = _log("json").splitlines()
    record = json.loads(line)
    assert record["level"] == "INFO" and record["logger"] == "fleet.test"
    assert record["message"] == "hello 1"
    assert record["time"].endswith("Z") and _near_now(record["time"])
