"""Who a Zenoh config file says its holder is: the principal of its credential.

The operator tools (``fleet zones``) use it to send edits on the operator's own edit key
(``map/edit/<name>``, :func:`fleet.contract.keys.map_edit_by`): the router's ACL lets only the
credential ``operator.<name>`` query that key, so the map service records *authenticated*
identities. A config without a credential (an insecure bus) names nobody.
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from fleet.security import pki


def _get(config: zenoh.Config, key: str) -> str | None:
    try:
        value = json.loads(config.get_json(key))
    except (zenoh.ZError, ValueError):
        return None
    return value if isinstance(value, str) and value else None


def principal_of_config(path: Path | None) -> str | None:
    """The principal of ``path``'s credential: its TLS certificate's CN, else its usrpwd user."""
    if path is None:
        return None
    config = zenoh.Config.from_file(str(path))
    cert = _get(config, "transport/link/tls/connect_certificate")
    if cert is not None:
        return pki.common_name(Path(cert))
    return _get(config, "transport/auth/usrpwd/user")


def operator_name(path: Path | None) -> str:
    """The operator name behind a config (``operator.<name>`` → name, ``launcher``), or ``''``."""
    principal = principal_of_config(path) or ""
    role, _, name = principal.partition(".")
    if role == "operator":
        return name
    return "launcher" if principal == "launcher" else ""
