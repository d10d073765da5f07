"""A map subscriber on a UAV host, for bench_links: prints one JSON line per applied map
revision (``{"rev": R, "t": wall time}``) and per change of the map service's liveliness
(``{"alive": bool, "t": ...}``, a dropped session shows as ``false``). Runs until SIGTERM.

``python -m benchmarks.link_probe FLEET ENDPOINT``
"""

from __future__ import annotations

import json
import sys
import time

import zenoh

from fleet.contract import keys
from fleet.contract.bus import BusSettings, open_session, stop_on_signals
from fleet.services.map_client import MapState, MapSubscriber


def main() -> int:
    fleet, endpoint = sys.argv[1], sys.argv[2]
    stop = stop_on_signals()

    def say(**fields: object) -> None:
        print(json.dumps({**fields, "t": time.time()}), flush=True)

    def on_update(state: MapState, _change: object) -> None:
        say(rev=state.revision)

    with open_session(BusSettings(mode="client", connect=(endpoint,), fleet=fleet)) as session:
        token_sub = session.liveliness().declare_subscriber(
            keys.map_service_alive(fleet),
            lambda s: say(alive=s.kind == zenoh.SampleKind.PUT), history=True)
        with MapSubscriber(session, fleet, on_update=on_update):
            say(event="ready")
            while not stop.wait(0.2):
                pass
        token_sub.undeclare()  # type: ignore[no-untyped-call]
    return 0


if __name__ == "__main__":
    sys.exit(main())
