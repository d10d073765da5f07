"""WGS84 (lon, lat) on the wire ⇄ a local metric frame (east, north metres) for planning.

The local frame is a transverse Mercator projection on the WGS84 ellipsoid, centred on the
fleet origin (central meridian through the origin, scale 1 on it, origin at (0, 0)). It is
conformal, and its scale error is ``≈ east² / (2 R²)``: under 31 ppm (3 cm per km) within
50 km of the origin, zero along the north axis. The forward and inverse maps use Krüger's
series to order n⁶ (Karney 2011), exact to well under a millimetre over thousands of km, so
a round trip (lon, lat) → (east, north) → (lon, lat) is sub-millimetre, and vice versa.

Pure functions of plain floats; no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

WGS84_A_M = 6_378_137.0
WGS84_F = 1 / 298.257223563

_N = WGS84_F / (2 - WGS84_F)
_E = math.sqrt(WGS84_F * (2 - WGS84_F))
_E2 = _E * _E
_RECTIFYING_RADIUS_M = (
    WGS84_A_M / (1 + _N) * (1 + _N**2 / 4 + _N**4 / 64 + _N**6 / 256)
)
_n = _N
_ALPHA = (
    _n / 2 - 2 * _n**2 / 3 + 5 * _n**3 / 16 + 41 * _n**4 / 180 - 127 * _n**5 / 288
    + 7891 * _n**6 / 37800,
    13 * _n**2 / 48 - 3 * _n**3 / 5 + 557 * _n**4 / 1440 + 281 * _n**5 / 630
    - 1983433 * _n**6 / 1935360,
    61 * _n**3 / 240 - 103 * _n**4 / 140 + 15061 * _n**5 / 26880 + 167603 * _n**6 / 181440,
    49561 * _n**4 / 161280 - 179 * _n**5 / 168 + 6601661 * _n**6 / 7257600,
    34729 * _n**5 / 80640 - 3418889 * _n**6 / 1995840,
    212378941 * _n**6 / 319334400,
)
_BETA = (
    _n / 2 - 2 * _n**2 / 3 + 37 * _n**3 / 96 - _n**4 / 360 - 81 * _n**5 / 512
    + 96199 * _n**6 / 604800,
    _n**2 / 48 + _n**3 / 15 - 437 * _n**4 / 1440 + 46 * _n**5 / 105
    - 1118711 * _n**6 / 3870720,
    17 * _n**3 / 480 - 37 * _n**4 / 840 - 209 * _n**5 / 4480 + 5569 * _n**6 / 90720,
    4397 * _n**4 / 161280 - 11 * _n**5 / 504 - 830251 * _n**6 / 7257600,
    4583 * _n**5 / 161280 - 108847 * _n**6 / 3991680,
    20648693 * _n**6 / 638668800,
)
_ONE_MINUS_E2 = 1 - _E2
#: (2j, alpha_j) and (2j, beta_j), j = 1..6: the series' terms (``2 * j * x`` is ``(2 * j) * x``)
_ALPHA_TERMS = tuple((2 * j, a) for j, a in enumerate(_ALPHA, start=1))
_BETA_TERMS = tuple((2 * j, b) for j, b in enumerate(_BETA, start=1))
MAX_LAT_DEG = 89.9
MAX_OFFSET_DEG = 30.0


class GeodesyError(ValueError):
    """Coordinates outside what the local frame supports (poles, far from the origin)."""


def _conformal_tan(tau: float) -> float:
    """tan of the conformal latitude, from tan of the geodetic latitude (Karney eq. 7)."""
    h = math.hypot(1.0, tau)
    sigma = math.sinh(_E * math.atanh(_E * tau / h))
    return tau * math.hypot(1.0, sigma) - sigma * h


def _geodetic_tan(tau_prime: float) -> float:
    """Inverse of :func:`_conformal_tan` by Newton's method (converges in 2-3 steps).

    (:func:`_conformal_tan` inlined: the same operations in the same order, each ``hypot(1,
    tau)`` computed once, so the result is bit-for-bit the plain loop's.)"""
    hypot, sinh, atanh = math.hypot, math.sinh, math.atanh
    tau = tau_prime
    for _ in range(8):
        h = hypot(1.0, tau)
        sigma = sinh(_E * atanh(_E * tau / h))
        tau_i = tau * hypot(1.0, sigma) - sigma * h
        step = (
            (tau_prime - tau_i)
            / hypot(1.0, tau_i)
            * (1 + _ONE_MINUS_E2 * tau * tau)
            / (_ONE_MINUS_E2 * h)
        )
        tau += step
        if abs(step) < 1e-15 * max(1.0, abs(tau)):
            break
    return tau


def _check_lon_lat(lon_deg: float, lat_deg: float) -> None:
    if not (math.isfinite(lon_deg) and math.isfinite(lat_deg)):
        raise GeodesyError(f"non-finite coordinate ({lon_deg}, {lat_deg})")
    if not (-180.0 <= lon_deg <= 180.0 and -MAX_LAT_DEG <= lat_deg <= MAX_LAT_DEG):
        raise GeodesyError(f"({lon_deg}, {lat_deg}) is not a valid (lon, lat) in degrees")


def _wrap_deg(delta_deg: float) -> float:
    return (delta_deg + 180.0) % 360.0 - 180.0


def _tm_forward(lat_rad: float, dlon_rad: float) -> tuple[float, float]:
    """(xi, eta) of the transverse Mercator projection, unscaled."""
    tau_prime = _conformal_tan(math.tan(lat_rad))
    xi_p = math.atan2(tau_prime, math.cos(dlon_rad))
    eta_p = math.asinh(math.sin(dlon_rad) / math.hypot(tau_prime, math.cos(dlon_rad)))
    xi, eta = xi_p, eta_p
    sin, cos, sinh, cosh = math.sin, math.cos, math.sinh, math.cosh
    for k, alpha in _ALPHA_TERMS:
        xi += alpha * sin(k * xi_p) * cosh(k * eta_p)
        eta += alpha * cos(k * xi_p) * sinh(k * eta_p)
    return xi, eta


def _tm_inverse(xi: float, eta: float) -> tuple[float, float]:
    """(lat_rad, dlon_rad) from unscaled (xi, eta)."""
    xi_p, eta_p = xi, eta
    sin, cos, sinh, cosh = math.sin, math.cos, math.sinh, math.cosh
    for k, beta in _BETA_TERMS:
        xi_p -= beta * sin(k * xi) * cosh(k * eta)
        eta_p -= beta * cos(k * xi) * sinh(k * eta)
    tau_prime = math.sin(xi_p) / math.hypot(math.sinh(eta_p), math.cos(xi_p))
    dlon = math.atan2(math.sinh(eta_p), math.cos(xi_p))
    return math.atan(_geodetic_tan(tau_prime)), dlon


@dataclass(frozen=True)
class LocalFrame:
    """East/north metres about ``origin`` (lon, lat degrees). Build once, convert many.

    Each direction remembers its last conversion (one entry, any thread): converting the same
    point again (a hovering vehicle's telemetry, a planner's checks of one sample) returns the
    same floats without the series. Zero coordinates are not remembered (``-0.0 == 0.0``)."""

    origin_lon_deg: float
    origin_lat_deg: float
    _north0_m: float = field(init=False, repr=False, compare=False)
    #: the last (lon, lat, east, north) of each direction, replaced whole (one store)
    _last_local: list[tuple[float, float, float, float]] = field(
        init=False, repr=False, compare=False, default_factory=lambda: [(0.0, 0.0, 0.0, 0.0)])
    _last_wgs84: list[tuple[float, float, float, float]] = field(
        init=False, repr=False, compare=False, default_factory=lambda: [(0.0, 0.0, 0.0, 0.0)])

    def __post_init__(self) -> None:
        _check_lon_lat(self.origin_lon_deg, self.origin_lat_deg)
        xi0, _ = _tm_forward(math.radians(self.origin_lat_deg), 0.0)
        object.__setattr__(self, "_north0_m", _RECTIFYING_RADIUS_M * xi0)

    @classmethod
    def at(cls, origin: tuple[float, float]) -> LocalFrame:
        return cls(origin_lon_deg=origin[0], origin_lat_deg=origin[1])

    def to_local(self, lon_deg: float, lat_deg: float) -> tuple[float, float]:
        """(lon, lat) degrees → (east_m, north_m)."""
        last = self._last_local[0]
        if lon_deg == last[0] and lat_deg == last[1] and lon_deg and lat_deg:
            return last[2], last[3]
        east, north = self._to_local(lon_deg, lat_deg)
        self._last_local[0] = (lon_deg, lat_deg, east, north)
        return east, north

    def _to_local(self, lon_deg: float, lat_deg: float) -> tuple[float, float]:
        _check_lon_lat(lon_deg, lat_deg)
        dlon_deg = _wrap_deg(lon_deg - self.origin_lon_deg)
        if abs(dlon_deg) > MAX_OFFSET_DEG:
            raise GeodesyError(f"longitude {lon_deg} is too far from the origin's")
        xi, eta = _tm_forward(math.radians(lat_deg), math.radians(dlon_deg))
        return _RECTIFYING_RADIUS_M * eta, _RECTIFYING_RADIUS_M * xi - self._north0_m

    def to_wgs84(self, east_m: float, north_m: float) -> tuple[float, float]:
        """(east_m, north_m) → (lon, lat) degrees."""
        last = self._last_wgs84[0]
        if east_m == last[2] and north_m == last[3] and east_m and north_m:
            return last[0], last[1]
        lon, lat = self._to_wgs84(east_m, north_m)
        self._last_wgs84[0] = (lon, lat, east_m, north_m)
        return lon, lat

    def _to_wgs84(self, east_m: float, north_m: float) -> tuple[float, float]:
        if not (math.isfinite(east_m) and math.isfinite(north_m)):
            raise GeodesyError(f"non-finite local coordinate ({east_m}, {north_m})")
        xi = (north_m + self._north0_m) / _RECTIFYING_RADIUS_M
        eta = east_m / _RECTIFYING_RADIUS_M
        lat_rad, dlon_rad = _tm_inverse(xi, eta)
        lon_deg = _wrap_deg(self.origin_lon_deg + math.degrees(dlon_rad))
        return lon_deg, math.degrees(lat_rad)

    def ring_to_local(self, ring: list[tuple[float, float]]) -> list[tuple[float, float]]:
        return [self.to_local(lon, lat) for lon, lat in ring]

    def ring_to_wgs84(self, ring: list[tuple[float, float]]) -> list[tuple[float, float]]:
        return [self.to_wgs84(east, north) for east, north in ring]


def meridian_arc_m(lat_deg: float) -> float:
    """Distance along the meridian from the equator to ``lat_deg`` (metres)."""
    xi, _ = _tm_forward(math.radians(lat_deg), 0.0)
    return _RECTIFYING_RADIUS_M * xi
