"""``armait/UavDataCollection-v0``: discrete multi-UAV routing for WPT-assisted IoT data collection (paper Sec. V)."""

from __future__ import annotations

import math
import numbers
import statistics
from typing import Any

import numpy as np
from gymnasium import spaces

from armait_envs.contract import ArmaitEnv
from armait_envs.params import MAX_DEVICES, MAX_UAVS, Param, instance_arrays, resolve_params
from armait_envs.sectors import LAYOUTS, SectorSampler
from armait_envs.wpt_model import WptEnergyModel

INSTANCE_KEYS = ("depot_xy", "devices_xy", "data_mb")
WH_PER_J = 1.0 / 3600.0
CONSTRUCTIONS = ("sequential", "parallel")
#: ``layout="sectors"``: the planner's trained N, whose sectors the sampler cuts (the shipped dc200.pt's 200 slots).
SECTOR_DIRECT_DEVICES = 200


def dihedral(xy: np.ndarray, area_m: float, k: int) -> np.ndarray:
    """Symmetry ``k`` (0-7) of the square ``[0, area_m]^2``: k = 0 is the identity, k & 4 swaps x and y, k & 1 and
    k & 2 reflect x and y.

    :param xy: (..., 2) positions in metres
    :param area_m: side of the square
    :param k: symmetry index
    :return: the mapped positions
    """
    if not 0 <= k < 8:
        raise ValueError(f"symmetry index k must be in [0, 8), got {k}")
    out = np.array(xy, dtype=np.float64)
    if k & 4:
        out = out[..., ::-1].copy()
    if k & 1:
        out[..., 0] = area_m - out[..., 0]
    if k & 2:
        out[..., 1] = area_m - out[..., 1]
    return out


def dihedral_instance(instance: dict[str, np.ndarray], area_m: float, k: int) -> dict[str, np.ndarray]:
    """The instance under symmetry ``k`` of :func:`dihedral`: depot and devices moved, data unchanged. Every distance,
    hence every plan's energy, stays the same (the devices keep their indices)."""
    if k == 0:
        return dict(instance)
    mapped = dict(instance)
    mapped["depot_xy"] = dihedral(instance["depot_xy"], area_m, k)
    mapped["devices_xy"] = dihedral(instance["devices_xy"], area_m, k)
    return mapped


