"""Real PX4 SITL (SIH quadrotor) for the tests: instances in a private network namespace.

PX4 SITL binds its MAVLink ports on 0.0.0.0 (and its SIH needs no simulator), so every test
starts its instances inside a network namespace of its own, joined to the host by a veth pair
(host ``10.231.N.1``, namespace ``10.231.N.2``). The agent, on the host, talks to instance
``i`` with ``udpout://10.231.N.2:<14580+i>`` (PX4's onboard link: it answers whoever writes to
it). Teardown kills each PX4 by PID, deletes the namespace and the veth, removes PX4's daemon
socket; nothing is left behind.

The build is found through ``PX4_SITL_DIR`` (a PX4 build directory: ``bin/px4`` and ``etc/``,
e.g. ``PX4-Autopilot/build/px4_sitl_default``); without it the tests skip (docs/px4.md).

After a flight, :meth:`Px4Instance.track` reads PX4's own log (ULog, ``pyulog``): the SIH
ground truth ``vehicle_global_position_groundtruth`` (where the simulated vehicle really was).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

ONBOARD_PORT = 14580  # PX4 instance i: its onboard MAVLink link listens on 14580 + i
AUTOSTART_SIH_QUADX = "10040"


def sitl_dir() -> Path | None:
    raw = os.environ.get("PX4_SITL_DIR", "")
    if not raw:
        return None
    path = Path(raw)
    return path if (path / "bin" / "px4").is_file() and (path / "etc").is_dir() else None


def skip_reason() -> str | None:
    """Why the PX4 tests cannot run here (None: they can)."""
    if sitl_dir() is None:
        return ("no PX4 SITL build: set PX4_SITL_DIR to a px4_sitl_default build directory "
                "(docs/px4.md)")
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return "PX4 SITL runs in a private network namespace: needs root and iproute2 (ip)"
    return None


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@dataclass
class Px4Instance:
    index: int
    proc: subprocess.Popen[bytes]
    workdir: Path
    host_ip: str
    ns_ip: str

    @property
    def sysid(self) -> int:
        return self.index + 1

    @property
    def url(self) -> str:
        return f"udpout://{self.ns_ip}:{ONBOARD_PORT + self.index}"

    def log_text(self) -> str:
        return (self.workdir / "out.log").read_text(errors="replace")

    def ulog(self) -> Path | None:
        logs = sorted((self.workdir / "log").glob("*/*.ulg"))
        return logs[-1] if logs else None

    def track(self) -> list[tuple[float, float, float]]:
        """(lon, lat, alt AMSL) of the SIH ground truth, in time order (the newest log)."""
        from pyulog import ULog  # only the PX4 tests need it

        path = self.ulog()
        assert path is not None, f"no ULog in {self.workdir / 'log'}"
        ulog = ULog(str(path), ["vehicle_global_position_groundtruth"])
        (data,) = [d for d in ulog.data_list
                   if d.name == "vehicle_global_position_groundtruth"]
        lat, lon, alt = data.data["lat"], data.data["lon"], data.data["alt"]
        return [(float(lon[k]), float(lat[k]), float(alt[k])) for k in range(len(lat))]


@dataclass
class Px4Sitl:
    """A network namespace and the PX4 instances started in it."""

    build: Path
    root: Path  # working directories go below
    slot: int  # 10.231.<slot>.0/30
    name: str = ""
    instances: list[Px4Instance] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.name = f"px4t{os.getpid() % 10000}s{self.slot}"
        self.host_ip, self.ns_ip = f"10.231.{self.slot}.1", f"10.231.{self.slot}.2"
        self._veth = f"vh{os.getpid() % 10000}s{self.slot}"

    def __enter__(self) -> Px4Sitl:
        _ip("netns", "add", self.name)
        try:
            _ip("netns", "exec", self.name, "ip", "link", "set", "lo", "up")
            _ip("link", "add", self._veth, "type", "veth", "peer", "name", "px4ns")
            _ip("link", "set", "px4ns", "netns", self.name)
            _ip("addr", "add", f"{self.host_ip}/30", "dev", self._veth)
            _ip("link", "set", self._veth, "up")
            _ip("netns", "exec", self.name, "ip", "addr", "add", f"{self.ns_ip}/30", "dev",
                "px4ns")
            _ip("netns", "exec", self.name, "ip", "link", "set", "px4ns", "up")
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def start(self, home_lon_lat: tuple[float, float], home_amsl_m: float,
              params: dict[str, float] | None = None, timeout_s: float = 60.0) -> Px4Instance:
        """Start the next instance (index = how many are running) with its home there; wait
        until PX4 says it is ready for takeoff; set ``params`` (``param set`` on its shell)."""
        index = len(self.instances)
        workdir = self.root / f"px4-{index}"
        workdir.mkdir(parents=True, exist_ok=True)
        sock = Path(f"/tmp/px4-sock-{index}")
        sock.unlink(missing_ok=True)  # a stale daemon socket of a killed instance
        env = {**os.environ, "PX4_SYS_AUTOSTART": AUTOSTART_SIH_QUADX,
               "PX4_SIMULATOR": "sihsim", "PX4_SIM_MODEL": "sihsim_quadx",
               "PX4_HOME_LON": f"{home_lon_lat[0]:.7f}", "PX4_HOME_LAT": f"{home_lon_lat[1]:.7f}",
               "PX4_HOME_ALT": f"{home_amsl_m:.2f}"}
        with open(workdir / "out.log", "wb") as out, open(workdir / "err.log", "wb") as err:
            proc = subprocess.Popen(
                ["ip", "netns", "exec", self.name, str(self.build / "bin" / "px4"), "-i",
                 str(index), "-d", str(self.build / "etc")],
                cwd=workdir, env=env, stdout=out, stderr=err, stdin=subprocess.DEVNULL)
        inst = Px4Instance(index, proc, workdir, self.host_ip, self.ns_ip)
        self.instances.append(inst)
        deadline = time.monotonic() + timeout_s
        while "Ready for takeoff" not in inst.log_text():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"PX4 instance {index} not ready (exit {proc.poll()}): "
                                     + inst.log_text()[-2000:])
            time.sleep(0.2)
        for name, value in (params or {}).items():
            self.param(inst, name, value)
        return inst

    def param(self, inst: Px4Instance, name: str, value: float) -> None:
        """``param set`` through PX4's own shell client (``bin/px4-param``)."""
        out = subprocess.run([str(self.build / "bin" / "px4-param"), "--instance",
                              str(inst.index), "set", name, str(value)],
                             capture_output=True, timeout=20, cwd=inst.workdir)
        assert out.returncode == 0, f"param set {name} {value}: {out.stdout!r} {out.stderr!r}"

    def close(self) -> None:
        for inst in self.instances:
            if inst.proc.poll() is None:
                inst.proc.send_signal(signal.SIGTERM)
                try:
                    inst.proc.wait(10)
                except subprocess.TimeoutExpired:
                    inst.proc.kill()
                    inst.proc.wait(10)
            Path(f"/tmp/px4-sock-{inst.index}").unlink(missing_ok=True)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True, timeout=10)
        subprocess.run(["ip", "link", "del", self._veth], capture_output=True, timeout=10)
