"""Local NED <-> WGS-84 conversion, through pymap3d (a maintained geodesy library).

The local frame is a tangent plane at ``GeoOrigin``; pymap3d's ``ned2geodetic`` and
``geodetic2ned`` are exact on the WGS-84 ellipsoid (no flat-earth approximation), so a round trip
is accurate to well below a millimetre over any mission area. Altitudes are AMSL in metres
(the ellipsoid height is used as AMSL: the geoid offset is constant over a mission area and
cancels in every relative quantity this project uses).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """WGS-84 origin of the local NED frame: lat/lon in degrees, altitude AMSL in metres."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lat_deg) and -90.0 <= self.lat_deg <= 90.0):
            raise ValueError(f"latitude must be within [-90, 90] degrees, got {self.lat_deg}")
        if not (np.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"longitude must be within [-180, 180] degrees, got {self.lon_deg}")
        if not np.isfinite(self.alt_amsl_m):
            raise ValueError(f"altitude must be finite, got {self.alt_amsl_m}")


#: PX4 SITL's default home (Zurich, PX4_HOME_LAT/LON/ALT).
PX4_SITL_HOME = GeoOrigin(lat_deg=47.397742, lon_deg=8.545594, alt_amsl_m=488.0)


def ned_to_geodetic(origin: GeoOrigin, ned_m: ArrayLike) -> FloatArray:
    """Convert local NED positions (..., 3) in metres to (..., 3) lat_deg, lon_deg, alt_amsl_m."""
    p = np.asarray(ned_m, dtype=np.float64)
    lat, lon, alt = pymap3d.ned2geodetic(
        p[..., 0], p[..., 1], p[..., 2], origin.lat_deg, origin.lon_deg, origin.alt_amsl_m
    )
    return np.stack([np.asarray(lat), np.asarray(lon), np.asarray(alt)], axis=-1)


def geodetic_to_ned(origin: GeoOrigin, lla: ArrayLike) -> FloatArray:
    """Convert (..., 3) lat_deg, lon_deg, alt_amsl_m to local NED positions in metres."""
    q = np.asarray(lla, dtype=np.float64)
    n, e, d = pymap3d.geodetic2ned(
        q[..., 0], q[..., 1], q[..., 2], origin.lat_deg, origin.lon_deg, origin.alt_amsl_m
    )
    return np.stack([np.asarray(n), np.asarray(e), np.asarray(d)], axis=-1)
