"""Mission files a ground station loads: a plan on the map, ready to fly.

Per planner, into ``DIR/<planner>/`` (``DIR/instance<k>/<planner>/`` when a command plans several instances,
``DIR/seed<s>/<planner>/`` for several MEC seeds):

- data collection (:func:`write_route_missions`), per UAV that flies: ``uav<k>.plan`` (QGroundControl's JSON plan)
  and ``uav<k>.waypoints`` (QGC WPL 110 text, written by pymavlink's :mod:`~pymavlink.mavwp`, which ArduPilot's
  Mission Planner and MAVProxy read): take-off to the env's flight height, the env's cruise speed, one waypoint per
  device holding for the hover time of the env's charging and upload model, return to launch. One
  ``plan.geojson`` (the ``geojson`` package) holds the whole plan: the routes as LineStrings, the depot and devices
  as Points with their data, hover time and hover energy.
- MEC (:func:`write_track_missions`): ``track.geojson``, each UAV's per-slot positions as a timed LineString
  (``times_s``), and ``uav<k>.waypoints``, those positions as waypoints at the env's altitude.

Every file names the planner, the SHA-256 of the checkpoint behind it (``null`` for a classical planner) and the
energy figures: a ``.plan``'s and a GeoJSON file's ``armait`` member, a waypoint file's comment lines (``#``, which
mavwp writes and skips; a reader that refuses them, QGroundControl's text import, takes the ``.plan``). Coordinates
are WGS84 degrees; altitudes are metres above the take-off point.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import geojson
import numpy as np

from armait.geo import (
    MAX_RADIUS_M,
    MAX_RELATIVE_LENGTH_ERROR,
    GeoPlace,
    LocalFrame,
    anchored_frame,
    anchored_place,
    parse_latlon,
)
from armait.outputs import (
    atomic_write_bytes,
    check_output_folder,
    current_umask,
    refuse_foreign,
    replace_folder,
    write_json,
    write_manifest,
)

#: Decimal places of GeoJSON coordinates: 1e-8 degrees is about 1 mm (the geojson package rounds to 6, 11 cm).
COORDINATE_PRECISION = 8
#: QGroundControl's altitude mode "relative to the launch point" (``AltitudeMode`` / ``globalPlanAltitudeMode``).
QGC_ALTITUDE_RELATIVE = 1
#: The manifest's name of what ``armait solve --missions`` wrote.
MISSIONS_COMMAND = "solve --missions"


def sha256_file(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def checkpoint_record(path: str | Path) -> dict[str, Any]:
    """What the mission files say of a checkpoint file a loader did not record (a model trained by ``armait run``):
    its name and SHA-256.

    :param path: the file
    """
    return {"file": Path(path).name, "sha256": sha256_file(Path(path))}


def checkpoint_text(record: dict[str, Any] | None) -> str:
    """The checkpoint in one line: ``dc50.pt sha256 8117...`` or ``none (a classical planner)``."""
    if record is None:
        return "none (a classical planner)"
    text = f"{record['file']} sha256 {record['sha256']}"
    if record.get("sector_checkpoint"):
        text += f", sectors {checkpoint_text(record['sector_checkpoint'])}"
    return text


def subfolder(root: Path, index: int, count: int, prefix: str, planner: str) -> Path:
    """``root/<planner>`` when a command planned one instance, else ``root/<prefix><index>/<planner>``."""
    return root / planner if count == 1 else root / f"{prefix}{index}" / planner


# -- data collection -----------------------------------------------------------------------------------------------


def uav_figures(env: Any, instance: dict[str, np.ndarray], routes: list[list[int]]) -> list[dict[str, Any]]:
    """Each UAV's share of a plan under the env's model: its route length (horizontal), flight and hover energy and
    time. A UAV that flies climbs to and descends from the flight height once; one that stays on the depot costs
    nothing. The shares sum to the env's episode energy.

    :param env: the data-collection env (its ``model``: speed, powers, height)
    :param instance: ``depot_xy``, ``devices_xy`` (metres), ``data_mb``
    :param routes: per UAV, the device indices it visits in order (as flown: the episode's ``info["routes"]``)
    """
    model = env.unwrapped.model
    depot, xy, data = instance["depot_xy"], instance["devices_xy"], instance["data_mb"]
    figures = []
    for k, route in enumerate(routes):
        stops = np.vstack([depot, xy[route], depot]) if route else np.zeros((0, 2))
        length = float(np.hypot(*np.diff(stops, axis=0).T).sum()) if route else 0.0
        vertical = 2.0 * model.height_m if route else 0.0
        hover_s = model.collection_time_s(data[route]) + model.charging_time_s(data[route])
        flight_j = float(model.flight_j(length + vertical))
        hover_j = float(np.sum(model.hover_j(data[route])))
        figures.append(
            {
                "uav": k,
                "devices": [int(device) for device in route],
                "length_m": length,
                "flight_energy_j": flight_j,
                "hover_energy_j": hover_j,
                "energy_j": flight_j + hover_j,
                "energy_wh": (flight_j + hover_j) / 3600.0,
                "duration_s": (length + vertical) / model.speed_mps + float(np.sum(hover_s)),
            }
        )
    return figures


def save_geojson(path: Path, collection: Any) -> None:
    """Write a GeoJSON object with the geojson package's encoder (no NaN: RFC 7946 JSON), atomically."""
    atomic_write_bytes(path, (geojson.dumps(collection, indent=1) + "\n").encode())


def mission_item(command: int, frame: int, params: list[float | None]) -> dict[str, Any]:
    """One mission item, as a ``.plan`` and a waypoint file both need it (``None``: a parameter left unset)."""
    return {"command": int(command), "frame": int(frame), "params": list(params)}


def route_items(
    depot_latlon: np.ndarray, stops: list[tuple[float, float, float]], height_m: float, speed_mps: float
) -> list[dict[str, Any]]:
    """Take-off over the depot, the cruise speed, one waypoint per stop (latitude, longitude, hold seconds), return
    to launch, at ``height_m`` above the take-off point."""
    from pymavlink import mavutil  # lazy: keeps pymavlink out of the CLI's start

    mav = mavutil.mavlink
    lat, lon = (float(v) for v in depot_latlon)
    items = [
        mission_item(mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, [0, 0, 0, None, lat, lon, height_m]),
        # param1 1: ground speed, the env's v; param3 -1: throttle unchanged
        mission_item(mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_FRAME_MISSION, [1, speed_mps, -1, 0, 0, 0, 0]),
    ]
    for stop_lat, stop_lon, hold_s in stops:
        items.append(
            mission_item(
                mav.MAV_CMD_NAV_WAYPOINT,
                mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                [hold_s, 0, 0, None, stop_lat, stop_lon, height_m],
            )
        )
    items.append(mission_item(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_FRAME_MISSION, [0, 0, 0, 0, 0, 0, 0]))
    return items


def qgc_plan(items: list[dict[str, Any]], home_latlon: np.ndarray, speed_mps: float, meta: dict[str, Any]) -> dict:
    """A QGroundControl plan (``fileType`` Plan, version 1; mission version 2) of ``items``, with armait's record
    under the key ``armait`` (QGroundControl reads the keys it knows).

    :param items: from :func:`route_items`
    :param home_latlon: the planned home position (the depot, or a UAV's take-off point)
    :param speed_mps: cruise and hover speed
    :param meta: what the file says of its plan
    """
    from pymavlink import mavutil  # lazy: keeps pymavlink out of the CLI's start

    mav = mavutil.mavlink
    simple = []
    for jump, item in enumerate(items, start=1):
        entry: dict[str, Any] = {
            "autoContinue": True,
            "command": item["command"],
            "doJumpId": jump,
            "frame": item["frame"],
            "params": item["params"],  # None is QGroundControl's own JSON for an unset (NaN) parameter
            "type": "SimpleItem",
        }
        if item["frame"] == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT:
            entry.update(AMSLAltAboveTerrain=None, Altitude=item["params"][6], AltitudeMode=QGC_ALTITUDE_RELATIVE)
        simple.append(entry)
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "mission": {
            "version": 2,
            "firmwareType": mav.MAV_AUTOPILOT_GENERIC,
            "vehicleType": mav.MAV_TYPE_QUADROTOR,
            "cruiseSpeed": speed_mps,
            "hoverSpeed": speed_mps,
            "globalPlanAltitudeMode": QGC_ALTITUDE_RELATIVE,
            "plannedHomePosition": [float(home_latlon[0]), float(home_latlon[1]), 0],
            "items": simple,
        },
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "armait": meta,
    }


