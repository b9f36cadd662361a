"""Flat-earth NED <-> global mapping: round trips, known distances, accuracy vs WGS-84."""

from __future__ import annotations

import math

import pytest

from foldquad_core.geo import (
    WGS84_ECCENTRICITY_SQ,
    WGS84_SEMI_MAJOR_AXIS_M,
    HomePosition,
    amsl_to_down,
    down_to_amsl,
    down_to_relative_alt,
    earth_radii_m,
    global_to_ned,
    ne_to_global,
    ned_to_global,
    relative_alt_to_down,
)

ZURICH = HomePosition(47.397742, 8.545594, 488.0)  # PX4 SITL default home


def _ecef(lat_deg: float, lon_deg: float, h_m: float) -> tuple[float, float, float]:
    """Exact WGS-84 geodetic → ECEF, the independent reference for the accuracy tests."""
    la, lo = math.radians(lat_deg), math.radians(lon_deg)
    n = WGS84_SEMI_MAJOR_AXIS_M / math.sqrt(1.0 - WGS84_ECCENTRICITY_SQ * math.sin(la) ** 2)
    return ((n + h_m) * math.cos(la) * math.cos(lo), (n + h_m) * math.cos(la) * math.sin(lo),
            (n * (1.0 - WGS84_ECCENTRICITY_SQ) + h_m) * math.sin(la))


def _tangent_plane_ne(lat_deg: float, lon_deg: float, home: HomePosition) -> tuple[float, float]:
    """Exact local-tangent-plane north/east of a point at the home altitude."""
    x0 = _ecef(home.latitude_deg, home.longitude_deg, home.altitude_amsl_m)
    x = _ecef(lat_deg, lon_deg, home.altitude_amsl_m)
    d = [x[i] - x0[i] for i in range(3)]
    la, lo = math.radians(home.latitude_deg), math.radians(home.longitude_deg)
    north = (-math.sin(la) * math.cos(lo) * d[0] - math.sin(la) * math.sin(lo) * d[1]
             + math.cos(la) * d[2])
    east = -math.sin(lo) * d[0] + math.cos(lo) * d[1]
    return north, east


@pytest.mark.parametrize("home", [ZURICH, HomePosition(0.0, 0.0, 0.0), HomePosition(-70.0, -120.0, 1500.0),
                                  HomePosition(10.0, 179.9999, 5.0)])
@pytest.mark.parametrize("ned", [(0.0, 0.0, 0.0), (4.0, -4.0, -2.0), (-350.0, 1200.0, 30.0),
                                 (9000.0, 9000.0, -100.0)])
def test_round_trip_ned_global_ned(home: HomePosition, ned: tuple[float, float, float]) -> None:
    # GIVEN a local point WHEN it goes to lat/lon/alt and back THEN it is unchanged.
    # Tolerance 1e-6 m: the two mappings are exact inverses; what is left is float64
    # rounding of degrees (1e-14 deg ≈ 1e-9 m) amplified by at most 1e3.
    lat, lon, alt = ned_to_global(*ned, home)
    back = global_to_ned(lat, lon, alt, home)
    for a, b in zip(back, ned):
        assert a == pytest.approx(b, abs=1e-6)


def test_round_trip_through_dege7_is_within_quantisation() -> None:
    # MISSION_ITEM_INT carries degE7; the position after quantising must stay within
    # half a quantum: 0.5e-7 deg · (π/180) · 6.39e6 m ≈ 5.6 mm (north), less east.
    lat, lon, _ = ned_to_global(3.3, -2.7, -2.0, ZURICH)
    lat_q, lon_q = round(lat * 1e7) / 1e7, round(lon * 1e7) / 1e7
    n, e, _ = global_to_ned(lat_q, lon_q, 0.0, ZURICH)
    assert n == pytest.approx(3.3, abs=0.0056)
    assert e == pytest.approx(-2.7, abs=0.0056)


