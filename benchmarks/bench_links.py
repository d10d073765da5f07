"""A UAV's map over a bad radio link: a UAV host in a network namespace, its router meshed
with the ground router through a delaying TCP proxy (``--delay-ms`` each way) over a veth that
drops ``--loss`` of the packets each way (``iptables -m statistic`` in the UAV namespace; this
kernel has no netem). The ground side edits zones (one every ``--period-s``); a subscriber on
the UAV host (``benchmarks.link_probe``) records when each revision is applied.

Reports per Zenoh link profile (``lan``: Zenoh's transport defaults, the baseline; ``radio``:
``fleet.contract.link_profiles``; both retry the connect the same way): edit → applied on
the UAV host latency p50 / p99 / max, revisions in order and none missing, and whether the
session dropped (the map service's liveliness token vanished on the UAV side).
Needs root, ``ip netns`` and ``iptables``.

Run: ``python -m benchmarks.bench_links [--edits 40] [--loss 0.3] [--delay-ms 100] [--json]``.
Numbers go in docs/benchmarks.md (written by hand, not asserted by tests).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from fleet.contract import link_profiles
from fleet.contract.bus import BusSettings, open_session
from fleet.contract.geodesy import LocalFrame
from fleet.contract.messages import Zone
from fleet.services.map_client import MapClient

ORIGIN = (11.0, 48.0)
FRAME = LocalFrame.at(ORIGIN)
NS = f"bl{os.getpid() % 100000}"
GROUND_IP, UAV_IP = "10.216.7.1", "10.216.7.2"


def _run(*argv: str, check: bool = True) -> None:
    subprocess.run(list(argv), check=check, capture_output=True, timeout=20)


@contextmanager
def uav_namespace(loss: float) -> Iterator[None]:
    gdev, udev = f"{NS}g", f"{NS}u"
    _run("ip", "netns", "add", NS)
    try:
        _run("ip", "link", "add", gdev, "type", "veth", "peer", "name", udev)
        _run("ip", "link", "set", udev, "netns", NS)
        _run("ip", "addr", "add", f"{GROUND_IP}/30", "dev", gdev)
        _run("ip", "link", "set", gdev, "up")
        _run("ip", "-n", NS, "addr", "add", f"{UAV_IP}/30", "dev", udev)
        _run("ip", "-n", NS, "link", "set", udev, "up")
        _run("ip", "-n", NS, "link", "set", "lo", "up")
        if loss > 0:
            for chain, flag in (("INPUT", "-i"), ("OUTPUT", "-o")):
                _run("ip", "netns", "exec", NS, "iptables", "-A", chain, flag, udev, "-m",
                     "statistic", "--mode", "random", "--probability", str(loss), "-j", "DROP")
        yield
    finally:  # the namespace's iptables rules go with it
        _run("ip", "netns", "del", NS, check=False)
        _run("ip", "link", "del", gdev, check=False)


class DelayProxy:
    """TCP proxy adding ``delay_s`` to every chunk, each direction, order kept."""

    def __init__(self, listen: tuple[str, int], upstream: tuple[str, int], delay_s: float):
        self.listen, self.upstream, self.delay_s = listen, upstream, delay_s
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

        async def send() -> None:
            while True:
                due, data = await queue.get()
                if not data:
                    writer.close()
                    return
                await asyncio.sleep(max(0.0, due - time.monotonic()))
                writer.write(data)
                await writer.drain()

        sender = asyncio.ensure_future(send())
        try:
            while data := await reader.read(65536):
                queue.put_nowait((time.monotonic() + self.delay_s, data))
        except ConnectionError:
            pass
        queue.put_nowait((0.0, b""))
        await sender

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_r, up_w = await asyncio.open_connection(*self.upstream)
        except OSError:
            writer.close()
            return
        await asyncio.gather(self._pipe(reader, up_w), self._pipe(up_r, writer),
                             return_exceptions=True)

    def start(self) -> None:
        self.thread.start()
        asyncio.run_coroutine_threadsafe(
            asyncio.start_server(self._client, *self.listen), self.loop).result(5)

    def stop(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


#: both profiles retry the connect the same way: the comparison is of the transport settings
_RETRY: dict[str, Any] = {"timeout_ms": -1, "exit_on_failure": False, "retry": {
    "period_init_ms": 1000, "period_max_ms": 4000, "period_increase_factor": 2}}


def _wait_port(port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"nothing listens on port {port} after {timeout_s} s")


_RADIO_TX = link_profiles._RADIO_TRANSPORT["link"]["tx"]
#: the radio profile one parameter at a time (``--profiles radio-lease ...``): the Zenoh
#: defaults plus only that part of the radio transport
VARIANTS: dict[str, dict[str, Any]] = {
    "radio-lease": {"lease": _RADIO_TX["lease"], "keep_alive": _RADIO_TX["keep_alive"]},
    "radio-queue-size": {"queue": {"size": _RADIO_TX["queue"]["size"]}},
    "radio-congestion": {"queue": {"congestion_control":
                                   _RADIO_TX["queue"]["congestion_control"]}},
}


def _config(path: Path, link: str, listen: list[str], connect: list[str]) -> Path:
    base = {"mode": "router", "listen": {"endpoints": listen},
            "connect": {"endpoints": connect, **_RETRY},
            "scouting": {"multicast": {"enabled": False}}}
    if link in VARIANTS:
        config = link_profiles.merge(base, {"transport": {"link": {"tx": VARIANTS[link]}}})
    else:
        config = link_profiles.apply(base, link)  # type: ignore[arg-type]
    path.write_text(json.dumps(config))
    return path


def _readline(proc: subprocess.Popen[str], timeout_s: float) -> dict[str, Any]:
    assert proc.stdout is not None
    result: list[str] = []
    reader = threading.Thread(target=lambda: result.append(proc.stdout.readline()))  # type: ignore[union-attr]
    reader.start()
    reader.join(timeout_s)
    if not result or not result[0]:
        raise RuntimeError(f"no line from {proc.args!r} within {timeout_s} s")
    return dict(json.loads(result[0]))


def run_profile(link: str, edits: int, period_s: float, loss: float,
                delay_ms: float, work: Path) -> dict[str, Any]:
    fleet = f"links-{link}"
    procs: list[subprocess.Popen[str]] = []
    env = {**os.environ, "RUST_LOG": "error"}

    def start(argv: list[str], log: str) -> subprocess.Popen[str]:
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=open(work / log, "w"),  # noqa: SIM115
                                text=True, env=env)
        procs.append(proc)
        return proc

    local_port, veth_port, proxy_port = _free_port(), _free_port(), _free_port()
    fleet_cli = [sys.executable, "-m", "fleet.cli.main"]
    with uav_namespace(loss):
        proxy = DelayProxy((GROUND_IP, proxy_port), (GROUND_IP, veth_port), delay_ms / 1e3)
        try:
            ground_cfg = _config(work / f"ground-{link}.json5", link,
                                 [f"tcp/127.0.0.1:{local_port}", f"tcp/{GROUND_IP}:{veth_port}"],
                                 [])
            start([*fleet_cli, "router", "--zenoh-config", str(ground_cfg)], "ground.log")
            _wait_port(local_port, 180)
            proxy.start()
            endpoint = f"tcp/127.0.0.1:{local_port}"
            start([*fleet_cli, "map-service", "--db", str(work / f"{link}.db"), "--origin",
                   f"{ORIGIN[0]},{ORIGIN[1]}", "--connect", endpoint, "--fleet", fleet],
                  "map.log")
            uav_cfg = _config(work / f"uav-{link}.json5", link, ["tcp/127.0.0.1:7447"],
                              [f"tcp/{GROUND_IP}:{proxy_port}"])
            uav_router = start(["ip", "netns", "exec", NS, *fleet_cli, "router",
                                "--zenoh-config", str(uav_cfg)], "uav-router.log")
            _readline(uav_router, 180)  # its ready line: listening
            probe = start(["ip", "netns", "exec", NS, sys.executable, "-m",
                           "benchmarks.link_probe", fleet, "tcp/127.0.0.1:7447"], "probe.log")
            lines: list[dict[str, Any]] = []
            with open_session(BusSettings(mode="client", connect=(endpoint,),
                                          fleet=fleet)) as session:
                client = MapClient(session, fleet, timeout_s=10.0, retry_s=30.0)
                deadline = time.monotonic() + 60
                while not client.answers() and time.monotonic() < deadline:
                    time.sleep(0.2)
                while (line := _readline(probe, 120)).get("event") != "ready":
                    lines.append(line)

                def read_probe() -> None:
                    assert probe.stdout is not None
                    for raw in probe.stdout:
                        lines.append(json.loads(raw))

                threading.Thread(target=read_probe, daemon=True).start()
                time.sleep(3.0)  # the link settles
                sent: dict[int, float] = {}
                for i in range(edits):
                    t0 = time.time()
                    lon, lat = FRAME.to_wgs84(100.0 * (i % 50), 100.0 * (i // 50))
                    reply = client.add(Zone.model_validate({
                        "id": f"z{i}", "geometry": {"type": "Circle", "center": [lon, lat],
                                                    "radius_m": 10}}))
                    if reply.accepted:
                        sent[reply.revision] = t0
                    time.sleep(max(0.0, t0 + period_s - time.time()))
                last = max(sent, default=None)  # None: no edit accepted (reported as such)
                deadline = time.monotonic() + 120
                while last is not None and time.monotonic() < deadline and not any(
                        line.get("rev") == last for line in lines):
                    time.sleep(0.2)
        finally:
            for proc in reversed(procs):
                proc.terminate()
            for proc in procs:
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            proxy.stop()
    applied: dict[int, float] = {}
    order: list[int] = []
    for line in lines:
        if "rev" in line:
            order.append(int(line["rev"]))
            applied.setdefault(int(line["rev"]), float(line["t"]))
    latencies_ms = sorted((applied[r] - t) * 1e3 for r, t in sent.items() if r in applied)
    drops = sum(1 for line in lines if line.get("alive") is False)
    return {
        "link": link, "edits": len(sent), "applied": len(latencies_ms),
        "missing": sorted(set(sent) - set(applied)),
        "in_order": order == sorted(order),
        "p50_ms": round(statistics.median(latencies_ms), 1) if latencies_ms else None,
        "p99_ms": round(latencies_ms[min(len(latencies_ms) - 1,
                                         int(0.99 * len(latencies_ms)))], 1)
        if latencies_ms else None,
        "max_ms": round(latencies_ms[-1], 1) if latencies_ms else None,
        "session_drops": drops,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--edits", type=int, default=40)
    parser.add_argument("--period-s", type=float, default=1.0)
    parser.add_argument("--loss", type=float, default=0.3, help="drop probability, each way")
    parser.add_argument("--delay-ms", type=float, default=100.0, help="added delay, each way")
    parser.add_argument("--profiles", nargs="+", default=["lan", "radio"],
                        choices=["lan", "radio", *VARIANTS])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    results = []
    tmp = tempfile.mkdtemp(prefix="bench-links-")  # logs kept
    print(f"logs in {tmp}", file=sys.stderr)
    for link in args.profiles:
        results.append(run_profile(link, args.edits, args.period_s, args.loss,
                                   args.delay_ms, Path(tmp)))
    load = os.getloadavg()
    report = {"loss": args.loss, "delay_ms": args.delay_ms, "load": [round(x, 2) for x in load],
              "results": results}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"loss {args.loss:.0%} each way, +{args.delay_ms:g} ms each way, "
              f"load {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
        for r in results:
            print(f"{r['link']:>5}: {r['applied']}/{r['edits']} applied, in order "
                  f"{r['in_order']}, p50 {r['p50_ms']} ms, p99 {r['p99_ms']} ms, max "
                  f"{r['max_ms']} ms, session drops {r['session_drops']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