def save_waypoints(
    path: Path, items: list[dict[str, Any]], home_latlon: np.ndarray, comments: dict[int, str] | None = None
) -> None:
    """Write ``items`` as a QGC WPL 110 file with pymavlink's :class:`~pymavlink.mavwp.MAVWPLoader`: item 0 is the
    home position (ArduPilot's convention), then the mission. Unset parameters are written as 0.

    :param comments: per mission index (0: the home line), a one-line comment written before that item
    """
    from pymavlink import mavutil, mavwp  # lazy: keeps pymavlink out of the CLI's start

    mav = mavutil.mavlink
    loader = mavwp.MAVWPLoader()
    home = mission_item(mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_FRAME_GLOBAL, [0, 0, 0, 0, *home_latlon, 0])
    for seq, item in enumerate([home, *items]):
        values = [0.0 if value is None else float(value) for value in item["params"]]
        args = [0, 0, seq, item["frame"], item["command"], int(seq == 0), 1, *values]
        if mavutil.mavlink20():  # MAVLink 2's message takes the mission type too
            args.append(mav.MAV_MISSION_TYPE_MISSION)
        text = (comments or {}).get(seq, "")
        loader.add(mav.MAVLink_mission_item_message(*args), comment=" ".join(text.split()))
    loader.save(str(path))


def route_meta(
    planner: str,
    checkpoint: dict[str, Any] | None,
    frame: LocalFrame,
    plan: dict[str, Any],
    env: Any,
) -> dict[str, Any]:
    """The record every file of a plan carries: planner, checkpoint, frame, the plan's energy figures, the env's
    flight height and speed."""
    model = env.unwrapped.model
    return {
        "planner": planner,
        "checkpoint": checkpoint,
        "projection": frame.proj,
        "frame": {"centre_latlon": [frame.lat, frame.lon], "centre_xy": list(frame.origin_xy)},
        "plan": plan,
        "height_m": float(model.height_m),
        "speed_mps": float(model.speed_mps),
    }


def write_route_missions(
    folder: Path,
    place: GeoPlace,
    env: Any,
    instance: dict[str, np.ndarray],
    info: dict[str, Any],
    planner: str,
    checkpoint: dict[str, Any] | None,
) -> list[Path]:
    """Write one data-collection plan's mission files into ``folder``; return their paths.

    :param place: where the instance lies (its devices' coordinates in the instance's order)
    :param env: the env that flew the plan
    :param instance: the instance in metres
    :param info: the episode's final ``info`` (its ``routes``, energies, uncollected devices)
    :param planner: the planner's name
    :param checkpoint: its checkpoint (:func:`planner_checkpoints`; ``None``: a classical planner)
    """
    model = env.unwrapped.model
    routes = [[int(device) for device in route] for route in info["routes"]]
    figures = uav_figures(env, instance, routes)
    data = instance["data_mb"]
    hover_s = model.collection_time_s(data) + model.charging_time_s(data)
    hover_j = model.hover_j(data)
    plan = {
        "energy_wh": float(info["energy_wh"]),
        "flight_energy_wh": float(info["energy_flight_j"]) / 3600.0,
        "hover_energy_wh": float(info["energy_hover_j"]) / 3600.0,
        "uncollected": int(info["uncollected"]),
        "n_uavs": len(routes),
    }
    meta = route_meta(planner, checkpoint, place.frame, plan, env)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for share in figures:
        k, route = share["uav"], share["devices"]
        if not route:
            continue  # a UAV that stays on the depot gets no mission: flying one would cost what the plan does not
        stops = [(*place.devices_latlon[device], float(hover_s[device])) for device in route]
        items = route_items(place.depot_latlon, stops, model.height_m, model.speed_mps)
        path = folder / f"uav{k}.plan"
        write_json(path, qgc_plan(items, place.depot_latlon, model.speed_mps, {**meta, "uav": share}))
        comments = {
            0: f"armait plan: planner {planner}, checkpoint {checkpoint_text(checkpoint)}; UAV {k} of {len(routes)}: "
            f"{len(route)} devices, {share['energy_wh']:.4f} Wh (flight {share['flight_energy_j'] / 3600:.4f} Wh, "
            f"hover {share['hover_energy_j'] / 3600:.4f} Wh), {share['duration_s']:.1f} s; whole plan "
            f"{plan['energy_wh']:.4f} Wh, {plan['uncollected']} devices uncollected",
            1: f"take-off to {model.height_m:g} m above the depot; {place.frame.proj}",
        }
        for position, device in enumerate(route):  # mission index: home, take-off, speed, then the devices
            comments[3 + position] = (
                f"device {device}: {data[device]:g} MB, hover {hover_s[device]:.3f} s, {hover_j[device]:.2f} J"
            )
        waypoints = folder / f"uav{k}.waypoints"
        save_waypoints(waypoints, items, place.depot_latlon, comments)
        written += [path, waypoints]
    served = {device: (share["uav"], order) for share in figures for order, device in enumerate(share["devices"])}
    precision = {"precision": COORDINATE_PRECISION}

    def point(latlon: np.ndarray) -> Any:
        return geojson.Point((float(latlon[1]), float(latlon[0])), **precision)

    features = [geojson.Feature(geometry=point(place.depot_latlon), properties={"kind": "depot"})]
    for device, latlon in enumerate(place.devices_latlon):
        uav, order = served.get(device, (None, None))
        properties = {
            "kind": "device",
            "device": device,
            "data_mb": float(data[device]),
            "hover_s": float(hover_s[device]),
            "hover_energy_j": float(hover_j[device]),
            "uav": uav,
            "visit": order,
        }
        features.append(geojson.Feature(geometry=point(latlon), properties=properties))
    for share in figures:
        if share["devices"]:
            stops = [place.depot_latlon, *place.devices_latlon[share["devices"]], place.depot_latlon]
            line = geojson.LineString([(float(lon), float(lat)) for lat, lon in stops], **precision)
            features.append(geojson.Feature(geometry=line, properties={"kind": "route", **share}))
    path = folder / "plan.geojson"
    save_geojson(path, geojson.FeatureCollection(features, armait=meta))
    return [*written, path]


# -- MEC -----------------------------------------------------------------------------------------------------------


def hover_runs(path: np.ndarray, slot_s: float) -> list[tuple[int, float]]:
    """A UAV's per-slot positions as (slot of arrival, hold seconds): consecutive equal positions (a hover) merge
    into one stop held for the slots it stays.

    :param path: (T + 1, 2) positions, the start then one per slot
    :param slot_s: the slot length
    """
    runs: list[tuple[int, float]] = []
    start = 0
    for t in range(1, len(path) + 1):
        if t == len(path) or not np.array_equal(path[t], path[start]):
            runs.append((start, (t - 1 - start) * slot_s))
            start = t
    return runs


def write_track_missions(
    folder: Path,
    frame: LocalFrame,
    env: Any,
    instance: dict[str, np.ndarray],
    path: np.ndarray,
    info: dict[str, Any],
    planner: str,
    checkpoint: dict[str, Any] | None,
) -> list[Path]:
    """Write one MEC episode's tracks into ``folder``; return their paths.

    :param frame: the frame that places the MEC area on the map
    :param env: the MEC env that flew it (its altitude, slot length and d_max)
    :param instance: the instance (``ue_xy``, ``uav_xy`` in metres)
    :param path: (T + 1, M, 2) UAV positions in metres: the start, then after each slot's move
    :param info: the episode's final ``info``
    :param planner: the planner's name
    :param checkpoint: its checkpoint (:func:`planner_checkpoints`; ``None``: a classical planner)
    """
    base = env.unwrapped
    altitude, slot_s = float(base.config["altitude"]), float(base.t_max)
    latlon = frame.to_latlon(path)
    plan = {
        "energy_j": float(info["episode_energy_j"]),
        "boundary_violations": int(info["episode_boundary_violations"]),
        "offloaded": int(info["episode_n_offloaded"]),
        "n_slots": len(path) - 1,
        "slot_s": slot_s,
    }
    meta = {
        "planner": planner,
        "checkpoint": checkpoint,
        "projection": frame.proj,
        "frame": {"centre_latlon": [frame.lat, frame.lon], "centre_xy": list(frame.origin_xy)},
        "plan": plan,
        "altitude_m": altitude,
    }
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    # The fastest slot's speed: a waypoint mission flies the path, the track's times say when each point is reached.
    speed = float(base.d_max) / slot_s
    for k in range(path.shape[1]):
        runs = hover_runs(path[:, k], slot_s)
        stops = [(*latlon[t, k], hold) for t, hold in runs]
        items = route_items(latlon[0, k], stops, altitude, speed)
        comments = {
            0: f"armait MEC track: planner {planner}, checkpoint {checkpoint_text(checkpoint)}; UAV {k} of "
            f"{path.shape[1]}; episode UE energy {plan['energy_j']:.1f} J, {plan['boundary_violations']} boundary "
            f"violations; {plan['n_slots']} slots of {slot_s:g} s",
            1: f"take-off to {altitude:g} m above the start; {frame.proj}",
        }
        waypoints = folder / f"uav{k}.waypoints"
        save_waypoints(waypoints, items, latlon[0, k], comments)
        written.append(waypoints)
    precision = {"precision": COORDINATE_PRECISION}
    features = []
    for k in range(path.shape[1]):
        line = geojson.LineString([(float(lon), float(lat)) for lat, lon in latlon[:, k]], **precision)
        times = [t * slot_s for t in range(len(path))]
        properties = {"kind": "track", "uav": k, "times_s": times, "altitude_m": altitude}
        features.append(geojson.Feature(geometry=line, properties=properties))
    for ue, (lat, lon) in enumerate(frame.to_latlon(instance["ue_xy"])):
        point = geojson.Point((float(lon), float(lat)), **precision)
        features.append(geojson.Feature(geometry=point, properties={"kind": "ue", "ue": ue}))
    track = folder / "track.geojson"
    save_geojson(track, geojson.FeatureCollection(features, armait=meta))
    return [*written, track]