def test_known_degree_lengths() -> None:
    # Textbook WGS-84 values: at the equator 1° of longitude is a·π/180 = 111 319.491 m and
    # the meridian radius is a(1 − e²) = 6 335 439.327 m; at 45° one degree is ≈ 111 132 m
    # of latitude and ≈ 78 847 m of longitude (tables round to the metre; the local radius
    # and the 1° arc mean differ by < 1 m). Tolerances: the rounding of those references.
    equator = HomePosition(0.0, 0.0, 0.0)
    assert global_to_ned(0.0, 1.0, 0.0, equator)[1] == pytest.approx(111319.491, abs=1e-3)
    assert earth_radii_m(0.0)[0] == pytest.approx(6335439.327, abs=1e-3)
    mid = HomePosition(45.0, 0.0, 0.0)
    north, east, _ = global_to_ned(46.0, 1.0, 0.0, mid)
    assert north == pytest.approx(111132.0, abs=1.0)
    assert east == pytest.approx(78847.0, abs=1.0)


@pytest.mark.parametrize("lat0, dist_m, tol_m", [
    # tolerances: the documented table in foldquad_core/geo.py, with ~10 % margin
    (0.0, 1000.0, 1e-5),
    (47.397742, 100.0, 0.0011),
    (47.397742, 1000.0, 0.105),
    (70.0, 100.0, 0.0027),
    (70.0, 1000.0, 0.27),
])
def test_accuracy_against_exact_tangent_plane(lat0: float, dist_m: float, tol_m: float) -> None:
    # GIVEN points at distance d on 16 bearings WHEN mapped to lat/lon with the flat-earth
    # inverse THEN the exact WGS-84 tangent-plane coordinates differ by less than the
    # documented error (which grows as d² · tan φ₀ / 2R).
    home = HomePosition(lat0, 8.5, 488.0)
    worst = 0.0
    for k in range(16):
        az = 2.0 * math.pi * k / 16
        n, e = dist_m * math.cos(az), dist_m * math.sin(az)
        lat, lon = ne_to_global(n, e, home)
        tn, te = _tangent_plane_ne(lat, lon, home)
        worst = max(worst, math.hypot(tn - n, te - e))
    assert worst < tol_m


def test_home_altitude_scales_horizontal_distances() -> None:
    # A 2 000 m high home makes the radius 2 km larger: the same 0.01° of latitude is
    # 2000/6.37e6 = 3.1e-4 relatively longer (≈ 0.35 m over 1.1 km).
    low = HomePosition(47.0, 8.0, 0.0)
    high = HomePosition(47.0, 8.0, 2000.0)
    n_low = global_to_ned(47.01, 8.0, 0.0, low)[0]
    n_high = global_to_ned(47.01, 8.0, 2000.0, high)[0]
    assert n_high / n_low - 1.0 == pytest.approx(2000.0 / earth_radii_m(47.0)[0], rel=1e-6)


def test_altitude_references() -> None:
    # AMSL 490 m with home at 488 m is 2 m above home: down = -2.
    assert amsl_to_down(490.0, ZURICH) == pytest.approx(-2.0)
    assert down_to_amsl(-2.0, ZURICH) == pytest.approx(490.0)
    assert relative_alt_to_down(2.0) == -2.0
    assert down_to_relative_alt(-2.0) == 2.0
    assert global_to_ned(ZURICH.latitude_deg, ZURICH.longitude_deg, 490.0, ZURICH) == (0.0, 0.0, -2.0)


def test_antimeridian_neighbours_are_close() -> None:
    # Home at 179.9999° E; a point at -179.9999° is 0.0002° east, not 360° west.
    home = HomePosition(0.0, 179.9999, 0.0)
    _, east, _ = global_to_ned(0.0, -179.9999, 0.0, home)
    assert east == pytest.approx(math.radians(0.0002) * earth_radii_m(0.0)[1], rel=1e-6)
    assert -180.0 <= ne_to_global(0.0, 50.0, home)[1] < 180.0


@pytest.mark.parametrize("args", [(86.0, 0.0, 0.0), (0.0, 181.0, 0.0), (float("nan"), 0.0, 0.0),
                                  (0.0, 0.0, float("inf"))])
def test_invalid_home_is_rejected(args: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError, match="HomePosition"):
        HomePosition(*args)
