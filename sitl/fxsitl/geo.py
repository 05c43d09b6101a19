"""WGS84 around the local NED origin: the ``--home`` option and a flat-earth projection.

Pure (no pymavlink), so the command line can check ``--home`` before anything is imported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: PX4 SITL's default home (PX4_HOME_LAT/LON/ALT in PX4-Autopilot's SITL startup scripts),
#: degrees, degrees, metres AMSL.
DEFAULT_HOME = (47.397742, 8.545594, 488.0)
EARTH_RADIUS = 6_378_137.0  # m, WGS84 equatorial radius (flat-earth projection)


def parse_home(text: str) -> tuple[float, float, float]:
    """``LAT,LON,ALT`` (degrees, degrees, metres AMSL) -> tuple; ValueError if unusable."""
    parts = text.split(",")
    if len(parts) != 3:
        raise ValueError(f"bad home {text!r}: use LAT,LON,ALT (deg, deg, m AMSL)")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError as e:
        raise ValueError(f"bad home {text!r}: {e}") from None
    if not all(math.isfinite(v) for v in (lat, lon, alt)):
        raise ValueError("home coordinates must be finite")
    if not -89.0 <= lat <= 89.0:
        raise ValueError(f"home latitude {lat} outside -89..89 degrees")
    if not -180.0 <= lon <= 180.0:
        raise ValueError(f"home longitude {lon} outside -180..180 degrees")
    if not -1000.0 <= alt <= 10000.0:
        raise ValueError(f"home altitude {alt} m outside -1000..10000 m AMSL")
    return lat, lon, alt


@dataclass(frozen=True)
class Geo:
    """A WGS84 position: latitude and longitude (deg), altitude (m AMSL)."""

    lat: float
    lon: float
    alt: float

    @property
    def lat_e7(self) -> int:
        return int(round(self.lat * 1e7))

    @property
    def lon_e7(self) -> int:
        return int(round(self.lon * 1e7))

    @property
    def alt_mm(self) -> int:
        return int(round(self.alt * 1000.0))


def ned_to_geo(origin: tuple[float, float, float], n: float, e: float, d: float) -> Geo:
    """Local NED (m) around ``origin`` (lat, lon, alt of the local origin) -> WGS84.

    A flat-earth projection, fine for the few hundred metres a SITL flight covers."""
    lat0, lon0, alt0 = origin
    lat = lat0 + math.degrees(n / EARTH_RADIUS)
    lon = lon0 + math.degrees(e / (EARTH_RADIUS * math.cos(math.radians(lat0))))
    lon = (lon + 180.0) % 360.0 - 180.0
    return Geo(lat, lon, alt0 - d)
