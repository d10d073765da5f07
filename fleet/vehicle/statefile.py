"""A vehicle's state file, written atomically: the whole text to a temporary name beside it,
then ``os.replace`` onto the file, so a kill at any instant leaves either the previous state or
the new one, never a half-written file. Written by the kinematic driver
(``sim_agents.vehicle.driver``, ``--state-file``); kept in ``fleet.vehicle`` so any driver that
persists a state (a future one, a fake) writes it the same way."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


def write_atomic(path: Path, text: str) -> None:
    """Replace ``path`` by ``text`` atomically. On an ``OSError`` the temporary file is removed
    and the error raised again (``path`` is unchanged: the caller retries)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise
