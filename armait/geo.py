"""Geographic instances: WGS84 latitude and longitude in, the planners' local metres, and the plan mapped back.

A data-collection instance may place its depot and devices in degrees (``depot_latlon: [lat, lon]``,
``devices_latlon: [[lat, lon], ...]``) instead of metres. armait projects them with pyproj to an azimuthal
equidistant projection centred on the depot (WGS84 ellipsoid), plans there and maps the plan back
(:class:`LocalFrame`). The env's square holds the depot at its centre: env ``(x, y)`` is the projection's
``(easting, northing)`` plus ``area_m / 2``.

**Accuracy** (docs/limits.md). The projection keeps every distance from the depot exact. Between two other points
its straight line is longer than the geodesic by a factor of about ``1 + (r / R)^2 / 6`` at a distance ``r`` from
the depot (R, the Earth's radius). Within :data:`MAX_RADIUS_M` every leg a UAV flies is within
:data:`MAX_RELATIVE_LENGTH_ERROR` of its geodesic length, and latitude/longitude to metres and back is within 1 cm
(both tested); points farther from the depot are refused.

A metric instance, or a Case 1 (MEC) area, is placed on the map by an anchor (``--anchor-latlon LAT,LON``): the
depot, or the MEC area's centre, at that point (:func:`anchored_frame`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: The keys of a geographic instance, in place of ``depot_xy`` and ``devices_xy``.
GEO_KEYS = ("depot_latlon", "devices_latlon")
METRIC_KEYS = ("depot_xy", "devices_xy")
#: The farthest a device may lie from the depot (metres, geodesic), where the projection keeps its stated accuracy.
MAX_RADIUS_M = 50_000.0
#: The largest relative difference between a leg's length in the plan's frame and its geodesic length, within
#: :data:`MAX_RADIUS_M` of the depot: ``(r / R)^2 / 6`` is 1.03e-5 at 50 km; the bound leaves room for the ellipsoid.
MAX_RELATIVE_LENGTH_ERROR = 2e-5
#: The side of the env's square when a geographic instance gives no ``area_m`` and its devices fit in it: the
#: env's default area, the scale the shipped planners were trained at.
DEFAULT_AREA_M = 1000.0
#: The geographic CRS of every input and output: WGS84 latitude and longitude in degrees.
WGS84 = "EPSG:4326"


def check_latlon(latlon: np.ndarray, name: str) -> None:
    """Refuse latitudes outside [-90, 90] or longitudes outside [-180, 180], naming the first bad entry.

    :param latlon: (..., 2) latitude, longitude in degrees
    :param name: the field, for the message (``instances[0].devices_latlon``)
    :raises ValueError: naming the field, the entry and its value
    """
    flat = np.asarray(latlon, dtype=np.float64).reshape(-1, 2)
    bad = np.flatnonzero((np.abs(flat[:, 0]) > 90.0) | (np.abs(flat[:, 1]) > 180.0))
    if bad.size:
        row = int(bad[0])
        where = name if np.ndim(latlon) == 1 else f"{name}[{row}]"
        lat, lon = (float(v) for v in flat[row])
        hint = " (is it [lon, lat]? give [lat, lon])" if abs(lat) > 90.0 >= abs(lon) else ""
        raise ValueError(
            f"{where} = [{lat:g}, {lon:g}]: latitude must be in [-90, 90] and longitude in [-180, 180]{hint}"
        )


@dataclass(frozen=True)
class LocalFrame:
    """The metric frame a geographic plan is made in: an azimuthal equidistant projection (WGS84) centred on
    ``(lat, lon)``, shifted so that the centre lies at ``origin_xy`` of the env's square.

    :param lat: latitude of the centre, degrees
    :param lon: longitude of the centre, degrees
    :param origin_xy: the env position (metres) of the centre
    """

    lat: float
    lon: float
    origin_xy: tuple[float, float] = (0.0, 0.0)
    _proj: str = field(init=False, repr=False, compare=False)
    _transformer: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from pyproj import CRS, Transformer  # lazy: keeps pyproj out of the CLI's start, which imports this module

        check_latlon(np.array([self.lat, self.lon]), "the frame's centre")
        # The definition as a PROJ string, which every file that records the projection names exactly.
        proj = f"+proj=aeqd +lat_0={self.lat!r} +lon_0={self.lon!r} +datum=WGS84 +units=m +no_defs"
        object.__setattr__(self, "_proj", proj)
        # always_xy: pyproj takes (lon, lat) and gives (easting, northing) whatever the CRS's axis order
        transformer = Transformer.from_crs(WGS84, CRS.from_proj4(proj), always_xy=True)
        object.__setattr__(self, "_transformer", transformer)

    @property
    def proj(self) -> str:
        """The projection as a PROJ string (what the mission files record)."""
        return self._proj

    def to_xy(self, latlon: Any) -> np.ndarray:
        """Env metres of points given in degrees.

        :param latlon: (..., 2) latitude, longitude
        :return: (..., 2) env ``(x, y)``
        """
        latlon = np.asarray(latlon, dtype=np.float64)
        east, north = self._transformer.transform(latlon[..., 1], latlon[..., 0])
        return np.stack([np.asarray(east), np.asarray(north)], axis=-1) + np.asarray(self.origin_xy)

    def to_latlon(self, xy: Any) -> np.ndarray:
        """Degrees of points given in env metres (the inverse of :meth:`to_xy`).

        :param xy: (..., 2) env ``(x, y)``
        :return: (..., 2) latitude, longitude
        """
        local = np.asarray(xy, dtype=np.float64) - np.asarray(self.origin_xy)
        lon, lat = self._transformer.transform(local[..., 0], local[..., 1], direction="INVERSE")
        return np.stack([np.asarray(lat), np.asarray(lon)], axis=-1)

    def north(self, xy: Any) -> np.ndarray:
        """The unit vector of true north at env position ``xy`` (the projection's grid north is true north at the
        centre only; elsewhere meridians converge).

        :param xy: (2,) env position
        """
        lat, lon = self.to_latlon(xy)
        step = 1e-4 if lat < 89.9 else -1e-4  # a step across the pole would point south
        ahead = self.to_xy(np.array([lat + step, lon])) - np.asarray(xy, dtype=np.float64)
        ahead *= math.copysign(1.0, step)
        return ahead / np.linalg.norm(ahead)


@dataclass(frozen=True)
class GeoPlace:
    """Where an instance lies on the map: its frame and the depot's and devices' coordinates in degrees.

    :param frame: the frame it is planned in
    :param depot_latlon: (2,) latitude, longitude of the depot
    :param devices_latlon: (N, 2) latitude, longitude of each device, in the instance's order
    :param given: True when the instance file gave the coordinates (a geographic instance), False when an anchor
        placed a metric instance
    """

    frame: LocalFrame
    depot_latlon: np.ndarray
    devices_latlon: np.ndarray
    given: bool = True


def anchored_frame(anchor: tuple[float, float], origin_xy: Any) -> LocalFrame:
    """The frame that places env position ``origin_xy`` at ``anchor`` (latitude, longitude).

    :param anchor: latitude, longitude in degrees
    :param origin_xy: the env position (metres) that lies at the anchor: the depot, or an MEC area's centre
    """
    lat, lon = anchor
    return LocalFrame(float(lat), float(lon), (float(origin_xy[0]), float(origin_xy[1])))


def check_reach(frame: LocalFrame, xy: np.ndarray, name: str) -> float:
    """Refuse points farther than :data:`MAX_RADIUS_M` from the frame's centre; return the largest distance.

    :param frame: the frame
    :param xy: (N, 2) env positions
    :param name: the field, for the message
    :raises ValueError: naming the field, the first point too far and its distance
    """
    distance = np.hypot(*(np.asarray(xy, dtype=np.float64) - np.asarray(frame.origin_xy)).T)
    far = np.flatnonzero(distance > MAX_RADIUS_M)
    if far.size:
        row = int(far[0])
        raise ValueError(
            f"{name}[{row}] lies {distance[row] / 1000:.1f} km from the depot, beyond the "
            f"{MAX_RADIUS_M / 1000:g} km within which the projection keeps every leg within "
            f"{MAX_RELATIVE_LENGTH_ERROR:.0e} of its geodesic length (docs/limits.md): plan the area in parts"
        )
    return float(distance.max(initial=0.0))


def anchored_place(anchor: tuple[float, float], depot_xy: Any, devices_xy: Any, name: str) -> GeoPlace:
    """A metric instance placed on the map with its depot at ``anchor``.

    :param anchor: latitude, longitude of the depot
    :param depot_xy: (2,) the depot in metres
    :param devices_xy: (N, 2) the devices in metres
    :param name: how errors name the devices (``instances[0].devices_xy``)
    :raises ValueError: when a device lies beyond :data:`MAX_RADIUS_M` of the depot
    """
    frame = anchored_frame(anchor, depot_xy)
    check_reach(frame, devices_xy, name)
    return GeoPlace(frame, frame.to_latlon(np.asarray(depot_xy)), frame.to_latlon(np.asarray(devices_xy)), False)


def geographic_item(item: dict[str, Any], where: str, max_devices: int) -> tuple[dict[str, Any], GeoPlace]:
    """A geographic instance object as the metric one armait plans, and where it lies.

    :param item: the instance as read from JSON, with ``depot_latlon`` and ``devices_latlon``
    :param where: how errors name the instance (``instances[3]``)
    :param max_devices: the most devices an instance may hold
    :return: the object with ``depot_xy``, ``devices_xy`` and ``area_m`` in place of the coordinates (every other key
        as given), and its place
    :raises ValueError: naming the field: a key of both kinds, a missing key, a coordinate out of range, a device
        beyond :data:`MAX_RADIUS_M`, an ``area_m`` too small to hold the devices around the depot
    """
    from armait_envs.params import real_array  # lazy: keeps gymnasium (imported by envs) out of the CLI's start

    mixed = sorted(key for key in METRIC_KEYS if key in item)
    if mixed:
        raise ValueError(
            f"{where} mixes metric {mixed} with geographic {[key for key in GEO_KEYS if key in item]} coordinates: "
            "give depot_xy and devices_xy (metres) or depot_latlon and devices_latlon (degrees)"
        )
    missing = [key for key in (*GEO_KEYS, "data_mb") if key not in item]
    if missing:
        raise ValueError(f"{where}: a geographic instance needs {list(GEO_KEYS)} and data_mb; missing {missing}")
    depot = real_array(item["depot_latlon"], f"{where}.depot_latlon")
    devices = real_array(item["devices_latlon"], f"{where}.devices_latlon")
    data = real_array(item["data_mb"], f"{where}.data_mb")
    if depot.shape != (2,):
        raise ValueError(f"{where}.depot_latlon must be [lat, lon], got shape {depot.shape}")
    shaped = devices.ndim == 2 and devices.shape[1:] == (2,) and data.shape == (devices.shape[0],)
    if not shaped or not 1 <= devices.shape[0] <= max_devices:
        raise ValueError(
            f"{where}: devices_latlon must have shape (N, 2) ([lat, lon] per device) and data_mb shape (N,) with "
            f"1 <= N <= {max_devices}, got {devices.shape} and {data.shape}"
        )
    check_latlon(depot, f"{where}.depot_latlon")
    check_latlon(devices, f"{where}.devices_latlon")
    centred = LocalFrame(float(depot[0]), float(depot[1]))
    local = centred.to_xy(devices)
    check_reach(centred, local, f"{where}.devices_latlon")
    # The square the env plans in holds every device with the depot at its centre (1 m to spare for rounding).
    reach = float(np.abs(local).max(initial=0.0))
    needed = 2.0 * math.ceil(reach + 1.0)
    area = item.get("area_m")
    if area is None:
        area = max(DEFAULT_AREA_M, needed)
    # A value that is no positive number is left for the instance reader to refuse by name, as in a metric instance.
    positive = isinstance(area, (int, float)) and not isinstance(area, bool) and math.isfinite(area) and area > 0
    if positive and area < needed:
        raise ValueError(
            f"{where}.area_m = {area!r} m cannot hold the devices: with the depot at the square's centre it must be "
            f"at least {needed:g} m (a device lies {reach:.0f} m east or north of it); leave area_m out to derive it"
        )
    half = float(area) / 2.0 if positive else 0.0
    frame = LocalFrame(float(depot[0]), float(depot[1]), (half, half))
    metric = {key: value for key, value in item.items() if key not in GEO_KEYS}
    metric.update(depot_xy=[half, half], devices_xy=(local + half).tolist(), area_m=area)
    return metric, GeoPlace(frame, depot, devices, True)


def parse_latlon(text: str, option: str) -> tuple[float, float]:
    """``"48.85,2.35"`` as (latitude, longitude).

    :param text: the option's value
    :param option: the option, for the message
    :raises ValueError: naming the option and the value
    """
    parts = [part.strip() for part in str(text).split(",")]
    try:
        lat, lon = (float(part) for part in parts)
    except ValueError:
        raise ValueError(f"{option} must be LAT,LON in degrees (e.g. 48.8584,2.2945), got {text!r}") from None
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise ValueError(f"{option} must be finite degrees, got {text!r}")
    check_latlon(np.array([lat, lon]), option)
    return lat, lon


def instance_kind(item: Any) -> str | None:
    """``"geographic"`` or ``"metric"`` for an instance object by its coordinate keys (None: neither)."""
    if not isinstance(item, dict):
        return None
    if any(key in item for key in GEO_KEYS):
        return "geographic"
    return "metric" if any(key in item for key in METRIC_KEYS) else None