def mec_frame(anchor: tuple[float, float], env: Any) -> LocalFrame:
    """The frame that puts the centre of an MEC env's area at ``anchor``."""
    return anchored_frame(anchor, np.asarray(env.unwrapped.area, dtype=np.float64) / 2.0)


# -- the --missions folder -----------------------------------------------------------------------------------------


class MissionsFolder:
    """``--missions DIR``: checked before anything is planned, filled in a hidden sibling folder and moved into
    place whole, with a manifest of its files. ``DIR`` may be absent, empty, or hold an earlier ``--missions``
    output (files its manifest lists), which is replaced; anything else in it is refused by name and never touched.

    :param folder: the folder
    :param option: the option that named it, for messages
    :raises ValueError: naming the folder and the first entry that no armait command wrote
    """

    def __init__(self, folder: str, option: str = "--missions") -> None:
        self.option = option
        self.out = check_output_folder(folder, option)
        self.refuse_foreign()
        self.work: Path | None = None

    def refuse_foreign(self) -> None:
        """Refuse an ``out`` holding anything no armait command wrote (checked again before publishing)."""
        if self.out.is_dir():
            rule = "armait writes missions into an empty folder or over its own earlier missions only"
            refuse_foreign(self.out, self.option, rule=rule)

    def create(self) -> Path:
        """The hidden folder the files are written into (in the nearest existing folder above ``out``)."""
        existing = self.out.absolute().parent
        while not existing.exists():
            existing = existing.parent
        self.work = Path(tempfile.mkdtemp(prefix=f".{self.out.name or 'missions'}.armait-missions.", dir=existing))
        self.work.chmod(0o777 & ~current_umask())  # the mode any folder the user makes would get
        return self.work

    def publish(self, written: Iterable[Path]) -> None:
        """Record the files in the manifest and move the folder into place, replacing an earlier output whole.

        :param written: the files written under :attr:`work`
        :raises ValueError: when ``out`` came to hold a file no armait command wrote
        """
        assert self.work is not None, "create() first"
        write_manifest(self.work, MISSIONS_COMMAND, [os.path.relpath(path, self.work) for path in written])
        self.refuse_foreign()
        replace_folder(self.work, self.out)  # the earlier missions stay where they were on a failure

    def discard(self) -> None:
        """Remove the hidden folder (gone already once published)."""
        if self.work is not None:
            shutil.rmtree(self.work, ignore_errors=True)


def file_count_text(paths: list[Path]) -> str:
    """'12 files' (for the console line)."""
    return f"{len(paths)} file{'s' if len(paths) != 1 else ''}"


# -- armait solve --------------------------------------------------------------------------------------------------


