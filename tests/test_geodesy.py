"""WGS84 ⇄ local frame: round trips, the origin, metric accuracy (exact geometry, no sampling)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.contract.geodesy import (
    WGS84_A_M,
    WGS84_F,
    GeodesyError,
    LocalFrame,
    meridian_arc_m,
)

ORIGINS = st.tuples(st.floats(-179.0, 179.0), st.floats(-80.0, 80.0))
OFFSETS_M = st.floats(-50_000.0, 50_000.0)


def _lon_lat_distance_m(a: tuple[float, float], b: tuple[float, float]) -> float:
    """Small-distance metric on the ellipsoid (meridian and prime-vertical radii)."""
    lat = math.radians((a[1] + b[1]) / 2)
    e2 = WGS84_F * (2 - WGS84_F)
    w = math.sqrt(1 - e2 * math.sin(lat) ** 2)
    meridian_r, normal_r = WGS84_A_M * (1 - e2) / w**3, WGS84_A_M / w
    dlat, dlon = math.radians(b[1] - a[1]), math.radians(b[0] - a[0])
    return math.hypot(meridian_r * dlat, normal_r * math.cos(lat) * dlon)


@settings(max_examples=300, deadline=None)
@given(ORIGINS, OFFSETS_M, OFFSETS_M)
def test_local_to_wgs84_round_trip_is_sub_centimetre(
    origin: tuple[float, float], east_m: float, north_m: float
) -> None:
    frame = LocalFrame.at(origin)
    back = frame.to_local(*frame.to_wgs84(east_m, north_m))
    assert math.dist(back, (east_m, north_m)) < 0.001


@settings(max_examples=300, deadline=None)
@given(ORIGINS, st.floats(-0.6, 0.6), st.floats(-0.45, 0.45))
def test_wgs84_to_local_round_trip_is_sub_centimetre(
    origin: tuple[float, float], dlon_deg: float, dlat_deg: float
) -> None:
    frame = LocalFrame.at(origin)
    point = ((origin[0] + dlon_deg + 180) % 360 - 180, origin[1] + dlat_deg)
    back = frame.to_wgs84(*frame.to_local(*point))
    assert _lon_lat_distance_m(point, back) < 0.001


@given(ORIGINS)
def test_origin_is_zero_and_axes_point_east_and_north(origin: tuple[float, float]) -> None:
    frame = LocalFrame.at(origin)
    east0, north0 = frame.to_local(*origin)
    assert abs(east0) < 1e-6 and abs(north0) < 1e-6
    east_m, north_m = frame.to_local(origin[0] + 0.01, origin[1])
    assert east_m > 0 and abs(north_m) < 2.0  # east (a parallel curves slightly)
    east_m, north_m = frame.to_local(origin[0], origin[1] + 0.01)
    assert north_m > 0 and abs(east_m) < 1e-6


def test_meridian_arc_matches_numerical_integration() -> None:
    e2 = WGS84_F * (2 - WGS84_F)
    steps = 20_000
    h = math.radians(45.0) / steps
    weights = [1 if i in (0, steps) else (4 if i % 2 else 2) for i in range(steps + 1)]
    integral = sum(
        w * WGS84_A_M * (1 - e2) / (1 - e2 * math.sin(i * h) ** 2) ** 1.5
        for i, w in enumerate(weights)
    ) * h / 3
    assert meridian_arc_m(45.0) == pytest.approx(integral, abs=1e-3)


@settings(max_examples=100, deadline=None)
@given(ORIGINS, OFFSETS_M, OFFSETS_M)
def test_local_distances_are_metric_within_31_ppm(
    origin: tuple[float, float], east_m: float, north_m: float
) -> None:
    frame = LocalFrame.at(origin)
    step_m = 100.0
    a = frame.to_wgs84(east_m, north_m)
    b = frame.to_wgs84(east_m + step_m, north_m)
    assert _lon_lat_distance_m(a, b) == pytest.approx(step_m, rel=31e-6 + 1e-6)


@pytest.mark.parametrize("point", [(float("nan"), 48.0), (11.0, math.inf), (11.0, 95.0),
                                   (200.0, 48.0), (80.0, 48.0)])
def test_bad_coordinates_raise(point: tuple[float, float]) -> None:
    with pytest.raises(GeodesyError):
        LocalFrame.at((11.0, 48.0)).to_local(*point)


def test_zone_shapes_in_the_local_frame() -> None:
    from fleet.contract.zone_geometry import LocalCircle, LocalPolygon, local_shape
    from tests.conftest import FRAME, circle_zone, square_zone

    circle = local_shape(circle_zone("c", 120.0, -80.0, 50.0), FRAME)
    assert isinstance(circle, LocalCircle) and circle.radius_m == 50.0
    assert math.dist(circle.center, (120.0, -80.0)) < 1e-6
    square = local_shape(square_zone("s", 0.0, 0.0, 200.0), FRAME)
    assert isinstance(square, LocalPolygon) and square.holes == []
    assert square.exterior[0] == square.exterior[-1]
    assert all(abs(abs(e) - 100.0) < 1e-6 and abs(abs(n) - 100.0) < 1e-6
               for e, n in square.exterior)


# --- the fast series are the plain ones, bit for bit ------------------------------------------

def _plain_conformal_tan(tau: float) -> float:
    from fleet.contract.geodesy import _E

    sigma = math.sinh(_E * math.atanh(_E * tau / math.hypot(1.0, tau)))
    return tau * math.hypot(1.0, sigma) - sigma * math.hypot(1.0, tau)


def _plain_geodetic_tan(tau_prime: float) -> float:
    from fleet.contract.geodesy import _E2

    tau = tau_prime
    for _ in range(8):
        tau_i = _plain_conformal_tan(tau)
        step = ((tau_prime - tau_i) / math.hypot(1.0, tau_i) * (1 + (1 - _E2) * tau * tau)
                / ((1 - _E2) * math.hypot(1.0, tau)))
        tau += step
        if abs(step) < 1e-15 * max(1.0, abs(tau)):
            break
    return tau


def _plain_tm_forward(lat_rad: float, dlon_rad: float) -> tuple[float, float]:
    from fleet.contract.geodesy import _ALPHA

    tau_prime = _plain_conformal_tan(math.tan(lat_rad))
    xi_p = math.atan2(tau_prime, math.cos(dlon_rad))
    eta_p = math.asinh(math.sin(dlon_rad) / math.hypot(tau_prime, math.cos(dlon_rad)))
    xi, eta = xi_p, eta_p
    for j, alpha in enumerate(_ALPHA, start=1):
        xi += alpha * math.sin(2 * j * xi_p) * math.cosh(2 * j * eta_p)
        eta += alpha * math.cos(2 * j * xi_p) * math.sinh(2 * j * eta_p)
    return xi, eta


def _plain_tm_inverse(xi: float, eta: float) -> tuple[float, float]:
    from fleet.contract.geodesy import _BETA

    xi_p, eta_p = xi, eta
    for j, beta in enumerate(_BETA, start=1):
        xi_p -= beta * math.sin(2 * j * xi) * math.cosh(2 * j * eta)
        eta_p -= beta * math.cos(2 * j * xi) * math.sinh(2 * j * eta)
    tau_prime = math.sin(xi_p) / math.hypot(math.sinh(eta_p), math.cos(xi_p))
    dlon = math.atan2(math.sinh(eta_p), math.cos(xi_p))
    return math.atan(_plain_geodetic_tan(tau_prime)), dlon


@settings(max_examples=500, deadline=None)
@given(st.floats(-1.55, 1.55), st.floats(-0.5, 0.5), st.floats(-1.5, 1.5),
       st.floats(-0.3, 0.3))
def test_the_conversions_are_the_plain_series_bit_for_bit(
    lat_rad: float, dlon_rad: float, xi: float, eta: float
) -> None:
    """The series with their loop overhead cut are the plain loops, float for float."""
    from fleet.contract import geodesy as g

    assert g._tm_forward(lat_rad, dlon_rad) == _plain_tm_forward(lat_rad, dlon_rad)
    assert g._tm_inverse(xi, eta) == _plain_tm_inverse(xi, eta)
    assert g._conformal_tan(math.tan(lat_rad)) == _plain_conformal_tan(math.tan(lat_rad))


@settings(max_examples=200, deadline=None)
@given(ORIGINS, OFFSETS_M, OFFSETS_M)
def test_a_remembered_conversion_is_the_fresh_one(
    origin: tuple[float, float], east_m: float, north_m: float
) -> None:
    frame = LocalFrame.at(origin)
    lon_lat = frame.to_wgs84(east_m, north_m)
    assert frame.to_wgs84(east_m, north_m) == lon_lat == LocalFrame.at(origin).to_wgs84(
        east_m, north_m)
    assert frame.to_wgs84(north_m, east_m) == LocalFrame.at(origin).to_wgs84(north_m, east_m)
    local = frame.to_local(*lon_lat)
    assert frame.to_local(*lon_lat) == local == LocalFrame.at(origin).to_local(*lon_lat)
    # a bad point after a remembered one still raises, and the good one is still right
    with pytest.raises(GeodesyError):
        frame.to_local(origin[0], 95.0)
    with pytest.raises(GeodesyError):
        frame.to_wgs84(math.nan, north_m)
    assert frame.to_local(*lon_lat) == local
    assert frame.to_wgs84(east_m, north_m) == lon_lat
