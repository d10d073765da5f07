"""Helpers for the console's browser tests: the system Chromium under Playwright, the console
as a real process (its URL read from its first stdout line).

Chromium is the Debian ``chromium`` package (Playwright's own browser download is not used):
without it the browser tests skip with a one-line reason, except in CI (env ``CI`` set), where
they fail.
"""

from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Self

import pytest

from tests.conftest import Processes, Router, fleet_argv
from tests.fleet_fixtures import first_line, read_until

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
URL_LINE = re.compile(r"^fleet console: (http://\S+)$")


def require_chromium() -> str:
    if not Path(CHROMIUM).exists():
        if os.environ.get("CI"):
            pytest.fail("CI: the Debian `chromium` package is missing (.ci/run installs it)")
        pytest.skip("chromium is not installed (apt-get install -y chromium)")
    return CHROMIUM


@contextmanager
def browser_page(user_data_dir: Path, width: int = 1280, height: int = 860) -> Iterator[Any]:
    """A fresh Chromium (own user-data-dir) and one page; console errors are collected in
    ``page.console_errors``."""
    from playwright.sync_api import sync_playwright

    executable = require_chromium()
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(user_data_dir), executable_path=executable, headless=True,
            args=CHROMIUM_ARGS, viewport={"width": width, "height": height})
        try:
            page = context.pages[0] if context.pages else context.new_page()
            errors: list[str] = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
            page.console_errors = errors
            yield page
        finally:
            context.close()


def read_console_url(proc: subprocess.Popen[bytes], timeout_s: float) -> str:
    """The URL on the console's first stdout line."""
    assert proc.stdout is not None
    line = read_until(proc, proc.stdout, timeout_s, first_line)
    if line is None:
        raise AssertionError(f"the console printed no URL within {timeout_s} s "
                             f"(exit {proc.poll()})")
    match = URL_LINE.match(line.decode())
    assert match, f"unexpected first line: {line!r}"
    return match.group(1)


def start_console(processes: Processes, router: Router, fleet: str, log: Path,
                  operator: str = "tester") -> str:
    """``fleet console`` on a free port, a client of ``router`` for ``fleet``: its URL."""
    console = processes.start(fleet_argv("console", "--port", "0", "--operator", operator,
                                         *router.bus_flags(fleet)), log)
    return read_console_url(console, 30)


class BusPublisher:
    """The test's stand-in for agents on the bus: a thread that calls :meth:`publish` every
    ``period_s`` until closed (a context manager)."""

    period_s = 0.3

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def publish(self) -> None:
        raise NotImplementedError

    def _run(self) -> None:
        while not self._stop.is_set():
            self.publish()
            self._stop.wait(self.period_s)

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(5)


def click_lonlat(page: Any, lon: float, lat: float) -> None:
    """A real mouse click on the map at (lon, lat)."""
    box = page.locator("#map").bounding_box()
    point = page.evaluate("([lat, lon]) => { const p = fleetConsole.map"
                          ".latLngToContainerPoint([lat, lon]); return [p.x, p.y]; }", [lat, lon])
    page.mouse.click(box["x"] + point[0], box["y"] + point[1])


#: A 1x1 PNG: what the test's tile server answers for every tile.
TILE_PNG = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNk"
                            "YPhfDwAChwGA60e6kgAAAABJRU5ErkJggg==")


@contextmanager
def tile_server() -> Iterator[tuple[str, list[str]]]:
    """A tile server on a loopback port (no external network): its URL template and the list
    of the paths it was asked for."""
    requested: list[str] = []

    class Tiles(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            requested.append(self.path)
            self.send_response(200)
            self.send_header("Content-Type", "image/png")
            self.send_header("Content-Length", str(len(TILE_PNG)))
            self.end_headers()
            self.wfile.write(TILE_PNG)

        def log_message(self, format: str, *args: Any) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Tiles)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/tiles/{{z}}/{{x}}/{{y}}.png", requested
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5)