class SolveMissions:
    """``armait solve --missions DIR [--anchor-latlon LAT,LON]``: every input checked before anything is planned,
    the plans collected while they are flown, their files written and published at the end.

    Data collection: geographic instances carry their place; metric ones need ``--anchor-latlon`` (the depot's).
    MEC: ``--anchor-latlon`` places the area's centre.

    :param args: the command's options (``missions``, ``anchor_latlon``, ``json``)
    :param places: per instance, where it lies (data collection; empty for MEC)
    :param checkpoints: planner name -> its checkpoint (:func:`planner_checkpoints`)
    :param anchor: the parsed ``--anchor-latlon`` (None: none given)
    :raises ValueError: naming the option or the instance field at fault
    """

    def __init__(
        self,
        args: Any,
        places: list[GeoPlace],
        checkpoints: dict[str, dict[str, Any] | None],
        anchor: tuple[float, float] | None,
    ) -> None:
        if args.json is not None:
            inside = Path(args.missions).resolve()
            if inside == Path(args.json).resolve() or inside in Path(args.json).resolve().parents:
                raise ValueError(
                    f"--json {args.json!r} lies in --missions {args.missions!r}, which holds mission files only"
                )
        self.folder = MissionsFolder(args.missions)
        self.places = places
        self.checkpoints = checkpoints
        self.anchor = anchor
        #: (instance index, planner, final info[, path]) of every plan flown
        self.plans: list[tuple[Any, ...]] = []

    @classmethod
    def for_routes(cls, args: Any, instances: list[dict[str, Any]], planners: dict[str, Any]) -> SolveMissions | None:
        """The missions of ``armait solve --instances`` (None without ``--missions``).

        :param instances: as :func:`armait.solve.read_instances` returns them (each with its ``place``)
        :param planners: the planners by name
        """
        if args.missions is None:
            if args.anchor_latlon is not None:
                raise ValueError("--anchor-latlon places the files --missions writes: pass --missions DIR")
            return None
        anchor = None if args.anchor_latlon is None else parse_latlon(args.anchor_latlon, "--anchor-latlon")
        given = instances[0]["place"] is not None  # read_instances refuses a file of both kinds
        if given and anchor is not None:
            raise ValueError(
                "--anchor-latlon places metric instances; these give depot_latlon and devices_latlon themselves"
            )
        if not given and anchor is None:
            raise ValueError(
                "--missions needs the instances on the map: give depot_latlon and devices_latlon in degrees "
                "(docs/usage.md, 'From a map to a flight') or pass --anchor-latlon LAT,LON, the depot's place"
            )
        places = [
            instance["place"]
            if given
            else anchored_place(
                anchor, instance["arrays"]["depot_xy"], instance["arrays"]["devices_xy"], f"instances[{k}].devices_xy"
            )
            for k, instance in enumerate(instances)
        ]
        return cls(args, places, planner_checkpoints(planners), anchor)

    @classmethod
    def for_tracks(cls, args: Any, planners: dict[str, Any]) -> SolveMissions | None:
        """The missions of ``armait solve --scenario mec`` (None without ``--missions``).

        :param planners: the planners by name
        """
        if args.missions is None:
            if args.anchor_latlon is not None:
                raise ValueError("--anchor-latlon places the files --missions writes: pass --missions DIR")
            return None
        if args.anchor_latlon is None:
            raise ValueError(
                "--missions needs the MEC area on the map: pass --anchor-latlon LAT,LON, the place of its centre"
            )
        anchor = parse_latlon(args.anchor_latlon, "--anchor-latlon")
        return cls(args, [], planner_checkpoints(planners), anchor)

    def write_routes(self, envs: list[Any], instances: list[dict[str, Any]]) -> list[Path]:
        """Write every collected data-collection plan and publish the folder; return the files."""
        work = self.folder.create()
        try:
            written = []
            for k, name, info in self.plans:
                folder = subfolder(work, k, len(instances), "instance", name)
                place, arrays = self.places[k], instances[k]["arrays"]
                written += write_route_missions(folder, place, envs[k], arrays, info, name, self.checkpoints[name])
            self.folder.publish(written)
        finally:
            self.folder.discard()
        return written

    def write_tracks(self, env: Any, instances: dict[int, dict[str, np.ndarray]], seeds: list[int]) -> list[Path]:
        """Write every collected MEC episode and publish the folder; return the files.

        :param instances: seed -> the instance flown
        :param seeds: the seeds, in order
        """
        work = self.folder.create()
        try:
            frame = mec_frame(self.anchor, env)
            written = []
            for seed, name, info, path in self.plans:
                folder = subfolder(work, seed, len(seeds), "seed", name)
                written += write_track_missions(
                    folder, frame, env, instances[seed], path, info, name, self.checkpoints[name]
                )
            self.folder.publish(written)
        finally:
            self.folder.discard()
        return written


