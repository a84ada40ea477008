"""Issue 40: geographic instances (WGS84 in, metres planned, the plan mapped back) and the mission files of
``armait solve --missions`` and ``armait run --anchor-latlon``, read back with their own libraries and replayed in
the env to the energy they report."""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from types import SimpleNamespace

os.environ.setdefault("HAYSTACK_TELEMETRY_ENABLED", "False")

import geojson  # noqa: E402
import jsonschema  # noqa: E402
import numpy as np  # noqa: E402
import pyproj  # noqa: E402
import pytest  # noqa: E402
from pymavlink import mavutil, mavwp  # noqa: E402

from armait.cli import main  # noqa: E402
from armait.geo import MAX_RADIUS_M, MAX_RELATIVE_LENGTH_ERROR, LocalFrame, parse_latlon  # noqa: E402
from armait.missions import hover_runs, uav_figures  # noqa: E402
from armait.outputs import MANIFEST, manifest_files  # noqa: E402
from armait_envs.data_collection import UavDataCollectionEnv  # noqa: E402

GEOD = pyproj.Geod(ellps="WGS84")
MAV = mavutil.mavlink
FAST = "savings,nearest,sweep-tours"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TINY_POLICY = {"d_model": 32, "n_heads": 4, "n_layers": 1}

#: QGroundControl's plan file format (docs.qgroundcontrol.com, "Plan File Format"): the top level, the mission
#: object and its SimpleItems, with the keys QGroundControl requires.
QGC_PLAN_SCHEMA = {
    "type": "object",
    "required": ["fileType", "version", "groundStation", "mission", "geoFence", "rallyPoints"],
    "properties": {
        "fileType": {"const": "Plan"},
        "version": {"const": 1},
        "groundStation": {"type": "string"},
        "geoFence": {
            "type": "object",
            "required": ["circles", "polygons", "version"],
            "properties": {"version": {"const": 2}},
        },
        "rallyPoints": {"type": "object", "required": ["points", "version"], "properties": {"version": {"const": 2}}},
        "mission": {
            "type": "object",
            "required": [
                "version",
                "firmwareType",
                "vehicleType",
                "cruiseSpeed",
                "hoverSpeed",
                "items",
                "plannedHomePosition",
            ],
            "properties": {
                "version": {"const": 2},
                "firmwareType": {"type": "integer"},
                "vehicleType": {"type": "integer"},
                "cruiseSpeed": {"type": "number", "exclusiveMinimum": 0},
                "hoverSpeed": {"type": "number", "exclusiveMinimum": 0},
                "globalPlanAltitudeMode": {"type": "integer"},
                "plannedHomePosition": {
                    "type": "array",
                    "minItems": 3,
                    "maxItems": 3,
                    "items": {"type": "number"},
                },
                "items": {
                    "type": "array",
                    "minItems": 1,
                    "items": {
                        "type": "object",
                        "required": ["type", "command", "frame", "params", "autoContinue", "doJumpId"],
                        "properties": {
                            "type": {"const": "SimpleItem"},
                            "command": {"type": "integer"},
                            "frame": {"type": "integer"},
                            "autoContinue": {"type": "boolean"},
                            "doJumpId": {"type": "integer", "minimum": 1},
                            "params": {
                                "type": "array",
                                "minItems": 7,
                                "maxItems": 7,
                                "items": {"type": ["number", "null"]},
                            },
                            "Altitude": {"type": "number"},
                            "AltitudeMode": {"type": "integer"},
                        },
                    },
                },
            },
        },
    },
}


def devices_around(lat0: float, lon0: float, n: int, radius_m: float, seed: int = 0) -> np.ndarray:
    """``n`` points uniform over a disc of ``radius_m`` around (lat0, lon0), placed with pyproj's geodesic."""
    rng = np.random.default_rng(seed)
    azimuth = rng.uniform(-180.0, 180.0, n)
    distance = radius_m * np.sqrt(rng.uniform(0.0, 1.0, n))
    lon, lat, _ = GEOD.fwd(np.full(n, lon0), np.full(n, lat0), azimuth, distance)
    return np.stack([lat, lon], axis=1)


