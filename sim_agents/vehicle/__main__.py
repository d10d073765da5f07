"""``python -m sim_agents.vehicle --uav ID [flags]``: run one simulated UAV.

It runs the one vehicle agent (``fleet.vehicle.agent``, the MAVSDK vehicle's control logic)
flying the sim's kinematics as a driver (``driver.KinematicDriver``): the simulation is a peer
driver, not a vehicle of its own (issue 11). Without ``--start`` it stands at its first path's
first point; with ``--state-file`` the driver persists the vehicle's flight state and a
restarted vehicle resumes from it (the agent takes over); the fault flags are
``fleet.vehicle.fault_injection``'s. ``--driver kinematic`` is still accepted (the only value:
scripts of session 8 pass it); the sim's own node (``--driver node``) is gone.

Prints one JSON line ``{"event": "ready", ...}`` on stdout once it serves (it has the fleet's
origin from the map service and its subscriptions are declared); stops on SIGINT or SIGTERM.
Exit codes: 0 stopped, 2 bad usage, 3 the bus could not be opened, 70 an injected crash
(``--fault-crash-after-s``).
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from fleet.cli.argtypes import fraction, lon_lat, non_negative, positive
from fleet.cli.service import Service, add_service_arguments, run_service
from fleet.vehicle.entry import add_vehicle_arguments, serve_agent
from sim_agents.vehicle.kinematics import Limits

if TYPE_CHECKING:
    import zenoh

    from fleet.contract import messages as wire
    from fleet.vehicle.agent import VehicleAgent
    from sim_agents.vehicle.driver import KinematicDriver


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sim_agents.vehicle",
        description="A simulated UAV (kinematic point mass): flies the latest valid path from "
        "its planner, hovers at targets, lands at the final point, publishes telemetry and "
        "progress; independently holds before any active zone it knows of.",
    )
    add_vehicle_arguments(
        p, rate_help="telemetry rate, wall-clock Hz (default 5)",
        track_help="append every simulated position (and every turn point between) as JSON "
        "lines, local metres: the exact flown track, for tests and plots")
    p.add_argument("--driver", choices=("kinematic",), default="kinematic",
                   help="kinematic (the only one, the default): the shared vehicle agent "
                   "flying the sim's kinematics as a driver; accepted for compatibility")
    p.add_argument("--start", type=lon_lat, default=None, metavar="LON,LAT",
                   help="where it stands on the ground at start (default: the first path's "
                   "first point)")
    p.add_argument("--time-scale", type=positive, default=1.0,
                   help="simulated seconds per wall second (default 1)")
    p.add_argument("--max-speed-m-s", type=positive, default=15.0,
                   help="maximum speed; it flies min(path speed, this) (default 15)")
    p.add_argument("--max-accel-m-s2", type=positive, default=4.0,
                   help="maximum acceleration and braking (default 4)")
    p.add_argument("--climb-rate-m-s", type=positive, default=3.0,
                   help="vertical speed climbing and landing (default 3)")
    p.add_argument("--state-file", type=Path, default=None, metavar="PATH",
                   help="write the vehicle's state here (atomically: before an upload, a "
                   "set-current or a mode change is acknowledged, and every second while it "
                   "moves) and resume from it at start if it exists")
    faults = p.add_argument_group("fault injection (tests)")
    faults.add_argument("--fault-seed", type=int, default=0, help="seed of the fault draws")
    faults.add_argument("--fault-drop-telemetry", type=fraction, default=0.0,
                        metavar="FRACTION", help="drop this fraction of telemetry samples")
    faults.add_argument("--fault-delay-s", type=non_negative, default=0.0, metavar="S",
                        help="publish telemetry S wall seconds late")
    faults.add_argument("--fault-crash-after-s", type=non_negative, default=None, metavar="S",
                        help="exit at once with code 70 after S wall seconds in the air")
    add_service_arguments(p, "WARNING")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("sim_agents.vehicle", build_parser().parse_args(argv), serve)


def serve(svc: Service) -> int | None:
    """The shared vehicle agent flying :class:`~sim_agents.vehicle.driver.KinematicDriver`."""
    from fleet.vehicle.agent import Options as AgentOptions
    from fleet.vehicle.fault_injection import CrashAfter
    from sim_agents.vehicle.driver import KinematicDriver

    args = svc.args
    limits = Limits(args.max_speed_m_s, args.max_accel_m_s2, args.climb_rate_m_s)
    options = AgentOptions(connect="kinematic", rate_hz=args.rate_hz, geofence=False,
                           map_lease_s=args.map_lease_s, track_file=args.track_file)

    def build(session: zenoh.Session, fleet: str, uav: str) -> VehicleAgent:
        driver = KinematicDriver(args.start, limits=limits, time_scale=args.time_scale,
                                 state_file=args.state_file, owner=f"{fleet}/{uav}",
                                 crash=CrashAfter(args.fault_crash_after_s))
        agent = kinematic_agent(args, driver)(session, fleet, uav, options, driver)
        driver.before_crash = agent.track.flush
        return agent

    return serve_agent(svc, build, driver="kinematic", time_scale=args.time_scale,
                       rate_hz=args.rate_hz)


def kinematic_agent(args: argparse.Namespace, driver: KinematicDriver) -> type[VehicleAgent]:
    """The agent class for the kinematic entry: without ``--start``, the driver is placed at
    the first point of the first path the agent takes; its telemetry passed through
    ``--fault-drop-telemetry`` / ``--fault-delay-s`` / ``--fault-seed``
    (``fleet.vehicle.fault_injection.TelemetryFaults``: the status queryable still answers
    the latest sample at once)."""
    from typing_extensions import override

    from fleet.vehicle.agent import VehicleAgent
    from fleet.vehicle.fault_injection import TelemetryFaults
    from fleet.vehicle.rules import flatten

    faults = TelemetryFaults(args.fault_seed, args.fault_drop_telemetry, args.fault_delay_s)
    faulty = args.fault_drop_telemetry > 0.0 or args.fault_delay_s > 0.0

    class FaultyTelemetry:
        """The telemetry publisher with the faults: ``put`` only (what the agent calls)."""

        def __init__(self, pub: zenoh.Publisher) -> None:
            self.pub = pub

        def put(self, payload: bytes) -> None:
            now = time.monotonic()
            faults.release(now, self.pub.put)
            if not faults.send(payload, now, self.pub.put) and faults.delay_s > 0:
                asyncio.get_running_loop().call_later(
                    faults.delay_s, lambda: faults.release(time.monotonic(), self.pub.put))

    class KinematicAgent(VehicleAgent):  # @override: mypy fails if the agent renames these
        @override
        async def _telemetry_loop(self, stop: asyncio.Event, pub: zenoh.Publisher) -> None:
            await super()._telemetry_loop(
                stop, FaultyTelemetry(pub) if faulty else pub)  # type: ignore[arg-type]

        @override
        def _on_path(self, key_expr: str, path: wire.Path, received: float) -> None:
            super()._on_path(key_expr, path, received)
            if self._pending is path and self.frame is not None:
                flat = flatten(path, self.frame.to_local)
                driver.know_exact(flat.lonlat)  # its items flown to the path's exact points
                if not driver.placed and flat.points:
                    driver.place(self.frame.to_wgs84(*flat.points[0]))

    return KinematicAgent


if __name__ == "__main__":
    sys.exit(main())
