"""Console benchmark: telemetry published → the UAV's marker moved on the page, p50/p99, and the
page's and the console server's CPU.

Runs a real router, a real map service and ``fleet console`` (processes), opens the page in the
system Chromium (headless, as the tests do), and publishes telemetry for N UAVs at R Hz each
from this process (each UAV flying a circle). The page records, for every marker move, the
sample's ``seq``, its ``time`` (when it was published, wall clock) and ``Date.now()`` when the
marker was moved: latency = moved − published (one machine, one clock). CPU: the renderer's
main-thread task time (Chrome DevTools ``Performance.getMetrics`` ``TaskDuration``) and the
console process's user + system time (``/proc``), each over the measured wall time.

Run: ``python -m benchmarks.bench_console [--uavs 50] [--rate-hz 5] [--seconds 30]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import socket
import statistics
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import BusSettings, open_session
from fleet.contract.geodesy import LocalFrame
from fleet.operator.launch.launcher import free_port
from fleet.operator.launch.supervisor import Supervisor
from fleet.services.map_client import MapClient

ORIGIN = (11.5755, 48.1374)
FRAME = LocalFrame.at(ORIGIN)
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def renderer_pids(user_data_dir: Path) -> list[int]:
    """The renderer processes of the Chromium started with ``user_data_dir`` (descendants of
    its browser process, through the zygote)."""
    parent: dict[int, int] = {}
    cmdline: dict[int, str] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ") \
                .decode(errors="replace")
        except OSError:
            continue
        parent[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    roots = {pid for pid, cmd in cmdline.items()
             if f"--user-data-dir={user_data_dir}" in cmd and "--type=" not in cmd}

    def descends(pid: int) -> bool:
        while pid > 1:
            pid = parent.get(pid, 0)
            if pid in roots:
                return True
        return False

    return [pid for pid, cmd in cmdline.items() if "--type=renderer" in cmd and descends(pid)]


def renderer_cpu_s(pids: list[int]) -> float:
    total = 0.0
    for pid in pids:
        with contextlib.suppress(OSError):
            total += cpu_s(pid)
    return total


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]


def wait(predicate: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise RuntimeError(f"timed out waiting for {what}")


def run(n_uavs: int, rate_hz: float, seconds: float, warmup_s: float,
        table_hz: float = 4.0) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    fleet = "bench"
    with tempfile.TemporaryDirectory() as tmp:
        sup = Supervisor(Path(tmp))
        try:
            port = free_port()
            endpoint = f"tcp/127.0.0.1:{port}"
            sup.start("router", sup.python_module("fleet.cli.main", "router", "--listen",
                                                  endpoint))
            wait(lambda: _port_open(port), 30, "the router")
            bus = ["--connect", endpoint, "--fleet", fleet]
            with open_session(BusSettings(connect=(endpoint,), fleet=fleet)) as session:
                sup.start("map-service", sup.python_module(
                    "fleet.cli.main", "map-service", "--db", str(Path(tmp) / "map.db"),
                    "--origin", f"{ORIGIN[0]},{ORIGIN[1]}", "--area-radius-m", "5000", *bus))
                wait(MapClient(session, fleet).answers, 30, "the map service")
                web_port, token = free_port(), "bench-token"
                sup.start("console", sup.python_module(
                    "fleet.cli.main", "console", "--port", str(web_port), "--token", token,
                    *bus))
                url = f"http://127.0.0.1:{web_port}/?token={token}&table_hz={table_hz:g}"
                pubs = [session.declare_publisher(keys.uav(fleet, f"u{i:03d}", "telemetry"))
                        for i in range(n_uavs)]
                with sync_playwright() as pw:
                    context = pw.chromium.launch_persistent_context(
                        str(Path(tmp) / "chrome"), executable_path=CHROMIUM, headless=True,
                        args=CHROMIUM_ARGS, viewport={"width": 1280, "height": 860})
                    page = context.pages[0] if context.pages else context.new_page()
                    errors: list[str] = []
                    page.on("console", lambda m: errors.append(m.text)
                            if m.type == "error" else None)
                    wait(lambda: _opens(page, url), 30, "the console page")
                    cdp = context.new_cdp_session(page)
                    cdp.send("Performance.enable")
                    renderers = renderer_pids(Path(tmp) / "chrome")
                    result = _measure(page, cdp, sup, pubs, fleet, n_uavs, rate_hz, seconds,
                                      warmup_s, renderers)
                    result["page_console_errors"] = len(errors)
                    result["table_hz"] = table_hz
                    context.close()
                for pub in pubs:
                    pub.undeclare()
        finally:
            sup.stop_all()
    return result


def _port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def _opens(page: Any, url: str) -> bool:
    try:
        page.goto(url, timeout=5_000)
        page.wait_for_function("fleetConsole.ws && fleetConsole.ws.readyState === 1",
                               timeout=5_000)
    except Exception:
        return False
    return True


def _measure(page: Any, cdp: Any, sup: Supervisor, pubs: list[Any], fleet: str, n: int,
             rate_hz: float, seconds: float, warmup_s: float,
             renderers: list[int]) -> dict[str, Any]:
    period = 1.0 / rate_hz
    seq = 0
    published = 0
    t_start = time.monotonic()
    t_measure = t_start + warmup_s
    t_end = t_measure + seconds
    recording = False
    task0 = cpu0 = wall0 = render0 = 0.0
    console_pid = sup.pids()["console"]
    while True:
        now = time.monotonic()
        if not recording and now >= t_measure:
            page.evaluate("fleetConsole.moves = []; fleetConsole.recordMoves = true")
            task0, cpu0, wall0 = _task_s(cdp), cpu_s(console_pid), time.monotonic()
            render0 = renderer_cpu_s(renderers)
            published, recording = 0, True
        if now >= t_end:
            break
        for i, pub in enumerate(pubs):  # spread the N samples over one period
            slot = t_start + seq * period + i * period / n
            while time.monotonic() < slot:
                time.sleep(min(0.002, max(0.0, slot - time.monotonic())))
            angle = 2 * math.pi * (seq * period / 60.0) + i
            r = 200.0 + 20.0 * i
            e, no = r * math.cos(angle), r * math.sin(angle)
            t = wire.Telemetry(fleet=fleet, uav_id=f"u{i:03d}", seq=seq,
                               time=datetime.now(UTC), position=FRAME.to_wgs84(e, no),
                               alt_m=50.0, velocity_m_s=(-math.sin(angle), math.cos(angle), 0),
                               state=wire.VehicleState.EN_ROUTE)
            pub.put(wire.to_json_bytes(t))
            published += 1
        seq += 1
    time.sleep(1.0)  # let the last batches land
    wall = time.monotonic() - wall0
    task, cpu = _task_s(cdp) - task0, cpu_s(console_pid) - cpu0
    render = renderer_cpu_s(renderers) - render0
    moves: list[list[Any]] = page.evaluate("fleetConsole.recordMoves = false; fleetConsole.moves")
    lat_ms = [(m[3] - m[2]) * 1e3 for m in moves]
    markers = page.evaluate("Object.keys(fleetConsole.markers).length")
    return {
        "uavs": n, "rate_hz": rate_hz, "seconds": seconds, "published": published,
        "marker_moves": len(moves), "markers": markers,
        "latency_ms": {"p50": round(statistics.median(lat_ms), 1),
                       "p99": round(percentile(lat_ms, 0.99), 1),
                       "max": round(max(lat_ms), 1)} if lat_ms else None,
        "page_main_thread_busy_pct": round(100 * task / wall, 1),
        "page_renderer_cpu_pct": round(100 * render / wall, 1), "renderers": len(renderers),
        "console_process_cpu_pct": round(100 * cpu / wall, 1),
    }


def _task_s(cdp: Any) -> float:
    metrics = cdp.send("Performance.getMetrics")["metrics"]
    return float(next(m["value"] for m in metrics if m["name"] == "TaskDuration"))


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--uavs", type=int, nargs="+", default=[50])
    parser.add_argument("--rate-hz", type=float, default=5.0)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--warmup-s", type=float, default=5.0)
    parser.add_argument("--table-hz", type=float, nargs="+", default=[4.0],
                        help="the page's UAV-table redraw rate(s); 0 = on every batch. Several "
                        "values alternate, per UAV count, --repeat times (a fair A/B under load)")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--json", type=Path, default=Path("out/bench/console.json"),
                        help="the results also go here (default out/bench/console.json)")
    args = parser.parse_args()
    results = []
    for n in args.uavs:
        for _ in range(args.repeat):
            for table_hz in args.table_hz:
                result = run(n, args.rate_hz, args.seconds, args.warmup_s, table_hz)
                result["load_avg_1min"] = float(Path("/proc/loadavg").read_text().split()[0])
                results.append(result)
                print(json.dumps(result), flush=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    cores = os.cpu_count()
    load = re.sub(r"\s+", " ", Path("/proc/loadavg").read_text().strip())
    print(f"# {cores} cores, load average at the end: {load}")


if __name__ == "__main__":
    main()