def geo_instance(lat0: float, lon0: float, n: int, radius_m: float, seed: int = 0, **extra: object) -> dict:
    rng = np.random.default_rng(seed + 100)
    return {
        "depot_latlon": [lat0, lon0],
        "devices_latlon": devices_around(lat0, lon0, n, radius_m, seed).tolist(),
        "data_mb": rng.uniform(0.2, 1.5, n).tolist(),
        **extra,
    }


def solve(tmp_path: Path, items: list, planners: str = FAST, *extra: str) -> int:
    (tmp_path / "in.json").write_text(json.dumps(items))
    argv = ["solve", "--instances", str(tmp_path / "in.json"), "--planners", planners, "--time-limit", "0.1"]
    return main([*argv, "--search", "greedy", "--json", str(tmp_path / "out.json"), *extra])


def hover_by_hand(env: UavDataCollectionEnv, data_mb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hover time and energy per device from Table IV's constants, written out (docs/envs.md): collect at R KB/s,
    charge the device for the energy it spends uploading."""
    c = env.config
    t_col = data_mb * 1024.0 / c["upload_rate_kbps"]
    t_ch = c["device_tx_power_w"] * t_col / c["harvested_power_w"]
    energy = c["hover_power_w"] * (t_ch + t_col) + c["wpt_power_w"] * t_ch + c["collection_power_w"] * t_col
    return t_col + t_ch, energy


def reproject(home_latlon: list[float], latlon: np.ndarray) -> np.ndarray:
    """Metres of ``latlon`` in an azimuthal equidistant frame on ``home_latlon``, built here with pyproj alone."""
    crs = pyproj.CRS.from_dict({"proj": "aeqd", "lat_0": home_latlon[0], "lon_0": home_latlon[1], "datum": "WGS84"})
    transformer = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    x, y = transformer.transform(latlon[:, 1], latlon[:, 0])
    return np.stack([x, y], axis=1)


def read_geojson(path: Path) -> dict:
    """A GeoJSON file validated by the geojson package, its values as written (the package's reader rounds
    coordinates to 6 decimals, 11 cm)."""
    text = path.read_text()
    collection = geojson.loads(text)
    assert collection.is_valid, collection.errors()
    return json.loads(text)


def nearest_devices(devices_latlon: np.ndarray, stops_latlon: np.ndarray, tolerance_m: float) -> list[int]:
    """The device at each stop, matched by geodesic distance (within ``tolerance_m``)."""
    found = []
    for lat, lon in stops_latlon:
        _, _, distance = GEOD.inv(
            np.full(len(devices_latlon), lon),
            np.full(len(devices_latlon), lat),
            devices_latlon[:, 1],
            devices_latlon[:, 0],
        )
        found.append(int(np.argmin(distance)))
        assert distance.min() <= tolerance_m
    return found


# -- the projection ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "lat0, lon0",
    [(48.8584, 2.2945), (0.0, 0.0), (-33.8568, 151.2153), (78.22, 15.65), (-8.5, 179.99), (64.1, -21.9)],
)
def test_round_trip_and_leg_lengths_hold_over_the_documented_area(lat0: float, lon0: float) -> None:
    latlon = devices_around(lat0, lon0, 2000, MAX_RADIUS_M, seed=1)
    frame = LocalFrame(lat0, lon0, (MAX_RADIUS_M, MAX_RADIUS_M))
    xy = frame.to_xy(latlon)
    back = frame.to_latlon(xy)
    _, _, error = GEOD.inv(latlon[:, 1], latlon[:, 0], back[:, 1], back[:, 0])
    assert error.max() < 0.01  # 1 cm, the bound (it is nanometres)
    # the depot's distances are exact: the projection is equidistant from its centre
    _, _, radial = GEOD.inv(np.full(len(latlon), lon0), np.full(len(latlon), lat0), latlon[:, 1], latlon[:, 0])
    np.testing.assert_allclose(np.hypot(*(xy - MAX_RADIUS_M).T), radial, atol=1e-6)
    # any leg between two devices keeps its geodesic length within the stated bound
    i, j = np.random.default_rng(2).integers(0, len(latlon), (2, 3000))
    _, _, geodesic = GEOD.inv(latlon[i, 1], latlon[i, 0], latlon[j, 1], latlon[j, 0])
    keep = geodesic > 1.0
    planar = np.hypot(*(xy[i] - xy[j]).T)
    assert np.max(np.abs(planar[keep] - geodesic[keep]) / geodesic[keep]) < MAX_RELATIVE_LENGTH_ERROR
    north = frame.north(np.array([MAX_RADIUS_M, MAX_RADIUS_M]))
    np.testing.assert_allclose(north, [0.0, 1.0], atol=1e-6)  # grid north is true north at the centre


def test_the_stated_bound_is_the_spherical_scale_error_at_the_limit() -> None:
    # (r / R)^2 / 6 at the documented radius, R the Earth's mean radius: the bound covers it with room to spare
    assert (MAX_RADIUS_M / 6_371_008.8) ** 2 / 6 < MAX_RELATIVE_LENGTH_ERROR / 1.5


@pytest.mark.parametrize(
    "text, fragment",
    [("48.8,2.3,1", "LAT,LON"), ("north,east", "LAT,LON"), ("91,0", "latitude must be in [-90, 90]"), ("nan,1", "")],
)
def test_parse_latlon_refuses_what_is_not_a_place(text: str, fragment: str) -> None:
    with pytest.raises(ValueError, match="--anchor-latlon") as error:
        parse_latlon(text, "--anchor-latlon")
    assert fragment in str(error.value)


# -- data collection -----------------------------------------------------------------------------------------------


@pytest.fixture
def tiny_checkpoint(tmp_path: Path) -> Path:
    """An untrained MAIT planner of 200 token slots: the learned planners' code path, fast on any CPU."""
    from armait.planner import LearnedPlanner, make_policy
    from armait.recipes import CPU_POLICY

    kwargs = {"n_devices": 200, "n_uavs": 4}
    policy_kwargs = {**CPU_POLICY, **TINY_POLICY}
    planner = LearnedPlanner(make_policy(kwargs, policy_kwargs), kwargs, metadata={"policy_kwargs": policy_kwargs})
    return planner.save(tmp_path / "tiny.pt")


def test_a_geographic_instance_of_200_devices_plans_with_every_case2_planner(
    tmp_path: Path, tiny_checkpoint: Path
) -> None:
    from armait.solve import PLANNERS

    item = geo_instance(-33.8568, 151.2153, 200, 700.0, seed=3)  # Sydney
    missions = tmp_path / "missions"
    argv = ["--checkpoint", str(tiny_checkpoint), "--missions", str(missions)]
    assert solve(tmp_path, [item], ",".join(PLANNERS), *argv) == 0
    row = json.loads((tmp_path / "out.json").read_text())["results"][0]
    env = UavDataCollectionEnv(n_devices=200, n_uavs=4, area_m=2000.0)  # room for the devices re-projected
    digest = hashlib.sha256(tiny_checkpoint.read_bytes()).hexdigest()
    for name in PLANNERS:
        served = sorted(device for route in row[name]["routes"] for device in route)
        assert len(served) == len(set(served)) == 200 - row[name]["uncollected"]
        collection = read_geojson(missions / name / "plan.geojson")
        meta = collection["armait"]
        assert meta["planner"] == name and meta["plan"]["energy_wh"] == pytest.approx(row[name]["energy_wh"])
        learned = name in ("learned", "learned+pyvrp")
        assert (meta["checkpoint"] or {}).get("sha256") == (digest if learned else None)
        # the routes, read back from the map's coordinates, fly to the reported energy
        devices = np.array(item["devices_latlon"])
        routes = [[] for _ in range(4)]
        for feature in collection["features"]:
            if feature["properties"]["kind"] == "route":
                stops = np.array(feature["geometry"]["coordinates"])[1:-1, ::-1]
                routes[feature["properties"]["uav"]] = nearest_devices(devices, stops, 0.01)
        instance = collection_instance(collection, env)
        info = env.replay_routes(routes, instance=instance)
        assert info["energy_wh"] == pytest.approx(row[name]["energy_wh"], rel=1e-6)


def collection_instance(collection: dict, env: UavDataCollectionEnv) -> dict[str, np.ndarray]:
    """The instance a plan.geojson describes, in metres of a frame built here (depot at the env's centre)."""
    depot = next(f for f in collection["features"] if f["properties"]["kind"] == "depot")["geometry"]["coordinates"]
    devices = sorted(
        (f for f in collection["features"] if f["properties"]["kind"] == "device"),
        key=lambda f: f["properties"]["device"],
    )
    latlon = np.array([f["geometry"]["coordinates"][::-1] for f in devices])
    centre = np.full(2, env.area_m / 2)
    return {
        "depot_xy": centre,
        "devices_xy": reproject(depot[::-1], latlon) + centre,
        "data_mb": np.array([f["properties"]["data_mb"] for f in devices]),
    }


def test_mission_files_read_back_with_their_libraries_and_replay_to_the_reported_energy(tmp_path: Path) -> None:
    item = geo_instance(48.8584, 2.2945, 30, 600.0, seed=5, n_uavs=3, storage_mb=12)  # Paris: several tours
    missions = tmp_path / "missions"
    assert solve(tmp_path, [item], FAST, "--missions", str(missions)) == 0
    row = json.loads((tmp_path / "out.json").read_text())["results"][0]
    env = UavDataCollectionEnv(n_devices=30, n_uavs=3, storage_mb=12, area_m=2000.0)
    data = np.array(item["data_mb"])
    hover_s, hover_j = hover_by_hand(env, data)
    devices = np.array(item["devices_latlon"])
    c = env.config
    listed = manifest_files(missions)
    for name in FAST.split(","):
        folder = missions / name
        routes: list[list[int]] = [[] for _ in range(3)]
        shares = 0.0
        for k in range(3):
            plan_path, waypoints_path = folder / f"uav{k}.plan", folder / f"uav{k}.waypoints"
            assert plan_path.exists() == waypoints_path.exists() == bool(row[name]["routes"][k])
            if not plan_path.exists():
                continue
            assert {f"{name}/uav{k}.plan", f"{name}/uav{k}.waypoints"} <= listed
            plan = json.loads(plan_path.read_text())
            jsonschema.validate(plan, QGC_PLAN_SCHEMA)
            items = plan["mission"]["items"]
            commands = [entry["command"] for entry in items]
            assert commands[:2] == [MAV.MAV_CMD_NAV_TAKEOFF, MAV.MAV_CMD_DO_CHANGE_SPEED]
            assert commands[-1] == MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH
            assert items[1]["params"][1] == c["speed_mps"]
            stops = [entry for entry in items if entry["command"] == MAV.MAV_CMD_NAV_WAYPOINT]
            assert all(entry["params"][6] == c["height_m"] == entry["Altitude"] for entry in [items[0], *stops])
            assert plan["mission"]["plannedHomePosition"][:2] == item["depot_latlon"]
            route = nearest_devices(devices, np.array([entry["params"][4:6] for entry in stops]), 1e-6)
            assert route == row[name]["routes"][k]
            # hold for the hover time of the env's charging and upload model
            np.testing.assert_allclose([entry["params"][0] for entry in stops], hover_s[route], rtol=1e-12)
            share = plan["armait"]["uav"]
            # the UAV's energy, by hand: flight at P_F and v over the route and one climb and descent, plus hovering
            stops_xy = reproject(
                item["depot_latlon"], np.array([item["depot_latlon"], *devices[route], item["depot_latlon"]])
            )
            length = np.hypot(*np.diff(stops_xy, axis=0).T).sum()
            assert share["length_m"] == pytest.approx(length, abs=1e-6)
            flight = c["flight_power_w"] * (length + 2 * c["height_m"]) / c["speed_mps"]
            assert share["energy_j"] == pytest.approx(flight + hover_j[route].sum(), rel=1e-9)
            assert plan["armait"]["planner"] == name and plan["armait"]["checkpoint"] is None
            shares += share["energy_wh"]
            routes[k] = route

            loader = mavwp.MAVWPLoader()
            assert loader.load(str(waypoints_path)) == len(items) + 1  # the home line, then the mission
            read = [loader.wp(i) for i in range(loader.count())]
            assert [w.command for w in read[1:]] == commands and read[0].current == 1
            assert (read[0].x, read[0].y) == pytest.approx(item["depot_latlon"], abs=1e-6)
            assert nearest_devices(devices, np.array([(w.x, w.y) for w in read[3:-1]]), 0.2) == route
            np.testing.assert_allclose([w.param1 for w in read[3:-1]], hover_s[route], atol=1e-6)
            assert all(w.z == c["height_m"] for w in read[2:-1] if w.command != MAV.MAV_CMD_DO_CHANGE_SPEED)
            first = read[0].comment
            assert f"planner {name}" in first and "checkpoint none" in first
            assert f"{share['energy_wh']:.4f} Wh" in first and f"{row[name]['energy_wh']:.4f} Wh" in first

        collection = read_geojson(folder / "plan.geojson")
        points = [f for f in collection["features"] if f["properties"]["kind"] == "device"]
        np.testing.assert_allclose([f["properties"]["hover_energy_j"] for f in points], hover_j, rtol=1e-12)
        np.testing.assert_allclose([f["geometry"]["coordinates"][::-1] for f in points], devices, atol=1e-8)
        # the map's coordinates are 1e-8 degrees (about 1 mm): its routes replay to the energy within 1e-6
        info = env.replay_routes(routes, instance=collection_instance(collection, env))
        assert info["energy_wh"] == pytest.approx(row[name]["energy_wh"], rel=1e-6)
        assert shares == pytest.approx(row[name]["energy_wh"], rel=1e-12)
        assert collection["armait"]["plan"]["energy_wh"] == row[name]["energy_wh"]


def test_uav_shares_sum_to_the_envs_energy() -> None:
    env = UavDataCollectionEnv(n_devices=12, n_uavs=3, storage_mb=4)
    instance = env.sample_instance(seed=4)
    routes = [[0, 1, 2, 3], [], [4, 5, 6, 7, 8, 9, 10, 11]]
    info = env.replay_routes(routes, instance=instance)
    figures = uav_figures(env, instance, info["routes"])
    assert sum(f["energy_j"] for f in figures) == pytest.approx(info["energy_j"], rel=1e-12)
    np.testing.assert_allclose([f["length_m"] for f in figures], info["route_lengths_m"], rtol=1e-12)
    assert figures[1] == {**figures[1], "energy_j": 0.0, "duration_s": 0.0}
    _, hover_j = hover_by_hand(env, instance["data_mb"])
    assert sum(f["hover_energy_j"] for f in figures) == pytest.approx(hover_j[sum(info["routes"], [])].sum())


def test_a_metric_instance_lies_where_the_anchor_puts_its_depot(tmp_path: Path) -> None:
    env = UavDataCollectionEnv(n_devices=8, n_uavs=2)
    instance = env.sample_instance(seed=1)
    item = {key: value.tolist() for key, value in instance.items()} | {"n_uavs": 2}
    missions = tmp_path / "m"
    assert solve(tmp_path, [item, item], "nearest", "--missions", str(missions), "--anchor-latlon", "60.17,24.94") == 0
    for k in range(2):  # two instances: one folder each
        collection = read_geojson(missions / f"instance{k}" / "nearest" / "plan.geojson")
        depot = next(f for f in collection["features"] if f["properties"]["kind"] == "depot")
        assert depot["geometry"]["coordinates"] == pytest.approx([24.94, 60.17], abs=1e-8)
        points = sorted(
            (f for f in collection["features"] if f["properties"]["kind"] == "device"),
            key=lambda f: f["properties"]["device"],
        )
        offsets = reproject([60.17, 24.94], np.array([f["geometry"]["coordinates"][::-1] for f in points]))
        np.testing.assert_allclose(offsets, instance["devices_xy"] - instance["depot_xy"], atol=1e-3)


def bad(item: dict, **changes: object) -> dict:
    return {**item, **changes}


GOOD = geo_instance(52.52, 13.405, 6, 300.0, seed=7)


@pytest.mark.parametrize(
    "items, fragment",
    [
        ([bad(GOOD, devices_latlon=[[91.0, 13.4], *GOOD["devices_latlon"][1:]])], "instances[0].devices_latlon[0]"),
        ([bad(GOOD, depot_latlon=[52.5, 181.0])], "instances[0].depot_latlon = [52.5, 181]"),
        ([bad(GOOD, depot_latlon=[151.2153, -33.8568])], "is it [lon, lat]?"),
        ([bad(GOOD, depot_xy=[500.0, 500.0])], "instances[0] mixes metric ['depot_xy']"),
        ([GOOD, {"depot_xy": [1, 1], "devices_xy": [[2, 2]], "data_mb": [1]}], "instances[1] is metric"),
        ([bad(GOOD, devices_latlon=[[53.1, 13.405], *GOOD["devices_latlon"][1:]])], "beyond the 50 km"),
        ([bad(GOOD, area_m=100.0)], "instances[0].area_m = 100.0 m cannot hold the devices"),
        ([{k: v for k, v in GOOD.items() if k != "depot_latlon"}], "missing ['depot_latlon']"),
        ([bad(GOOD, devices_latlon=[["52.5", 13.4], *GOOD["devices_latlon"][1:]])], "instances[0].devices_latlon"),
        ([bad(GOOD, data_mb=[1.0])], "devices_latlon must have shape (N, 2)"),
        ([bad(GOOD, area_m=-3)], "instances[0].area_m must be a positive number"),
    ],
)
def test_bad_geographic_input_names_the_field_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture, items: list, fragment: str
) -> None:
    assert solve(tmp_path, items, "nearest", "--missions", str(tmp_path / "m")) == 2
    assert fragment in capsys.readouterr().err
    assert not (tmp_path / "out.json").exists() and not (tmp_path / "m").exists()


