"""Where a client finds the fleet: the one place that resolves the bus endpoint and fleet name.

Endpoint (first that is set wins):

1. ``--connect ENDPOINT`` (repeatable),
2. ``$FLEET_ENDPOINT`` (comma-separated),
3. ``RUN_DIR/endpoint``, written by a running ``fleet up`` (``RUN_DIR`` is ``$FLEET_RUN_DIR``
   or ``out/run``, the launcher's default, relative to the current directory: from another
   directory, set ``$FLEET_RUN_DIR`` to the launcher's run directory),
4. ``tcp/127.0.0.1:7447``, the Zenoh default (``fleet up`` listens on that port, with TLS
   unless ``--insecure``: a secured fleet is reached through its credential, below).

Credential (a secured fleet, the default of ``fleet up``): ``--zenoh-config FILE``, then
``$FLEET_ZENOH_CONFIG``, then ``RUN_DIR/zenoh-config`` (the path of the operator credential a
running ``fleet up`` made for the operator's other terminals) — used only when the endpoint
is not given by ``--connect`` or ``$FLEET_ENDPOINT``: the config names its own endpoint.

Fleet name: ``--fleet``, then ``$FLEET_NAME``, then ``RUN_DIR/fleet`` (the running fleet's),
then ``demo`` (``fleet up``'s default). When nothing answers, :func:`explain` says what was
tried and where each candidate came from, without Zenoh's internals.
"""

from __future__ import annotations

import json
import os
import re
import socket
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from fleet.contract.bus import DEFAULT_ENDPOINT  # tcp/127.0.0.1:7447, the Zenoh default

__all__ = ["DEFAULT_ENDPOINT", "Resolved", "explain", "resolve_credential", "resolve_endpoints",
           "resolve_fleet"]
DEFAULT_FLEET_NAME = "demo"
DEFAULT_RUN_DIR = Path("out/run")
ENV_ENDPOINT = "FLEET_ENDPOINT"
ENV_RUN_DIR = "FLEET_RUN_DIR"
ENV_FLEET = "FLEET_NAME"
ENV_LISTEN = "FLEET_LISTEN"  # where ``fleet up`` listens unless --listen says
ENV_ZENOH_CONFIG = "FLEET_ZENOH_CONFIG"
ENDPOINT_FILE = "endpoint"
CONFIG_FILE = "zenoh-config"
FLEET_FILE = "fleet"
_RUST_LOCATION = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")


@dataclass(frozen=True)
class Resolved:
    """The endpoints to connect to and where they came from (for error messages)."""

    endpoints: tuple[str, ...]
    source: str


def run_dir() -> Path:
    return Path(os.environ.get(ENV_RUN_DIR) or DEFAULT_RUN_DIR)


def _read(path: Path) -> str:
    try:
        return path.read_text().strip()
    except (OSError, UnicodeDecodeError):
        return ""


def resolve_endpoints(flags: Sequence[str]) -> Resolved:
    if flags:
        return Resolved(tuple(flags), "--connect")
    env = [e.strip() for e in os.environ.get(ENV_ENDPOINT, "").split(",") if e.strip()]
    if env:
        return Resolved(tuple(env), f"${ENV_ENDPOINT}")
    path = run_dir() / ENDPOINT_FILE
    written = _read(path)
    if written:
        return Resolved((written,), f"{path} (written by a running fleet up)")
    return Resolved((DEFAULT_ENDPOINT,), "the default")


def resolve_credential() -> tuple[Path | None, str]:
    """The operator credential to use when neither --connect nor --zenoh-config is given, and
    where it came from (for error messages)."""
    if os.environ.get(ENV_ENDPOINT, "").strip():
        return None, ""
    env = os.environ.get(ENV_ZENOH_CONFIG, "").strip()
    if env:
        return Path(env), f"${ENV_ZENOH_CONFIG}"
    path = run_dir() / CONFIG_FILE
    written = _read(path)
    if written and Path(written).is_file():
        return Path(written), f"{path.absolute()}, the operator credential of a running fleet up"
    return None, ""


def resolve_config() -> Path | None:
    """The operator credential to use when neither --connect nor --zenoh-config is given."""
    return resolve_credential()[0]


