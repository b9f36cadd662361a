"""Flat-earth mapping between local NED (m) and global WGS-84 positions about a home.

Mission items arrive in global frames (latitude/longitude in degrees, altitude in
metres AMSL or relative to home) while the controller flies in a local NED frame whose
origin is the home position. This module is the only place that converts between the
two; it is pure (no state, no I/O).

Projection
----------
Equirectangular ("flat earth") mapping with the WGS-84 radii of curvature evaluated
at the home latitude φ₀:

* meridian radius       M(φ₀) = a (1 − e²) / (1 − e² sin² φ₀)^{3/2}
* prime-vertical radius N(φ₀) = a / (1 − e² sin² φ₀)^{1/2}

both raised by the home altitude h₀ (a 500 m high home would otherwise make every
horizontal distance 8e-5 too short):

    north = (φ − φ₀) · (M(φ₀) + h₀)
    east  = (λ − λ₀) · (N(φ₀) + h₀) · cos φ₀
    down  = −(h − h₀)                     (h: altitude AMSL, h₀: home altitude AMSL)

The two directions are exact inverses of each other (a round trip loses only
floating-point rounding, ~1e-9 m). "down" is the altitude difference, not the
tangent-plane coordinate: an altitude above home stays an altitude above home however
far away the point is, which is what a ground station means by "relative altitude".

Accuracy (horizontal, against the exact WGS-84 local tangent plane at the home
altitude; checked by ``tests/test_geo.py``): the error grows with the square of the
distance d from home, about d² · tan φ₀ / (2 R) (the meridians converge, which the
equirectangular map ignores). Measured worst case over 16 bearings:

=========  =========  ========  =========
φ₀         d = 100 m  d = 1 km  d = 10 km
=========  =========  ========  =========
0°         < 1e-8 m   6e-6 m    6e-3 m
47.4°      1.0 mm     0.10 m    9.5 m
70°        2.4 mm     0.24 m    24 m
=========  =========  ========  =========

foldquad missions span a few tens of metres (the paper's square is 4 m), where the
mapping is far more accurate than any GPS; a mission wider than a few kilometres
would need a proper projection (PX4 uses an azimuthal-equidistant one).
Near the poles (|φ₀| > 85°) cos φ₀ → 0 and the mapping degenerates; such homes are
rejected.

Altitude references
-------------------
* AMSL (MAV_FRAME_GLOBAL): ``down = home.altitude_amsl_m − alt``.
* Relative to home (MAV_FRAME_GLOBAL_RELATIVE_ALT): ``down = −alt``.
* Local NED (MAV_FRAME_LOCAL_NED): coordinates are already NED metres about home.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: WGS-84 semi-major axis, m.
WGS84_SEMI_MAJOR_AXIS_M = 6378137.0
#: WGS-84 flattening (dimensionless).
WGS84_FLATTENING = 1.0 / 298.257223563
#: WGS-84 first eccentricity squared (dimensionless).
WGS84_ECCENTRICITY_SQ = WGS84_FLATTENING * (2.0 - WGS84_FLATTENING)
#: Largest |home latitude| accepted, deg (cos φ₀ must stay well away from 0).
MAX_HOME_LATITUDE_DEG = 85.0


@dataclass(frozen=True)
class HomePosition:
    """Origin of the local NED frame.

    Attributes
    ----------
    latitude_deg : float
        WGS-84 latitude, deg, in [−85, 85].
    longitude_deg : float
        WGS-84 longitude, deg, in [−180, 180].
    altitude_amsl_m : float
        Altitude above mean sea level, m.
    """

    latitude_deg: float
    longitude_deg: float
    altitude_amsl_m: float

    def __post_init__(self) -> None:
        for name in ("latitude_deg", "longitude_deg", "altitude_amsl_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"HomePosition.{name} must be a finite number (got {v!r})")
        if abs(self.latitude_deg) > MAX_HOME_LATITUDE_DEG:
            raise ValueError(
                f"HomePosition.latitude_deg must be within ±{MAX_HOME_LATITUDE_DEG} deg "
                f"(flat-earth mapping degenerates near the poles; got {self.latitude_deg!r})")
        if abs(self.longitude_deg) > 180.0:
            raise ValueError(f"HomePosition.longitude_deg must be within ±180 deg (got {self.longitude_deg!r})")


def earth_radii_m(latitude_deg: float) -> tuple[float, float]:
    """WGS-84 radii of curvature at a latitude.

    Parameters
    ----------
    latitude_deg : float
        Geodetic latitude, deg.

    Returns
    -------
    meridian_m, prime_vertical_m : float
        Meridian radius M and prime-vertical radius N, m.
    """
    s = math.sin(math.radians(latitude_deg))
    w2 = 1.0 - WGS84_ECCENTRICITY_SQ * s * s
    prime_vertical_m = WGS84_SEMI_MAJOR_AXIS_M / math.sqrt(w2)
    meridian_m = WGS84_SEMI_MAJOR_AXIS_M * (1.0 - WGS84_ECCENTRICITY_SQ) / (w2 * math.sqrt(w2))
    return meridian_m, prime_vertical_m


def _radii_at_home_m(home: HomePosition) -> tuple[float, float]:
    """Radii of curvature at the home latitude, raised to the home altitude (ellipsoid
    height taken as AMSL: the geoid separation, < 110 m, changes the scale by < 2e-5)."""
    meridian_m, prime_vertical_m = earth_radii_m(home.latitude_deg)
    return meridian_m + home.altitude_amsl_m, prime_vertical_m + home.altitude_amsl_m


def wrap_longitude_deg(longitude_deg: float) -> float:
    """Wrap a longitude (or longitude difference) into [−180, 180), deg."""
    return (longitude_deg + 180.0) % 360.0 - 180.0


def global_to_ned(latitude_deg: float, longitude_deg: float, altitude_amsl_m: float,
                  home: HomePosition) -> tuple[float, float, float]:
    """Global position (AMSL altitude) → local NED about ``home``.

    Parameters
    ----------
    latitude_deg, longitude_deg : float
        WGS-84 position, deg.
    altitude_amsl_m : float
        Altitude above mean sea level, m.
    home : HomePosition
        NED origin.

    Returns
    -------
    north_m, east_m, down_m : float
        Local NED position, m.
    """
    north_m, east_m = global_to_ne(latitude_deg, longitude_deg, home)
    return north_m, east_m, amsl_to_down(altitude_amsl_m, home)


def global_to_ne(latitude_deg: float, longitude_deg: float, home: HomePosition) -> tuple[float, float]:
    """Horizontal part of :func:`global_to_ned`: (lat, lon) deg → (north, east) m."""
    meridian_m, prime_vertical_m = _radii_at_home_m(home)
    dlat_rad = math.radians(latitude_deg - home.latitude_deg)
    # wrap so that a home near the antimeridian maps neighbours to small offsets
    dlon_rad = math.radians(wrap_longitude_deg(longitude_deg - home.longitude_deg))
    north_m = dlat_rad * meridian_m
    east_m = dlon_rad * prime_vertical_m * math.cos(math.radians(home.latitude_deg))
    return north_m, east_m


def ne_to_global(north_m: float, east_m: float, home: HomePosition) -> tuple[float, float]:
    """Inverse of :func:`global_to_ne`: (north, east) m → (lat, lon) deg."""
    meridian_m, prime_vertical_m = _radii_at_home_m(home)
    latitude_deg = home.latitude_deg + math.degrees(north_m / meridian_m)
    longitude_deg = wrap_longitude_deg(
        home.longitude_deg
        + math.degrees(east_m / (prime_vertical_m * math.cos(math.radians(home.latitude_deg)))))
    return latitude_deg, longitude_deg


def ned_to_global(north_m: float, east_m: float, down_m: float,
                  home: HomePosition) -> tuple[float, float, float]:
    """Local NED about ``home`` → global position (AMSL altitude).

    Parameters
    ----------
    north_m, east_m, down_m : float
        Local NED position, m.
    home : HomePosition
        NED origin.

    Returns
    -------
    latitude_deg, longitude_deg, altitude_amsl_m : float
        WGS-84 position (deg) and altitude AMSL (m).
    """
    latitude_deg, longitude_deg = ne_to_global(north_m, east_m, home)
    return latitude_deg, longitude_deg, down_to_amsl(down_m, home)


def amsl_to_down(altitude_amsl_m: float, home: HomePosition) -> float:
    """Altitude AMSL (m) → NED down coordinate about home (m)."""
    return home.altitude_amsl_m - altitude_amsl_m


def down_to_amsl(down_m: float, home: HomePosition) -> float:
    """NED down coordinate about home (m) → altitude AMSL (m)."""
    return home.altitude_amsl_m - down_m


def relative_alt_to_down(relative_altitude_m: float) -> float:
    """Altitude above home (m, up) → NED down coordinate (m)."""
    return -relative_altitude_m


def down_to_relative_alt(down_m: float) -> float:
    """NED down coordinate (m) → altitude above home (m, up)."""
    return -down_m