@pytest.mark.parametrize(
    "geographic, extra, fragment",
    [
        (False, ["--missions", "m"], "--missions needs the instances on the map"),
        (True, ["--missions", "m", "--anchor-latlon", "1,2"], "--anchor-latlon places metric instances"),
        (True, ["--anchor-latlon", "1,2"], "--anchor-latlon places the files --missions writes"),
        (False, ["--missions", "m", "--anchor-latlon", "1,200"], "--anchor-latlon = [1, 200]"),
        (True, ["--missions", "."], "--json"),
    ],
)
def test_missions_options_are_checked_before_anything_is_planned(
    tmp_path: Path,
    capsys: pytest.CaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
    geographic: bool,
    extra: list,
    fragment: str,
) -> None:
    monkeypatch.chdir(tmp_path)
    metric = {"depot_xy": [500, 500], "devices_xy": [[100, 100], [900, 200]], "data_mb": [1, 1]}
    assert solve(tmp_path, [GOOD if geographic else metric], "nearest", *extra) == 2
    assert fragment in capsys.readouterr().err
    assert not (tmp_path / "out.json").exists() and not (tmp_path / "m").exists()


def test_missions_refuse_a_users_folder_and_replace_their_own(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    missions = tmp_path / "m"
    missions.mkdir()
    (missions / "notes.txt").write_text("mine")
    assert solve(tmp_path, [GOOD], "nearest", "--missions", str(missions)) == 2
    assert "'notes.txt'" in capsys.readouterr().err and not (tmp_path / "out.json").exists()
    assert [entry.name for entry in missions.iterdir()] == ["notes.txt"]
    (missions / "notes.txt").unlink()
    assert solve(tmp_path, [GOOD], "nearest,savings", "--missions", str(missions)) == 0  # an empty folder
    assert (missions / "savings" / "plan.geojson").exists()
    # an earlier output is armait's own: replaced whole, so no file of the earlier plans stays to mislead
    assert solve(tmp_path, [GOOD], "nearest", "--missions", str(missions)) == 0
    assert not (missions / "savings").exists() and (missions / "nearest" / "plan.geojson").exists()
    assert manifest_files(missions) == {str(p.relative_to(missions)) for p in missions.rglob("*") if p.is_file()} - {
        MANIFEST
    }
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no hidden folder left


# -- MEC -----------------------------------------------------------------------------------------------------------


def test_mec_tracks_are_timed_and_replay_to_the_reported_energy(tmp_path: Path) -> None:
    from armait_envs.mec import UavMecEnv

    missions, out = tmp_path / "m", tmp_path / "mec.json"
    argv = ["solve", "--scenario", "mec", "--seeds", "4", "--planners", "greedy_move,hover", "--n-ues", "12"]
    argv += ["--n-uavs", "2", "--n-slots", "5", "--json", str(out), "--missions", str(missions)]
    assert main([*argv, "--anchor-latlon", "35.68,139.69"]) == 0
    rows = {row["planner"]: row for row in json.loads(out.read_text())["results"]}
    env = UavMecEnv(n_ues=12, n_uavs=2, n_slots=5)
    instance = env.sample_instance(seed=4)
    for name in ("greedy_move", "hover"):
        track = read_geojson(missions / name / "track.geojson")
        meta = track["armait"]
        assert meta["planner"] == name and meta["checkpoint"] is None
        assert meta["plan"]["energy_j"] == pytest.approx(rows[name]["energy_j"])
        centre = np.asarray(env.area) / 2
        lines = sorted(
            (f for f in track["features"] if f["properties"]["kind"] == "track"), key=lambda f: f["properties"]["uav"]
        )
        assert [f["properties"]["times_s"] for f in lines] == [[t * env.t_max for t in range(6)]] * 2
        paths = (
            np.stack(
                [
                    reproject(meta["frame"]["centre_latlon"], np.array(f["geometry"]["coordinates"])[:, ::-1])
                    for f in lines
                ],
                axis=1,
            )
            + centre
        )
        np.testing.assert_allclose(paths[0], instance["uav_xy"], atol=1e-3)
        # fly the track's positions slot by slot: the env prices them to the reported energy
        env.reset(seed=4, options={"instance": instance})
        info = {}
        for t in range(5):
            step = paths[t + 1] - env.uav_xy
            action = np.stack([np.arctan2(step[:, 1], step[:, 0]), np.hypot(*step.T)], axis=1)
            _, _, _, _, info = env.step(action.astype(np.float32))
        assert info["episode_energy_j"] == pytest.approx(rows[name]["energy_j"], rel=1e-6)
        for k in range(2):
            loader = mavwp.MAVWPLoader()
            loader.load(str(missions / name / f"uav{k}.waypoints"))
            stops = [loader.wp(i) for i in range(loader.count()) if loader.wp(i).command == MAV.MAV_CMD_NAV_WAYPOINT][
                1:
            ]
            assert sum(w.param1 for w in stops) == pytest.approx(5 * env.t_max - (len(stops) - 1) * env.t_max)
            assert all(w.z == env.config["altitude"] for w in stops)
            assert f"planner {name}" in loader.wp(0).comment


def test_mec_missions_need_an_anchor(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    argv = ["solve", "--scenario", "mec", "--seeds", "1", "--planners", "hover", "--n-ues", "5", "--n-slots", "2"]
    assert main([*argv, "--json", str(tmp_path / "o.json"), "--missions", str(tmp_path / "m")]) == 2
    assert "pass --anchor-latlon LAT,LON, the place of its centre" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()


def test_hover_runs_merge_the_slots_a_uav_stays() -> None:
    path = np.array([[0, 0], [0, 0], [1, 0], [1, 0], [1, 0], [2, 0]], dtype=float)
    assert hover_runs(path, 0.5) == [(0, 0.5), (2, 1.0), (5, 0.0)]


# -- armait run ----------------------------------------------------------------------------------------------------


def test_run_writes_missions_and_a_map_for_every_planner() -> None:
    """The steps ``armait run --anchor-latlon`` adds to a run, on its own comparison (fast stand-ins)."""
    from armait.missions import write_run_missions
    from armait.report import geo_route_plot, trajectory_plot
    from armait.run import compare
    from armait_envs.mec_baselines import RandomMoves
    from armait_envs.solvers import NearestSolver

    anchor = (-22.95, -43.21)
    for spec, learned, files in (
        (
            SimpleNamespace(
                scenario="data_collection",
                env_id="armait/UavDataCollection-v0",
                env_kwargs={"n_devices": 9, "n_uavs": 2},
            ),
            NearestSolver(),
            "plan.geojson",
        ),
        (
            SimpleNamespace(
                scenario="mec", env_id="armait/UavMec-v0", env_kwargs={"n_ues": 8, "n_uavs": 2, "n_slots": 3}
            ),
            RandomMoves(),
            "track.geojson",
        ),
    ):
        args = SimpleNamespace(instances=2, seed=3, time_limit=0.1)
        comparison = compare(learned, spec, args, lambda message: None)
        import tempfile

        with tempfile.TemporaryDirectory() as folder:
            record = {"file": "x.pt", "sha256": "0" * 64}
            written = write_run_missions(Path(folder), comparison, anchor, "mait+tgrpo", record)
            for k in range(2):
                for name in comparison["results"]:
                    text = (Path(folder) / f"instance{k}" / name / files).read_text()
                    collection = geojson.loads(text)
                    assert collection.is_valid, collection.errors()
                    assert collection["armait"]["checkpoint"] == (record if name == "mait+tgrpo" else None)
            assert all(path.is_file() for path in written)
        env, instance = comparison["env"], comparison["instances"][0]
        if comparison["routing"]:
            from armait.geo import anchored_place

            place = anchored_place(anchor, instance["depot_xy"], instance["devices_xy"], "devices_xy")
            png = geo_route_plot(instance, comparison["results"]["mait+tgrpo"][0], "mait+tgrpo", place)
        else:
            from armait.missions import mec_frame

            path = comparison["paths"]["mait+tgrpo"]
            png = trajectory_plot(instance, path, env.coverage_radius, env.area, "x", 1.0, frame=mec_frame(anchor, env))
        assert png.startswith(PNG_MAGIC)


def test_map_furniture_scale_and_north() -> None:
    from armait.geomap import degree_label, length_label, nice_length

    assert [nice_length(x) for x in (0.9, 1.0, 3.7, 260.0, 4999.0)] == [0.5, 1.0, 2.0, 200.0, 2000.0]
    assert [length_label(x) for x in (200.0, 2000.0)] == ["200 m", "2 km"]
    assert degree_label(-33.8568, 0.002, "N", "S") == "33.857°S"
    frame = LocalFrame(78.22, 15.65)
    east = frame.north(frame.to_xy([78.22, 17.0]))  # meridians converge: north leans toward the centre's meridian
    convergence = math.radians(1.35) * math.sin(math.radians(78.22))  # about dlon sin(lat)
    assert east[0] == pytest.approx(-math.sin(convergence), abs=2e-3) and math.isclose(np.hypot(*east), 1.0)


def test_run_names_the_checkpoint_behind_its_learned_planner(tmp_path: Path) -> None:
    from armait.checkpoint_io import shipped_digests
    from armait.checkpoints import load_planner, shipped_path
    from armait.missions import run_checkpoint

    planner = load_planner(shipped_path("dc50"), "greedy")
    shipped = SimpleNamespace(run_folder=None, planner=planner, metadata=planner.metadata)
    digests = shipped_digests()
    assert run_checkpoint(shipped) == {  # a shipped planner builds decomposed instances' tours with dcsec.pt
        "file": "dc50.pt",
        "sha256": digests["dc50.pt"],
        "sector_checkpoint": {"file": "dcsec.pt", "sha256": digests["dcsec.pt"]},
    }
    (tmp_path / "model.zip").write_bytes(b"trained here")  # a model the run trained: the file's own digest
    trained = SimpleNamespace(run_folder=tmp_path, planner=None, metadata={})
    assert run_checkpoint(trained) == {"file": "model.zip", "sha256": hashlib.sha256(b"trained here").hexdigest()}


def test_run_refuses_a_bad_anchor_before_anything_else(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from armait.missions import check_run_anchor
    from armait_envs.mec import UavMecEnv

    out = tmp_path / "run"
    assert main(["run", "--out", str(out), "--anchor-latlon", "0,181"]) == 2
    assert "--anchor-latlon = [0, 181]: latitude must be in [-90, 90] and longitude in [-180, 180]" in (
        capsys.readouterr().err
    )
    assert not out.exists()
    from armait.scenarios import scenario_of

    square = UavDataCollectionEnv(n_devices=5, area_m=70_000.0)
    wide = UavMecEnv(n_ues=5, area_width=100_000.0, area_height=60_000.0)
    assert scenario_of(square).area_sides(square) == (70_000.0, 70_000.0)
    assert scenario_of(wide).area_sides(wide) == (100_000.0, 60_000.0)
    check_run_anchor((70_000.0, 70_000.0))  # 49.5 km to a corner: served
    with pytest.raises(ValueError, match="reaches 58.3 km from its centre, beyond the 50 km"):
        check_run_anchor((100_000.0, 60_000.0))
