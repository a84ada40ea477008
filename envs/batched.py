"""``DataCollectionVecEnv``: many sequential-construction data-collection envs stepped in one numpy call.

An SB3 :class:`~stable_baselines3.common.vec_env.VecEnv` with the semantics of ``DummyVecEnv`` over
``Monitor(UavDataCollectionEnv(construction="sequential", ...))``: the same seeds give the same instances, the same
actions give bit-identical observations, rewards and final ``info`` (tests/test_batched_env.py checks it), and a
finished env resets itself and reports ``terminal_observation`` and Monitor's ``episode`` entry. Where a Python loop
over sub-envs pays about 0.25 ms per env step (mask, observation dict, wrappers, info copies), this pays a few
microseconds, so T-GRPO rounds of hundreds of rollouts are cheap to collect.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from armait_envs.contract import OPTION_KEYS
from armait_envs.data_collection import WH_PER_J, UavDataCollectionEnv, dihedral_instance
from armait_envs.params import MAX_VEC_CELLS, MAX_VEC_ENVS, check_keys

#: Most sub-envs one batch holds (its arrays are n_envs x max_devices); the bound lives in :mod:`armait_envs.params`.
MAX_ENVS = MAX_VEC_ENVS


class SharedConfigVecEnv(VecEnv):
    """The VecEnv plumbing of batched envs whose sub-envs share one configuration, held by ``self.template`` (an
    instance of the single env): attributes are read from it, and none can be set per sub-env."""

    template: gym.Env

    def close(self) -> None:
        return None

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs

    def _instance(self, i: int, seed: int | None, options: dict[str, Any] | None) -> tuple[dict[str, Any], bool]:
        """The instance sub-env ``i`` resets to, picked as the template env's ``reset(seed=seed, options=options)``
        picks it (``self._rngs[i]`` reseeded when ``seed`` is given), and whether the options gave it."""
        options = options or {}
        check_keys("option", options, OPTION_KEYS)
        if seed is not None or self._rngs[i] is None:
            self._rngs[i] = seeding.np_random(seed)[0]
        if options.get("instance") is not None:
            return self.template.validate_instance(options["instance"]), True
        return self.template._draw_instance(self._rngs[i]), False

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = None if attr_name == "spec" else getattr(self.template, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"{type(self).__name__} shares one configuration; cannot set {attr_name!r} per sub-env")

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        raise AttributeError(f"{type(self).__name__} has no per-sub-env method {method_name!r}")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]


class DataCollectionVecEnv(SharedConfigVecEnv):
    """``n_envs`` sequential data-collection envs with one configuration, as arrays of shape (n_envs, ...).

    :param n_envs: number of sub-envs
    :param symmetries: per sub-env, the symmetry of the square (:func:`armait_envs.data_collection.dihedral`, 0-7) under
        which it sees every instance it loads (``None``: none). Sub-envs reset with one seed then hold the same
        instance in different coordinates, with the same distances, devices and energies: T-GRPO groups whose
        members see different symmetries (Sym-NCO's and POMO's augmentation, at training time)
    :param env_kwargs: ``UavDataCollectionEnv`` arguments (``construction`` must be absent or "sequential")
    """

    def __init__(self, n_envs: int, symmetries: Sequence[int] | None = None, **env_kwargs: Any) -> None:
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or not 1 <= n_envs <= MAX_ENVS:
            raise ValueError(f"n_envs must be an integer in [1, {MAX_ENVS}], got {n_envs!r}")
        if symmetries is None:
            symmetries = [0] * int(n_envs)
        symmetries = list(symmetries)
        if len(symmetries) != n_envs or not all(isinstance(k, (int, np.integer)) and 0 <= k < 8 for k in symmetries):
            raise ValueError(f"symmetries must be {n_envs} integers in [0, 8), one per sub-env, got {symmetries!r}")
        self.symmetries = [int(k) for k in symmetries]
        if env_kwargs.get("construction", "sequential") != "sequential":
            raise ValueError(
                f"DataCollectionVecEnv is sequential only, got construction={env_kwargs['construction']!r}"
            )
        env_kwargs.pop("construction", None)
        self.template = UavDataCollectionEnv(construction="sequential", **env_kwargs)
        if n_envs * self.template.max_devices > MAX_VEC_CELLS:
            raise ValueError(
                f"n_envs={n_envs} x max_devices={self.template.max_devices} = {n_envs * self.template.max_devices} "
                f"cells exceeds the DataCollectionVecEnv bound of {MAX_VEC_CELLS}: use fewer sub-envs or devices"
            )
        super().__init__(int(n_envs), self.template.observation_space, self.template.action_space)
        self.render_mode = None
        t = self.template
        self.n_uavs, self.max_devices, self.model = t.n_uavs, t.max_devices, t.model
        self.storage_mb = float(t.config["storage_mb"])
        self.data_high = float(t.config["data_mb_high"])
        b, n, m = self.num_envs, self.max_devices, self.n_uavs
        self._rngs: list[np.random.Generator | None] = [None] * b
        self.devices_xy = np.zeros((b, n, 2))
        self.data_mb = np.ones((b, n))
        self.data_feature = np.zeros((b, n), dtype=np.float32)  # the observed data column, fixed per episode
        self.exists = np.zeros((b, n), dtype=bool)
        self.depot_xy = np.zeros((b, 2))
        self.hover_j = np.zeros((b, n))
        self.home_j = np.zeros((b, n))
        self.collected = np.zeros((b, n), dtype=bool)
        self.uav_xy = np.zeros((b, m, 2))
        self.airborne = np.zeros((b, m), dtype=bool)
        self.active = np.zeros((b, m), dtype=bool)
        self.storage_left = np.zeros((b, m))
        self.battery_left = np.zeros((b, m))
        self.route_length = np.zeros((b, m))
        self.current = np.zeros(b, dtype=np.int64)
        self.step_index = np.zeros(b, dtype=np.int64)
        self.energy_flight = np.zeros(b)
        self.energy_hover = np.zeros(b)
        self.invalid = np.zeros(b, dtype=np.int64)
        self.routes: list[list[list[int]]] = [[[] for _ in range(m)] for _ in range(b)]
        self.episode_return = np.zeros(b)
        self.episode_start = np.zeros(b)
        self.mask = np.zeros((b, n + 1), dtype=bool)
        self._actions = np.zeros(b, dtype=np.int64)
        self._action_ok = np.ones(b, dtype=bool)
        self._was_reset = False

    # ------------------------------------------------------------------ instances
    def _load(self, i: int, seed: int | None, options: dict[str, Any] | None) -> None:
        """Reset sub-env ``i`` as ``UavDataCollectionEnv.reset(seed=seed, options=options)`` would."""
        instance, _ = self._instance(i, seed, options)
        instance = dihedral_instance(instance, self.template.area_m, self.symmetries[i])
        k = len(instance["data_mb"])
        model = self.model
        self.devices_xy[i] = 0.0
        self.devices_xy[i, :k] = instance["devices_xy"]
        self.data_mb[i] = 1.0
        self.data_mb[i, :k] = instance["data_mb"]
        self.data_feature[i] = 0.0
        # As the single env: data above data_mb_high saturates at 1, so the observation stays in its Box.
        self.data_feature[i, :k] = np.minimum(instance["data_mb"] / self.data_high, 1.0)
        self.exists[i] = False
        self.exists[i, :k] = True
        self.depot_xy[i] = instance["depot_xy"]
        self.hover_j[i] = 0.0
        self.hover_j[i, :k] = model.hover_j(instance["data_mb"])
        home = np.linalg.norm(instance["devices_xy"] - instance["depot_xy"], axis=1)
        self.home_j[i] = 0.0
        self.home_j[i, :k] = model.flight_j(home) + model.climb_j
        self.collected[i] = False
        self.uav_xy[i] = instance["depot_xy"]
        self.airborne[i] = False
        self.active[i] = True
        self.storage_left[i] = self.storage_mb
        self.battery_left[i] = self.template.battery_j
        self.route_length[i] = 0.0
        self.current[i] = 0
        self.step_index[i] = 0
        self.energy_flight[i] = 0.0
        self.energy_hover[i] = 0.0
        self.invalid[i] = 0
        self.routes[i] = [[] for _ in range(self.n_uavs)]
        self.episode_return[i] = 0.0
        self.episode_start[i] = time.time()

    def reset(self) -> dict[str, np.ndarray]:
        for i in range(self.num_envs):
            self._load(i, self._seeds[i], self._options[i])
            self.reset_infos[i] = {"n_devices": int(self.exists[i].sum())}
        self._reset_seeds()
        self._reset_options()
        self._was_reset = True
        rows = np.arange(self.num_envs)
        self._compute_mask(rows)
        return self._observations(rows)

    # ------------------------------------------------------------------ dynamics
    def _compute_mask(self, rows: np.ndarray) -> None:
        """The current UAV's allowed stops in ``rows``, as ``UavDataCollectionEnv._compute_mask`` (same formulas)."""
        k = np.minimum(self.current[rows], self.n_uavs - 1)
        uav_xy = self.uav_xy[rows, k]
        airborne = self.airborne[rows, k]
        dist = np.linalg.norm(self.devices_xy[rows] - uav_xy[:, None, :], axis=2)
        outbound = self.model.flight_j(dist) + np.where(airborne, 0.0, self.model.climb_j)[:, None]
        need = outbound + self.hover_j[rows] + self.home_j[rows]
        feasible = (
            self.exists[rows]
            & ~self.collected[rows]
            & (self.data_mb[rows] <= self.storage_left[rows, k][:, None])
            & (need <= self.battery_left[rows, k][:, None])
            & self.active[rows, k][:, None]
        )
        any_feasible = feasible.any(axis=1)
        self.mask[rows, 1:] = feasible
        self.mask[rows, 0] = ~any_feasible | (airborne & (self.current[rows] < self.n_uavs - 1))

    def _fly(self, rows: np.ndarray, uavs: np.ndarray, target_xy: np.ndarray, landing: bool) -> np.ndarray:
        """Fly ``uavs`` of ``rows`` to ``target_xy`` (as ``UavDataCollectionEnv._fly``); return the energies."""
        airborne = self.airborne[rows, uavs]
        delta = target_xy - self.uav_xy[rows, uavs]
        distance = np.hypot(delta[:, 0], delta[:, 1])
        climb = self.model.climb_j
        energy = self.model.flight_j(distance) + np.where(airborne, 0.0, climb) + (climb if landing else 0.0)
        if landing:  # a UAV that never took off is already on the depot
            distance = np.where(airborne, distance, 0.0)
            energy = np.where(airborne, energy, 0.0)
        self.route_length[rows, uavs] += distance
        self.uav_xy[rows, uavs] = target_xy
        self.battery_left[rows, uavs] -= energy
        self.energy_flight[rows] += energy
        self.airborne[rows, uavs] = not landing
        return energy

    def step_async(self, actions: np.ndarray) -> None:
        if not self._was_reset:
            # The zero-filled state would "finish" every sub-env at once; Monitor refuses this step too.
            raise RuntimeError("DataCollectionVecEnv.step: call reset() before the first step")
        raw = np.asarray(actions).reshape(-1)
        if raw.shape != (self.num_envs,):
            raise ValueError(f"actions must hold one stop per sub-env ({self.num_envs}), got shape {np.shape(actions)}")
        if raw.dtype.kind in "iu":
            ok = (raw >= 0) & (raw <= self.max_devices)
            stops = np.where(ok, raw, 0).astype(np.int64)
        else:  # as the single env: a value that is not exactly an integer stop is invalid
            stops = np.zeros(self.num_envs, dtype=np.int64)
            ok = np.zeros(self.num_envs, dtype=bool)
            for i, value in enumerate(raw):
                stop = self.template._stop_index(value)
                ok[i] = stop is not None
                stops[i] = 0 if stop is None else stop
        self._actions, self._action_ok = stops, ok

    def step_wait(self) -> VecEnvStepReturn:
        b = self.num_envs
        rows = np.arange(b)
        stops = self._actions
        allowed = self._action_ok & self.mask[rows, stops]
        self.invalid += ~allowed
        stops = np.where(allowed, stops, 0)
        energy = np.zeros(b)
        uav = self.current.copy()

        visit = np.flatnonzero(stops > 0)
        if visit.size:
            k, device = uav[visit], stops[visit] - 1
            fly = self._fly(visit, k, self.devices_xy[visit, device], landing=False)
            hover = self.hover_j[visit, device]
            self.battery_left[visit, k] -= hover
            self.energy_hover[visit] += hover
            self.storage_left[visit, k] -= self.data_mb[visit, device]
            self.collected[visit, device] = True
            for i, u, d in zip(visit.tolist(), k.tolist(), device.tolist(), strict=True):
                self.routes[i][u].append(d)
            energy[visit] = fly + hover
        home = np.flatnonzero(stops == 0)
        if home.size:
            energy[home] = self._fly(home, uav[home], self.depot_xy[home], landing=True)
            self.active[home, uav[home]] = False
            self.current[home] += 1
        all_collected = ~(self.exists & ~self.collected).any(axis=1)
        finishing = np.flatnonzero(all_collected & self.active.any(axis=1))
        if finishing.size:
            # Every device is served: the current UAV flies home, the grounded ones stay (their landing costs 0).
            k = np.minimum(self.current[finishing], self.n_uavs - 1)
            energy[finishing] += self._fly(finishing, k, self.depot_xy[finishing], landing=True)
            self.active[finishing] = False
        terminated = all_collected | (self.current >= self.n_uavs)
        self.step_index += 1

        uncollected = (self.exists & ~self.collected).sum(axis=1)
        penalty = np.where(terminated, uncollected * self.template.uncollected_penalty_j, 0.0)
        rewards = -(energy + penalty) / self.template.reward_scale_j
        self.episode_return += rewards
        infos: list[dict[str, Any]] = [
            {
                "energy_step_j": float(energy[i]),
                "invalid_actions": int(self.invalid[i]),
                "conflicts": 0,
                "TimeLimit.truncated": False,
            }
            for i in rows
        ]
        done_rows = np.flatnonzero(terminated)
        live = np.flatnonzero(~terminated)
        if live.size:
            self._compute_mask(live)
        if done_rows.size:
            self._compute_mask(done_rows)  # the terminal observation's mask, as the single env computes it
            terminal = self._observations(done_rows)
            for j, i in enumerate(done_rows.tolist()):
                info = infos[i]
                info.update(self.episode_summary(i))
                info["terminal_observation"] = {key: value[j] for key, value in terminal.items()}
                info["episode"] = {
                    "r": round(float(self.episode_return[i]), 6),
                    "l": int(self.step_index[i]),
                    "t": round(time.time() - self.episode_start[i], 6),
                }
                self._load(i, None, None)
                self.reset_infos[i] = {"n_devices": int(self.exists[i].sum())}
            self._compute_mask(done_rows)
        return self._observations(rows), rewards.astype(np.float32), terminated.copy(), infos

    def episode_summary(self, i: int) -> dict[str, Any]:
        """Sub-env ``i``'s final ``info`` figures (as ``UavDataCollectionEnv.episode_summary``)."""
        energy = float(self.energy_flight[i] + self.energy_hover[i])
        uncollected = int((self.exists[i] & ~self.collected[i]).sum())
        return {
            "episode_energy_j": energy,
            "energy_j": energy,
            "energy_wh": energy * WH_PER_J,
            "energy_flight_j": float(self.energy_flight[i]),
            "energy_hover_j": float(self.energy_hover[i]),
            "uncollected": uncollected,
            "penalty_j": uncollected * self.template.uncollected_penalty_j,
            "invalid_actions": int(self.invalid[i]),
            "conflicts": 0,
            "route_lengths_m": self.route_length[i].tolist(),
            "routes": [list(route) for route in self.routes[i]],
            "battery_left_j": self.battery_left[i].tolist(),
            "storage_left_mb": self.storage_left[i].tolist(),
        }

    def _observations(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        area = self.template.area_m
        n = len(rows)
        nodes = np.zeros((n, self.max_devices, 4), dtype=np.float32)
        exists = self.exists[rows]
        nodes[..., 0:2] = (self.devices_xy[rows] / area).astype(np.float32)
        nodes[..., 2] = self.data_feature[rows]
        nodes[..., 3] = self.collected[rows]
        nodes[~exists] = 0.0
        k = np.minimum(self.current[rows], self.n_uavs - 1)
        uavs = np.empty((n, 1, 5), dtype=np.float32)
        uavs[:, 0, 0:2] = self.uav_xy[rows, k] / area
        uavs[:, 0, 2] = self.storage_left[rows, k] / self.storage_mb
        uavs[:, 0, 3] = np.clip(self.battery_left[rows, k] / self.template.battery_j, 0.0, 1.0)
        uavs[:, 0, 4] = np.maximum(self.n_uavs - 1 - self.current[rows], 0) / self.n_uavs
        return {
            "nodes": nodes,
            "node_mask": exists.astype(np.float32),
            "uavs": uavs,
            "depot": (self.depot_xy[rows] / area).astype(np.float32),
            "step": self.step_index[rows, None].astype(np.float32),
            "action_mask": self.mask[rows, None, :].astype(np.float32),
        }

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        if method_name == "action_masks":
            return [self.mask[i].copy() for i in self._indices(indices)]
        return super().env_method(method_name, *method_args, indices=indices, **method_kwargs)
