"""Argument types shared by every command line (``fleet`` and the agents' ``python -m``).

Each parses one flag value or raises ``argparse.ArgumentTypeError`` with a message naming
what was expected, so bad flags exit 2 with a clear line.
"""

from __future__ import annotations

import argparse
import math


def lon_lat(text: str) -> tuple[float, float]:
    """``LON,LAT`` in degrees (GeoJSON order)."""
    try:
        lon_s, lat_s = text.split(",")
        lon, lat = float(lon_s), float(lat_s)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"expected LON,LAT in degrees, got {text!r}") from error
    if not (math.isfinite(lon) and math.isfinite(lat) and -180 <= lon <= 180
            and -90 < lat < 90):
        raise argparse.ArgumentTypeError(f"{text!r} is not a valid LON,LAT")
    return lon, lat


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from error
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive(text: str) -> float:
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def non_negative(text: str) -> float:
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def fraction(text: str) -> float:
    value = non_negative(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1], got {text!r}")
    return value


def sysid(text: str) -> int:
    """A MAVLink system id, 1..254."""
    try:
        value = int(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from error
    if not 1 <= value <= 254:
        raise argparse.ArgumentTypeError(f"a MAVLink system id is 1..254, got {value}")
    return value
