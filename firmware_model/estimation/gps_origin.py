"""The EKF's local-frame origin on the earth: set at the first GPS fix that passes the checks.

PX4's EKF2 does not know where its local NED frame is until a GNSS fix has passed its
quality checks (``EKF2_GPS_CHECK``: fix type, satellites ``EKF2_REQ_NSATS``, accuracies
``EKF2_REQ_EPH`` / ``EKF2_REQ_EPV`` …) continuously for ``EKF2_REQ_GPS_H``; it then sets
the origin (``GPS_GLOBAL_ORIGIN``) at that fix, less the position it has already
estimated, so the local position does not jump (``Ekf::collect_gps``:
``_pos_ref.initReference`` on the fix reprojected by −pos, origin altitude
= GPS altitude + local down). Every geodetic conversion after that — GPS → NED, the
global position the ground station sees, a mission's global waypoints → local — is about
that origin. A receiver's slowly wandering error is then in the origin too: what remains
in the local frame is the error's change since the origin was set, not its value.

With motion capture the local frame is the capture volume's, whose place on the earth is
configured (the home position): the origin is given and no check runs.

:class:`GpsOrigin` is a plain object with no I/O. :func:`gps_check_failure` is the
checks as a pure function of one fix and the parameters.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from foldquad_core.geo import HomePosition, global_to_ned, ne_to_global, ned_to_global
from foldquad_core.messages import GPS_FIX_3D, GpsFix
from firmware_model.estimation.params import EkfParams

#: HIL_GPS satellites_visible when unknown.
SATELLITES_UNKNOWN = 255


def gps_check_failure(fix: GpsFix, params: EkfParams) -> str:
    """The first of EKF2's GPS checks that ``fix`` fails ("" when it passes them all).

    Fix type 3D or better; satellites ≥ ``EKF2_REQ_NSATS`` (255 = unknown fails);
    the receiver's eph ≤ ``EKF2_REQ_EPH`` and epv ≤ ``EKF2_REQ_EPV`` (unknown fails).
    Not modelled: PDOP (HIL_GPS carries none), speed accuracy, the drift rates while at rest.
    """
    if fix.fix_type < GPS_FIX_3D:
        return f"no 3D fix (fix type {fix.fix_type})"
    n = int(fix.satellites_visible)
    if n == SATELLITES_UNKNOWN or n < params.gps_req_nsats:
        shown = "unknown" if n == SATELLITES_UNKNOWN else str(n)
        return f"{shown} satellites < EKF2_REQ_NSATS {params.gps_req_nsats}"
    eph, epv = fix.eph_m, fix.epv_m
    if eph is None or not math.isfinite(eph) or eph > params.gps_req_eph_m:
        return f"eph {'unknown' if eph is None else f'{eph:.2f} m'} > EKF2_REQ_EPH {params.gps_req_eph_m:g} m"
    if epv is None or not math.isfinite(epv) or epv > params.gps_req_epv_m:
        return f"epv {'unknown' if epv is None else f'{epv:.2f} m'} > EKF2_REQ_EPV {params.gps_req_epv_m:g} m"
    return ""


class GpsOrigin:
    """Where the local NED frame's (0, 0, 0) is (WGS-84), and the GPS checks that set it.

    Parameters
    ----------
    params : callable
        Returns the EKF's current :class:`EkfParams` (a PARAM_SET replaces them; the
        checks read them at each fix).
    origin : HomePosition, optional
        A given origin (motion capture: the configured home). None: set by :meth:`offer`.
    """

    def __init__(self, params: Callable[[], EkfParams], origin: HomePosition | None = None) -> None:
        self._params = params
        #: The origin, or None until a fix has passed the checks for EKF2_REQ_GPS_H.
        self.origin: HomePosition | None = origin
        #: Time of validity of the fix that set it, µs (None: given, or not set).
        self.set_at_us: int | None = None
        #: Time of validity of the first fix of the current run of passing fixes, µs.
        self.passing_since_us: int | None = None
        #: Why the last fix failed the checks ("" if it passed).
        self.last_failure = ""
        self.fixes_checked = 0
        self.fixes_failed = 0

    @property
    def is_set(self) -> bool:
        return self.origin is not None

    def offer(self, fix: GpsFix, local_position_ned_m) -> bool:
        """Check one fix; set the origin when the checks have passed for ``EKF2_REQ_GPS_H``.

        ``local_position_ned_m`` is the EKF's present estimate of the GC (before GPS: its
        prior or dead reckoning): the origin is placed so that this fix is there, as EKF2
        does. Returns whether the origin is set (after this fix).
        """
        if self.origin is not None:
            return True
        p = self._params()
        t = int(fix.time_us)
        self.fixes_checked += 1
        why = gps_check_failure(fix, p)
        if why:
            self.fixes_failed += 1
            self.last_failure = why
            self.passing_since_us = None
            return False
        self.last_failure = ""
        if self.passing_since_us is None:
            self.passing_since_us = t
        if t - self.passing_since_us < int(round(p.gps_req_health_s * 1e6)):
            return False
        pos = np.asarray(local_position_ned_m, dtype=float)
        if not np.all(np.isfinite(pos)):
            return False
        at_fix = HomePosition(float(fix.lat_deg), float(fix.lon_deg), float(fix.alt_m))
        lat, lon = ne_to_global(-float(pos[0]), -float(pos[1]), at_fix)
        self.origin = HomePosition(lat, lon, float(fix.alt_m) + float(pos[2]))
        self.set_at_us = t
        return True

    def refusal(self) -> str:
        """Why the origin is not set, for a pre-arm refusal ("" when set)."""
        if self.origin is not None:
            return ""
        if self.fixes_checked == 0:
            return "EKF origin not set: no GPS fix yet"
        if self.last_failure:
            return f"EKF origin not set: GPS check failed: {self.last_failure}"
        return (f"EKF origin not set: GPS checks passing, waiting for EKF2_REQ_GPS_H "
                f"{self._params().gps_req_health_s:g} s")

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """Global (AMSL) → local NED about the origin, m (the origin must be set)."""
        assert self.origin is not None
        return global_to_ned(lat_deg, lon_deg, alt_m, self.origin)

    def to_global(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """Local NED about the origin → (lat deg, lon deg, alt AMSL m) (the origin must be set)."""
        assert self.origin is not None
        return ned_to_global(north_m, east_m, down_m, self.origin)


__all__ = ["GpsOrigin", "SATELLITES_UNKNOWN", "gps_check_failure"]