class UavDataCollectionEnv(ArmaitEnv):
    """M UAVs leave one depot (the data centre), charge IoT devices by wireless power transfer, collect their data and
    fly back, minimising the total UAV energy under storage and battery limits.

    **Instance.** ``layout="uniform"`` (default): ``n_devices`` devices uniform in an ``area_m`` square, data per
    device U[data_mb_low, data_mb_high] MB, the depot at the centre. ``layout="sectors"``: one sweep sector of a
    uniform instance of 500 to 5,000 devices, a wedge with the depot at its apex, as the learned planner plans large
    instances (:class:`armait_envs.sectors.SectorSampler`; at most ``max_devices`` devices, ``n_devices`` unused).
    ``reset(options={"instance": {...}})`` takes an explicit instance instead (``depot_xy`` (2,), ``devices_xy``
    (N, 2) in metres, ``data_mb`` (N,), any N <= ``max_devices``).

    **Decisions** (``construction``). Stop 0 is the depot (it ends that UAV's route), stop i + 1 is device i.

    - ``"sequential"`` (default; the CVRP decoding of the Attention Model and POMO): one UAV flies its whole route,
      then the next one takes off. Action ``Discrete(max_devices + 1)``, the next stop of the current UAV; the
      observation's ``uavs`` holds the current UAV only (x, y, storage, battery, share of the fleet still on the
      ground), and ``action_mask`` has shape (1, max_devices + 1). The depot is allowed only to an airborne UAV that
      is not the last one, or when no device is feasible: every UAV that takes off serves a device, and the last UAV
      collects while it can (an uncollected device always costs more than serving it).
    - ``"parallel"`` (the paper's formulation): each step, every active UAV picks its next stop: action
      ``MultiDiscrete([max_devices + 1] * n_uavs)``; UAVs act in index order within a step; ``uavs`` holds every
      UAV (x, y, storage, battery, active).

    **Assumptions** (the source paper's equations are not public; see docs/envs.md):

    - Energy follows :class:`armait_envs.wpt_model.WptEnergyModel`: flight at P_F and speed v (plus one climb to height
    H
      after take-off and one descent before landing), hover while charging and collecting, the UAV's WPT transmit
      power counted while it charges the device, the data-collection power while it receives.
    - The mask allows an unvisited device only if its data fits the remaining storage and the battery covers flying
      there, hovering there and flying back (including the descent). Parallel mode: the depot is always allowed; a
      UAV that is back has only the depot allowed, and its action is ignored. Sequential mode: the depot rule above.
    - Conflicts (parallel mode): if two UAVs pick the same device in one step, the lower-indexed UAV takes it and
      the other waits in place for that step at no energy cost (``info["conflicts"]``).
    - An action the mask forbids, out of range, or not an integer stop (1.5, NaN, a string, a bool, a complex
      number, None; an integral float such as 3.0 names its stop) is replaced by "return to depot" and counted in
      ``info["invalid_actions"]``; it is never executed. ``step`` after the episode ended raises ``RuntimeError``.
    - Counts are bounded (``armait_envs.params.MAX_DEVICES``, ``MAX_UAVS``) before anything is allocated. Instance
    arrays
      must be real numbers; a device's data above ``data_mb_high`` is observed as 1 (the feature saturates), so
      every observation lies in ``observation_space``.
    - The episode ends when every device is collected (active UAVs then fly home in the same step) or every UAV is
      back. It needs at most ``n_devices + n_uavs`` steps, so it is never truncated.
    - Both modes fly the same physics: a plan's energy does not depend on the mode that built it.
    - Each uncollected device costs ``uncollected_penalty_j`` (default: twice the energy of flying from the depot to
      the farthest corner and back, plus the hover energy of the largest data volume, so skipping a reachable device
      never pays) in the reward only; ``info["episode_energy_j"]`` is the physical energy.
    - Reward per step: ``-(energy of the step + penalties) / reward_scale_j``.

    The shared contract (``sample_instance``, ``reset`` options, ``info`` energy keys, ``render``, result rows) is
    :class:`armait_envs.contract.ArmaitEnv`'s.
    """

    #: Leading node features that never change within an episode: x, y, data.
    N_STATIC_NODE_FEATURES = 3

    PLAN_KIND = "routes"
    ROW_COLUMNS = (
        ("energy_wh", "energy (Wh)", "{:.2f}"),
        ("flight_wh", "flight (Wh)", "{:.2f}"),
        ("hover_wh", "hover (Wh)", "{:.2f}"),
        ("uncollected", "uncollected", "{:g}"),
        ("invalid_actions", "invalid actions", "{:g}"),
        ("solve_time_s", "solve time (s)", "{:.2f}"),
    )
    ENERGY_COLUMN = ("energy_wh", "Wh")

    PARAMS: tuple[Param, ...] = (
        Param(
            "n_devices",
            500,
            "",
            "IoT devices in a random instance (paper Table IV)",
            low=1,
            high=MAX_DEVICES,
            integer=True,
        ),
        Param("n_uavs", 4, "", "UAVs, all starting at the depot (Table IV)", low=1, high=MAX_UAVS, integer=True),
        Param(
            "max_devices",
            None,
            "",
            "token slots (>= n_devices), so one policy serves several N",
            low=1,
            high=MAX_DEVICES,
            integer=True,
            optional=True,
        ),
        # The upper bounds are far beyond any UAV (a 1,000 km area, 1,000 m/s, 1 MW, a 10^6 Ah battery) and keep
        # finite but absurd values such as 1e300 out of the solvers' integer arithmetic, where they overflowed
        # (docs/limits.md); armait_envs.solvers.model_bounds checks what their products give.
        Param("area_m", 1000.0, "m", "side of the square area (Sec. V-A)", low=0.0, high=1e6, low_open=True),
        Param("data_mb_low", 0.2, "MB", "smallest data volume per device (Sec. V-A)", low=0.0, high=1e6, low_open=True),
        Param("data_mb_high", 1.5, "MB", "largest data volume per device (Sec. V-A)", low=0.0, high=1e6, low_open=True),
        Param("storage_mb", 150.0, "MB", "UAV data storage C_max (Table IV)", low=0.0, high=1e9, low_open=True),
        Param("speed_mps", 10.0, "m/s", "UAV cruise speed v (Table IV)", low=0.0, high=1e3, low_open=True),
        Param("height_m", 20.0, "m", "flight height H^F (Table IV)", low=0.0, high=1e5),
        Param("flight_power_w", 75.0, "W", "flight power P^F (Table IV)", low=0.0, high=1e6),
        Param("hover_power_w", 50.0, "W", "hover power P^H (Table IV)", low=0.0, high=1e6),
        Param("battery_mah", 2550.0, "mAh", "battery capacity E_max (Table IV)", low=0.0, high=1e9, low_open=True),
        Param(
            "battery_v", 11.1, "V", "battery voltage (assumption: 3S LiPo nominal)", low=0.0, high=1e4, low_open=True
        ),
        Param(
            "upload_rate_kbps",
            1024.0,
            "KB/s",
            "device-to-UAV data rate R_ij (Table IV)",
            low=0.0,
            high=1e9,
            low_open=True,
        ),
        Param("collection_power_w", 0.5, "W", "UAV data-collection power P^C (Table IV)", low=0.0, high=1e6),
        Param("device_tx_power_w", 0.5, "W", "device transmit power P^T while uploading (Table IV)", low=0.0, high=1e6),
        Param(
            "harvested_power_w",
            50.0,
            "W",
            "power the device harvests by WPT (Table IV)",
            low=0.0,
            high=1e6,
            low_open=True,
        ),
        Param("wpt_power_w", 50.0, "W", "UAV's WPT transmit power while charging (Table IV's 50 W)", low=0.0, high=1e6),
        Param(
            "uncollected_penalty_j",
            None,
            "J",
            "reward penalty per uncollected device (None: derived)",
            low=0.0,
            high=1e12,
            optional=True,
        ),
        Param("reward_scale_j", 1000.0, "J", "reward = -energy / reward_scale_j", low=0.0, high=1e12, low_open=True),
    )

    def __init__(
        self, render_mode: str | None = None, construction: str = "sequential", layout: str = "uniform", **kwargs: Any
    ) -> None:
        if construction not in CONSTRUCTIONS:
            raise ValueError(f"construction must be one of {CONSTRUCTIONS}, got {construction!r}")
        if layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
        self.construction = construction
        self.layout = layout
        self.sequential = construction == "sequential"
        config = resolve_params(type(self).__name__, self.PARAMS, kwargs)
        if config["max_devices"] is None:
            config["max_devices"] = config["n_devices"]
        if config["max_devices"] < config["n_devices"]:
            raise ValueError(f"max_devices must be >= n_devices={config['n_devices']}, got {config['max_devices']}")
        if config["data_mb_high"] < config["data_mb_low"]:
            raise ValueError(
                f"data_mb_high must be >= data_mb_low={config['data_mb_low']}, got {config['data_mb_high']}"
            )
        self._check_render_mode(render_mode)
        self.config = config
        self.render_mode = render_mode
        self.n_uavs = int(config["n_uavs"])
        self.max_devices = int(config["max_devices"])
        self.area_m = float(config["area_m"])
        self.model = WptEnergyModel(**{name: float(config[name]) for name in WptEnergyModel.__dataclass_fields__})
        self.battery_j = self.model.battery_j
        penalty = config["uncollected_penalty_j"]
        if penalty is None:
            farthest = np.sqrt(2.0) * self.area_m
            penalty = 2.0 * float(self.model.flight_j(2.0 * farthest) + 2.0 * self.model.climb_j)
            penalty += 2.0 * float(self.model.hover_j(config["data_mb_high"]))
        self.uncollected_penalty_j = float(penalty)
        self.reward_scale_j = float(config["reward_scale_j"])
        self._sectors = None
        if layout == "sectors":
            self._sectors = SectorSampler(
                area_m=self.area_m,
                data_low=float(config["data_mb_low"]),
                data_high=float(config["data_mb_high"]),
                storage_mb=float(config["storage_mb"]),
                max_devices=int(config["max_devices"]),
                direct_devices=SECTOR_DIRECT_DEVICES,
            )
        # Finite parameters can still multiply into inf (and inf - inf into NaN in the battery fraction).
        for quantity, value in (("battery_j", self.battery_j), ("uncollected_penalty_j", self.uncollected_penalty_j)):
            if not math.isfinite(value):
                raise ValueError(
                    f"{quantity} derived from the parameters is {value!r}, not finite: lower the energy constants "
                    f"(battery_mah={config['battery_mah']!r}, battery_v={config['battery_v']!r}, "
                    f"flight_power_w={config['flight_power_w']!r}, hover_power_w={config['hover_power_w']!r}, "
                    f"area_m={config['area_m']!r}, data_mb_high={config['data_mb_high']!r})"
                )

        m, n = self.n_uavs, self.max_devices
        observed_uavs = 1 if self.sequential else m
        self.observation_space = spaces.Dict(
            {
                "nodes": spaces.Box(0.0, 1.0, shape=(n, 4), dtype=np.float32),
                "node_mask": spaces.Box(0.0, 1.0, shape=(n,), dtype=np.float32),
                "uavs": spaces.Box(0.0, 1.0, shape=(observed_uavs, 5), dtype=np.float32),
                "depot": spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32),
                "step": spaces.Box(0.0, float(n + m + 1), shape=(1,), dtype=np.float32),
                "action_mask": spaces.Box(0.0, 1.0, shape=(observed_uavs, n + 1), dtype=np.float32),
            }
        )
        self.action_space = spaces.Discrete(n + 1) if self.sequential else spaces.MultiDiscrete([n + 1] * m)
        self._instance: dict[str, np.ndarray] | None = None

    @property
    def max_episode_length(self) -> int:
        """The most steps an episode takes: every step collects a device or ends a UAV's route (T-GRPO sizes its
        rollout buffer by it)."""
        return self.max_devices + self.n_uavs

    # ------------------------------------------------------------------ instances
    def _draw_instance(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        if self._sectors is not None:
            return self._sectors(rng)
        n = int(self.config["n_devices"])
        devices_xy = rng.uniform(0.0, self.area_m, size=(n, 2))
        data_mb = rng.uniform(self.config["data_mb_low"], self.config["data_mb_high"], size=n)
        depot_xy = np.full(2, self.area_m / 2.0)
        return {"depot_xy": depot_xy, "devices_xy": devices_xy, "data_mb": data_mb}

    def validate_instance(self, instance: Any) -> dict[str, np.ndarray]:
        """Check an explicit instance and return float64 copies of its arrays.

        :raises ValueError: naming the key and the problem.
        """
        arrays = instance_arrays(instance, INSTANCE_KEYS)
        depot, xy, data = arrays["depot_xy"], arrays["devices_xy"], arrays["data_mb"]
        if depot.shape != (2,):
            raise ValueError(f"instance['depot_xy'] must have shape (2,), got {depot.shape}")
        if xy.ndim != 2 or xy.shape[1] != 2 or not 1 <= xy.shape[0] <= self.max_devices:
            raise ValueError(
                f"instance['devices_xy'] must have shape (N, 2) with 1 <= N <= {self.max_devices}, got {xy.shape}"
            )
        if data.shape != (xy.shape[0],):
            raise ValueError(f"instance['data_mb'] must have shape ({xy.shape[0]},), got {data.shape}")
        if np.any(data <= 0):
            raise ValueError(f"instance['data_mb'] must be > 0, got min {data.min():g}")
        if not np.all(np.isfinite(self.model.hover_j(data))):
            raise ValueError(f"instance['data_mb'] max {data.max():g} MB gives a non-finite hover energy")
        for key in ("depot_xy", "devices_xy"):
            if np.any(arrays[key] < 0) or np.any(arrays[key] > self.area_m):
                raise ValueError(f"instance[{key!r}] must lie in [0, area_m={self.area_m:g}]")
        return arrays

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self._load(self._episode_instance(options))
        return self._observation(), {"n_devices": self.n_devices}

    def _load(self, instance: dict[str, np.ndarray]) -> None:
        self._instance = instance
        self.depot_xy = instance["depot_xy"]
        self.devices_xy = instance["devices_xy"]
        self.data_mb = instance["data_mb"]
        self.n_devices = n = len(self.data_mb)
        model = self.model
        self._hover_j = model.hover_j(self.data_mb)
        # Energy to fly from device i home, descent included: part of every battery check.
        self._home_j = model.flight_j(np.linalg.norm(self.devices_xy - self.depot_xy, axis=1)) + model.climb_j
        self.collected = np.zeros(n, dtype=bool)
        self.uav_xy = np.tile(self.depot_xy, (self.n_uavs, 1))
        self.airborne = np.zeros(self.n_uavs, dtype=bool)
        self.active = np.ones(self.n_uavs, dtype=bool)
        self.storage_mb = np.full(self.n_uavs, float(self.config["storage_mb"]))
        self.battery_left_j = np.full(self.n_uavs, self.battery_j)
        self.routes: list[list[int]] = [[] for _ in range(self.n_uavs)]
        self.route_length_m = np.zeros(self.n_uavs)
        self.energy_flight_j = 0.0
        self.energy_hover_j = 0.0
        self.invalid_actions = 0
        self.conflicts = 0
        self.step_index = 0
        self.current = 0  # sequential mode: the UAV flying now
        self._ended = False

        self._nodes = np.zeros((self.max_devices, 4), dtype=np.float32)
        self._nodes[:n, 0:2] = self.devices_xy / self.area_m
        # An explicit instance may hold more data than data_mb_high: the feature saturates at 1 to stay in its Box.
        self._nodes[:n, 2] = np.minimum(self.data_mb / float(self.config["data_mb_high"]), 1.0)
        self._node_mask = np.zeros(self.max_devices, dtype=np.float32)
        self._node_mask[:n] = 1.0
        self._depot_obs = (self.depot_xy / self.area_m).astype(np.float32)
        self._mask = self._compute_mask()

    def _compute_mask(self) -> np.ndarray:
        """Allowed stops, shape (observed UAVs, max_devices + 1): O(N x M) vectorised.

        Parallel mode: one row per UAV. Sequential mode: the current UAV's row, with the depot rule of the class
        docstring.
        """
        n = self.n_devices
        uavs = np.array([min(self.current, self.n_uavs - 1)]) if self.sequential else np.arange(self.n_uavs)
        mask = np.zeros((len(uavs), self.max_devices + 1), dtype=bool)
        mask[:, 0] = True
        uav_xy, airborne = self.uav_xy[uavs], self.airborne[uavs]
        dist = np.linalg.norm(self.devices_xy[None, :, :] - uav_xy[:, None, :], axis=2)
        outbound = self.model.flight_j(dist) + np.where(airborne, 0.0, self.model.climb_j)[:, None]
        need = outbound + self._hover_j[None, :] + self._home_j[None, :]
        feasible = (
            (~self.collected)[None, :]
            & (self.data_mb[None, :] <= self.storage_mb[uavs, None])
            & (need <= self.battery_left_j[uavs, None])
            & self.active[uavs, None]
        )
        mask[:, 1 : n + 1] = feasible
        if self.sequential and feasible.any():
            mask[0, 0] = bool(airborne[0]) and self.current < self.n_uavs - 1
        return mask

    def action_masks(self) -> np.ndarray:
        """Flattened boolean mask (sb3-contrib ``MaskablePPO`` convention for MultiDiscrete)."""
        return self._mask.reshape(-1).copy()

    def _fly(self, uav: int, target_xy: np.ndarray, landing: bool) -> float:
        if landing and not self.airborne[uav]:
            return 0.0  # never took off: it is already on the depot
        distance = float(np.hypot(*(target_xy - self.uav_xy[uav])))
        climb = self.model.climb_j
        energy = (
            float(self.model.flight_j(distance)) + (0.0 if self.airborne[uav] else climb) + (climb if landing else 0.0)
        )
        self.route_length_m[uav] += distance
        self.uav_xy[uav] = target_xy
        self.battery_left_j[uav] -= energy
        self.energy_flight_j += energy
        self.airborne[uav] = not landing
        return energy

    def _return_home(self, uav: int) -> float:
        energy = self._fly(uav, self.depot_xy, landing=True)
        self.active[uav] = False
        return energy

    def _visit(self, uav: int, device: int) -> float:
        """Fly ``uav`` to ``device``, charge it and collect its data; return the energy."""
        energy = self._fly(uav, self.devices_xy[device], landing=False)
        hover = float(self._hover_j[device])
        self.battery_left_j[uav] -= hover
        self.energy_hover_j += hover
        self.storage_mb[uav] -= self.data_mb[device]
        self.collected[device] = True
        self.routes[uav].append(device)
        return energy + hover

    def _stop_index(self, value: Any) -> int | None:
        """The integer stop an action entry names, or None when it names none (counted as invalid).

        A stop is an integer or an integral real (3.0 names stop 3) in [0, max_devices]. Booleans, complex numbers,
        strings, None, NaN and non-integral reals name no stop: ``int()`` would truncate or parse them.
        """
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            return None
        try:
            stop = int(value)
        except (TypeError, ValueError, OverflowError):
            return None
        return stop if stop == value and 0 <= stop <= self.max_devices else None

    def _step_current_uav(self, action: Any) -> float:
        """Sequential mode: the current UAV takes the action's stop; a return hands over to the next UAV."""
        flat = np.asarray(action).reshape(-1)
        if flat.shape != (1,):
            raise ValueError(f"action must be one stop index (sequential mode), got shape {np.shape(action)}")
        uav = self.current
        stop = self._stop_index(flat[0])
        if stop is None or not self._mask[0, stop]:
            self.invalid_actions += 1
            stop = 0
        if stop:
            return self._visit(uav, stop - 1)
        energy = self._return_home(uav)
        self.current += 1
        return energy

    def _step_all_uavs(self, action: Any) -> float:
        """Parallel mode: every active UAV takes its entry of the action, in index order."""
        action = np.asarray(action).reshape(-1)
        if action.shape != (self.n_uavs,):
            raise ValueError(f"action must have {self.n_uavs} entries (one per UAV), got shape {np.shape(action)}")
        step_energy = 0.0
        claimed: set[int] = set()
        for uav in range(self.n_uavs):
            stop = self._stop_index(action[uav])
            if not self.active[uav]:
                self.invalid_actions += stop != 0
                continue
            if stop is None or not self._mask[uav, stop]:
                self.invalid_actions += 1
                stop = 0
            if stop in claimed:
                self.conflicts += 1
                continue
            if stop == 0:
                step_energy += self._return_home(uav)
                continue
            claimed.add(stop)
            step_energy += self._visit(uav, stop - 1)
        return step_energy

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._instance is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            # Stepping on would charge the uncollected penalty again (or index past the last UAV).
            raise RuntimeError("UavDataCollectionEnv.step: the episode has ended; call reset() before stepping again")
        step_energy = self._step_current_uav(action) if self.sequential else self._step_all_uavs(action)
        all_collected = bool(self.collected.all())
        if all_collected:
            for uav in np.flatnonzero(self.active):
                step_energy += self._return_home(int(uav))
        if self.sequential:
            terminated = all_collected or self.current >= self.n_uavs
        else:
            terminated = all_collected or not self.active.any()
        self.step_index += 1
        self._ended = terminated
        self._mask = self._compute_mask()

        penalty = 0.0
        info: dict[str, Any] = {
            "energy_step_j": step_energy,
            "invalid_actions": self.invalid_actions,
            "conflicts": self.conflicts,
        }
        if terminated:
            uncollected = int((~self.collected).sum())
            penalty = uncollected * self.uncollected_penalty_j
            info.update(self.episode_summary())
        reward = -(step_energy + penalty) / self.reward_scale_j
        return self._observation(), float(reward), terminated, False, info

    def episode_summary(self) -> dict[str, Any]:
        """Energy and feasibility figures of the episode so far (the final ``info``)."""
        energy = self.energy_flight_j + self.energy_hover_j
        uncollected = int((~self.collected).sum())
        return {
            "episode_energy_j": energy,
            # The pre-contract name of the episode total, kept because the planners, training and benchmarks read it.
            "energy_j": energy,
            "energy_wh": energy * WH_PER_J,
            "energy_flight_j": self.energy_flight_j,
            "energy_hover_j": self.energy_hover_j,
            "uncollected": uncollected,
            "penalty_j": uncollected * self.uncollected_penalty_j,
            "invalid_actions": self.invalid_actions,
            "conflicts": self.conflicts,
            "route_lengths_m": self.route_length_m.tolist(),
            "routes": [list(route) for route in self.routes],
            "battery_left_j": self.battery_left_j.tolist(),
            "storage_left_mb": self.storage_mb.tolist(),
        }

    def _observation(self) -> dict[str, np.ndarray]:
        nodes = self._nodes.copy()
        nodes[: self.n_devices, 3] = self.collected
        observed = [min(self.current, self.n_uavs - 1)] if self.sequential else slice(None)
        uav_xy = self.uav_xy[observed]
        uavs = np.empty((len(uav_xy), 5), dtype=np.float32)
        uavs[:, 0:2] = uav_xy / self.area_m
        uavs[:, 2] = self.storage_mb[observed] / float(self.config["storage_mb"])
        uavs[:, 3] = np.clip(self.battery_left_j[observed] / self.battery_j, 0.0, 1.0)
        if self.sequential:
            uavs[:, 4] = max(self.n_uavs - 1 - self.current, 0) / self.n_uavs  # share of the fleet still grounded
        else:
            uavs[:, 4] = self.active
        return {
            "nodes": nodes,
            "node_mask": self._node_mask.copy(),
            "uavs": uavs,
            "depot": self._depot_obs.copy(),
            "step": np.array([self.step_index], dtype=np.float32),
            "action_mask": self._mask.astype(np.float32),
        }

    # ------------------------------------------------------------------ helpers
    def replay_routes(
        self, routes: list[list[int]], instance: dict[str, np.ndarray] | None = None, seed: int | None = None
    ) -> dict[str, Any]:
        """Fly planned routes (device indices per UAV, depot excluded) and return the final ``info``.

        The routes are flown in parallel mode by this env or, for a sequential env, by a parallel twin with the same
        constants (the energy of a plan does not depend on the mode; the sequential depot rule would refuse a plan
        that leaves a UAV on the ground while devices remain). Each UAV takes its next planned device every step and
        returns when its route is done; a planned visit the mask forbids is counted in ``invalid_actions`` and sends
        that UAV home (the rest of its route stays uncollected).
        """
        if self.sequential:
            twin = UavDataCollectionEnv(construction="parallel", **self.config)
            return twin.replay_routes(routes, instance=instance, seed=seed)
        if len(routes) > self.n_uavs:
            raise ValueError(f"routes must have at most n_uavs={self.n_uavs} entries, got {len(routes)}")
        options = None if instance is None else {"instance": instance}
        self.reset(seed=seed, options=options)
        queues = [list(route) for route in routes] + [[] for _ in range(self.n_uavs - len(routes))]
        for route in queues:
            for device in route:
                if not 0 <= int(device) < self.n_devices:
                    raise ValueError(f"route entry must be a device index in [0, {self.n_devices}), got {device}")
        terminated, info = False, {}
        while not terminated:
            action = np.array([queue.pop(0) + 1 if queue and self.active[k] else 0 for k, queue in enumerate(queues)])
            _, _, terminated, _, info = self.step(action)
            for k in range(self.n_uavs):
                if not self.active[k]:
                    queues[k].clear()
        return info

    def _render_figure(self) -> Any:
        from armait_envs.plotting import plot_routes

        return plot_routes(self._instance, self.routes, title=f"step {self.step_index}", uav_xy=self.uav_xy)

    @classmethod
    def _own_row(cls, infos: list[dict[str, Any]]) -> dict[str, Any]:
        return {
            "energy_wh": statistics.mean(info["energy_wh"] for info in infos),
            "flight_wh": statistics.mean(info["energy_flight_j"] for info in infos) / 3600.0,
            "hover_wh": statistics.mean(info["energy_hover_j"] for info in infos) / 3600.0,
            "uncollected": statistics.mean(info["uncollected"] for info in infos),
            "invalid_actions": statistics.mean(info["invalid_actions"] for info in infos),
        }