def resolve_fleet(flag: str | None) -> str:
    if flag:
        return flag
    return (os.environ.get(ENV_FLEET) or _read(run_dir() / FLEET_FILE)
            or DEFAULT_FLEET_NAME)


def _listening(endpoint: str) -> str:
    """``HOST:PORT`` if something accepts a TCP connection there, else ``""`` (a TLS router
    is a TCP listener too: this tells "nobody there" from "someone who did not answer us")."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit() or not host:
        return ""
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=0.5):
            return address
    except (OSError, ValueError):
        return ""


_TLS_FILES = ("root_ca_certificate", "connect_certificate", "connect_private_key")


def _missing_files(credential: Path) -> list[str]:
    """The certificate and key files ``credential`` (a Zenoh config) names that are not there
    (a relative path is read from the current directory, not from the config's)."""
    import zenoh  # only on the error path

    try:
        config = zenoh.Config.from_file(str(credential))
    except (zenoh.ZError, OSError, ValueError):
        return []
    missing = []
    for name in _TLS_FILES:
        try:
            value = json.loads(config.get_json(f"transport/link/tls/{name}"))
        except (zenoh.ZError, ValueError):
            continue
        if isinstance(value, str) and value and not Path(value).is_file():
            missing.append(value)
    return missing


def explain(resolved: Resolved, credential: Path | None = None) -> str:
    """What was tried, for a "cannot connect" message: every endpoint and where it came from,
    then what to try next (a secured fleet's credential, ``$FLEET_RUN_DIR``)."""
    where = ", ".join(resolved.endpoints) or "no endpoint"
    tried = [f"{where} (from {resolved.source})"]
    if resolved.source == "the default":
        tried.append(f"no --connect, no ${ENV_ENDPOINT}, "
                     f"no {(run_dir() / ENDPOINT_FILE).absolute()}")
    text = "no Zenoh router answered at " + "; ".join(tried) + "."
    missing = _missing_files(credential) if credential is not None else []
    if missing:
        text += (f" {credential} names {', '.join(missing)}, not found from "
                 f"{Path.cwd()}: a relative path is read from the current directory.")
    for endpoint in resolved.endpoints:
        address = _listening(endpoint)
        if address and endpoint.startswith("tcp/"):
            text += (f" Something listens on {address} but did not answer Zenoh over tcp/: a "
                     f"secured fleet (fleet up's default) listens on tls/{address} and admits "
                     "only its own credentials.")
        elif address and credential is not None:
            text += (f" Something listens on {address} but refused {credential}: every "
                     "fleet up makes a new CA, use the running fleet's credential.")
        elif endpoint.startswith("tls/") and credential is None:
            text += (f" {endpoint} is TLS: it needs the fleet's credential (--zenoh-config "
                     f"FILE or ${ENV_ZENOH_CONFIG}).")
    if credential is None:
        text += (f" A fleet started in another directory: set ${ENV_RUN_DIR} to its run "
                 "directory (the one holding endpoint and zenoh-config, e.g. "
                 "/path/to/out/run).")
    return (text + " Is a fleet running (fleet up)? Otherwise pass --connect ENDPOINT or set "
            f"${ENV_ENDPOINT}.")


def clean_error(text: str) -> str:
    """Zenoh's error text without the Rust source location it ends with."""
    return _RUST_LOCATION.sub("", text).strip()


def write_run_files(directory: Path, endpoint: str, fleet: str,
                    operator_config: Path | None = None) -> None:
    """Tell clients started in this directory where the fleet is (``fleet up``), and on a
    secured bus which credential to use."""
    files = [(ENDPOINT_FILE, endpoint), (FLEET_FILE, fleet)]
    if operator_config is not None:
        files.append((CONFIG_FILE, str(operator_config.resolve())))
    for name, value in files:
        tmp = directory / f".{name}.tmp"
        tmp.write_text(value + "\n")
        os.replace(tmp, directory / name)


def remove_run_files(directory: Path) -> None:
    for name in (ENDPOINT_FILE, FLEET_FILE, CONFIG_FILE):
        (directory / name).unlink(missing_ok=True)