def planner_checkpoints(planners: dict[str, Any]) -> dict[str, dict[str, Any] | None]:
    """Planner -> the checkpoint it flew, as its loader recorded it (:func:`armait.checkpoints.record_source`: the
    file's name and the SHA-256 of the bytes read); ``None`` for a planner without one. A warm start's starters are
    looked into (``learned+pyvrp`` names its learned planner's checkpoint).

    :param planners: the planners by name
    """
    records: dict[str, dict[str, Any] | None] = {}
    for name, planner in planners.items():
        records[name] = None
        for part in getattr(planner, "starters", [planner]):
            metadata = getattr(part, "metadata", None)
            if isinstance(metadata, dict) and "checkpoint_sha256" in metadata:
                record: dict[str, Any] = {"file": metadata["checkpoint"], "sha256": metadata["checkpoint_sha256"]}
                if "sector_checkpoint_sha256" in metadata:
                    record["sector_checkpoint"] = {
                        "file": metadata["sector_checkpoint"],
                        "sha256": metadata["sector_checkpoint_sha256"],
                    }
                records[name] = record
    return records


# -- armait run ----------------------------------------------------------------------------------------------------


def check_run_anchor(sides: tuple[float, float]) -> None:
    """Refuse ``armait run --anchor-latlon`` for a mission whose area reaches beyond :data:`armait.geo.MAX_RADIUS_M`
    of its centre (half the area's diagonal), before anything is trained or flown.

    :param sides: the area's width and height in metres (the scenario's ``area_sides``)
    :raises ValueError: naming the area and the limit
    """
    reach = float(np.hypot(*(np.asarray(sides, dtype=float) / 2.0)))
    if reach > MAX_RADIUS_M:
        raise ValueError(
            f"--anchor-latlon: the mission's area reaches {reach / 1000:.1f} km from its centre, beyond the "
            f"{MAX_RADIUS_M / 1000:g} km within which the projection keeps every leg within "
            f"{MAX_RELATIVE_LENGTH_ERROR:.0e} of its geodesic length (docs/limits.md)"
        )


def run_checkpoint(learned: Any) -> dict[str, Any] | None:
    """The checkpoint record of ``armait run``'s learned planner: the shipped checkpoint it loaded, as its loader
    recorded it, or the model trained in the run.

    :param learned: :class:`armait.run.Learned`
    """
    if learned.run_folder is not None:
        models = sorted(Path(learned.run_folder).glob("*.zip"))
        return checkpoint_record(models[0]) if models else None
    return planner_checkpoints({"learned": learned.planner})["learned"]


def write_run_missions(
    root: Path,
    comparison: dict[str, Any],
    anchor: tuple[float, float],
    learned: str,
    checkpoint: dict[str, Any] | None,
) -> list[Path]:
    """``armait run --anchor-latlon``: every planner's plan of every held-out instance as mission files under
    ``root`` (``<out>/missions``), the depot (or the MEC area's centre) at ``anchor``; return the files.

    :param comparison: what :func:`armait.run.compare` returns (MEC: with every episode's ``tracks``)
    :param learned: the learned planner's name in the comparison
    :param checkpoint: its checkpoint (:func:`run_checkpoint`)
    """
    env, instances, results = comparison["env"], comparison["instances"], comparison["results"]
    written = []
    for k, instance in enumerate(instances):
        if comparison["routing"]:
            place = anchored_place(anchor, instance["depot_xy"], instance["devices_xy"], "devices_xy")
        for name, infos in results.items():
            folder = subfolder(root, k, len(instances), "instance", name)
            record = checkpoint if name == learned else None
            if comparison["routing"]:
                written += write_route_missions(folder, place, env, instance, infos[k], name, record)
            else:
                path = comparison["tracks"][name][k]
                if len(path) == 1:  # a baseline that flew its own copy of the env (all_local): its UAVs hovered
                    path = np.repeat(path, env.unwrapped.n_slots + 1, axis=0)
                written += write_track_missions(
                    folder, mec_frame(anchor, env), env, instance, path, infos[k], name, record
                )
    return written
