"""``MecVecEnv``: many UAV-MEC episodes (displacement actions) stepped in one numpy call.

An SB3 :class:`~stable_baselines3.common.vec_env.VecEnv` with the semantics of ``DummyVecEnv`` over
``DisplacementActions(UavMecEnv(...))`` (:mod:`armait_envs.mec_actions`): the same seeds give the same instances, and
the same actions give the same observations, rewards and episode figures (tests/test_mec_batched.py compares them step
by step). Moves, the slot costs of eqs. (10)-(19), (27)-(28) and the greedy matching (Algorithm 3,
:func:`armait_envs.mec_matching.greedy_matching_batch`) run on arrays of shape (n_envs, N, M), so T-GRPO rounds of
hundreds of episodes are cheap to collect. A finished env resets itself and reports ``terminal_observation`` and
Monitor's ``episode`` entry.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from armait_envs.batched import MAX_ENVS, SharedConfigVecEnv
from armait_envs.mec import BOUNDARY_TOLERANCE_M, UavMecEnv
from armait_envs.mec_actions import displacement_moves
from armait_envs.mec_matching import greedy_matching_batch
from armait_envs.mec_model import BITS_PER_KB, horizontal_distance, propulsion_power, slot_costs
from armait_envs.params import MAX_VEC_CELLS


class MecVecEnv(SharedConfigVecEnv):
    """``n_envs`` MEC episodes of one configuration with displacement actions ``Box([-1, 1], (M, 2))``.

    :param n_envs: number of sub-envs
    :param shared_state_group: ``None`` (default): every sub-env flies its own episode. ``G``: consecutive blocks of
        G sub-envs (T-GRPO's groups, reset with one seed) share one state at every slot: each member applies its own
        action to the group's state and gets its own reward, then every member continues from the state member 0
        reached (its episode figures are member 0's). A group then holds G actions taken in one state at every slot,
        so a per-slot group baseline compares actions, not the states earlier noise led to (docs/mec.md)
    :param env_kwargs: ``UavMecEnv`` arguments; ``matching`` must be ``"greedy"`` (the one batched solver), and
        explicit instances must have the configuration's ``n_ues``
    """

    def __init__(self, n_envs: int, shared_state_group: int | None = None, **env_kwargs: Any) -> None:
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or not 1 <= n_envs <= MAX_ENVS:
            raise ValueError(f"n_envs must be an integer in [1, {MAX_ENVS}], got {n_envs!r}")
        if shared_state_group is not None and (
            isinstance(shared_state_group, bool)
            or not isinstance(shared_state_group, (int, np.integer))
            or shared_state_group < 1
            or n_envs % shared_state_group
        ):
            raise ValueError(
                f"shared_state_group must be None or a positive divisor of n_envs={n_envs}, got {shared_state_group!r}"
            )
        self.shared_state_group = shared_state_group
        if env_kwargs.get("matching", "greedy") != "greedy":
            raise ValueError(f"MecVecEnv batches the greedy matching only, got matching={env_kwargs['matching']!r}")
        self.template = t = UavMecEnv(**env_kwargs)
        if n_envs * t.max_ues * t.n_uavs > MAX_VEC_CELLS:
            raise ValueError(
                f"n_envs={n_envs} x max_ues={t.max_ues} x n_uavs={t.n_uavs} exceeds the MecVecEnv bound of "
                f"{MAX_VEC_CELLS} cells: use fewer sub-envs"
            )
        action_space = spaces.Box(-1.0, 1.0, shape=t.action_space.shape, dtype=np.float32)
        super().__init__(int(n_envs), t.observation_space, action_space)
        self.render_mode = None
        b, n, m = self.num_envs, t.n_ues, t.n_uavs
        self.n_ues, self.n_uavs, self.n_slots = n, m, t.n_slots
        self._propulsion = dict(t._propulsion)
        self._cost_kwargs = {
            "coverage_radius": t.coverage_radius,
            "altitude": t.altitude,
            "bandwidth": t.bandwidth,
            "tx_power": t.tx_power,
            "alpha": t.alpha,
            "t_max": t.t_max,
            "kappa": t.kappa,
            "cpu_exponent": t.cpu_exponent,
            "f_max": t.f_max,
        }
        self._rngs: list[np.random.Generator | None] = [None] * b
        self.ue_xy = np.zeros((b, n, 2))
        self.uav_xy = np.zeros((b, m, 2))
        self.uav_energy = np.zeros((b, m))
        self.task_kb = np.zeros((b, t.n_slots, n))
        self.task_cycles = np.zeros((b, t.n_slots, n))
        self.covered = np.zeros((b, n), dtype=bool)
        self.slot = np.zeros(b, dtype=np.int64)
        self.totals = {key: np.zeros(b) for key in ("energy_j", "energy_local_j", "energy_offload_j", "all_local")}
        self.counts = {key: np.zeros(b, dtype=np.int64) for key in ("n_offloaded", "n_local", "stops")}
        self.episode_return = np.zeros(b)
        self.episode_start = np.zeros(b)
        self._actions = np.zeros((b, m, 2))

    # ------------------------------------------------------------------ instances
    def _load(self, i: int, seed: int | None, options: dict[str, Any] | None) -> None:
        """Reset sub-env ``i`` as ``UavMecEnv.reset(seed=seed, options=options)`` would."""
        instance, given = self._instance(i, seed, options)
        if given and len(instance["ue_xy"]) != self.n_ues:
            raise ValueError(
                f"MecVecEnv instances must have n_ues={self.n_ues} UEs, got {len(instance['ue_xy'])} in "
                "options['instance']['ue_xy']"
            )
        self.ue_xy[i] = instance["ue_xy"]
        self.uav_xy[i] = instance["uav_xy"]
        self.task_kb[i] = instance["task_kb"]
        self.task_cycles[i] = instance["task_cycles"]
        self.uav_energy[i] = self.template.uav_energy_max
        self.covered[i] = (horizontal_distance(self.ue_xy[i], self.uav_xy[i]) <= self.template.coverage_radius).any(1)
        self.slot[i] = 0
        for values in (*self.totals.values(), *self.counts.values()):
            values[i] = 0
        self.episode_return[i] = 0.0
        self.episode_start[i] = time.time()

    def reset(self) -> dict[str, np.ndarray]:
        for i in range(self.num_envs):
            self._load(i, self._seeds[i], self._options[i])
            self.reset_infos[i] = {"uav_xy": self.uav_xy[i].copy()}
        self._reset_seeds()
        self._reset_options()
        return self._observations(np.arange(self.num_envs))

    # ------------------------------------------------------------------ dynamics
    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, *self.action_space.shape)
        if not np.isfinite(actions).all():
            row = int(np.flatnonzero(~np.isfinite(actions).reshape(self.num_envs, -1).all(axis=1))[0])
            raise ValueError(f"actions must be finite, got {actions[row].tolist()} for sub-env {row}")
        self._actions = actions

    def _moved(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where every sub-env's UAVs end after ``actions`` (UavMecEnv._move after the geofenced displacement of
        :mod:`armait_envs.mec_actions`), the distance each flew, and which moves the geofence stopped; no state
        changes."""
        t = self.template
        polar, stopped = displacement_moves(actions, self.uav_xy, t.d_max, t.area)
        heading, distance = np.clip(polar, t._action_low, t._action_high).transpose(2, 0, 1)
        target = self.uav_xy + distance[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        inside = ((target >= -BOUNDARY_TOLERANCE_M) & (target <= t.area + BOUNDARY_TOLERANCE_M)).all(axis=-1)
        return (
            np.where(inside[..., None], np.clip(target, 0.0, t.area), self.uav_xy),
            np.where(inside, distance, 0.0),
            stopped,
        )

    def _move(self) -> None:
        t = self.template
        self.uav_xy, distance, stopped = self._moved(self._actions)
        power = propulsion_power(distance / t.t_max, **self._propulsion)  # eqs. (9), (51)
        self.uav_energy = np.maximum(self.uav_energy - power * t.t_max, 0.0)  # eq. (52)
        self.counts["stops"] += stopped.sum(axis=1)

    def _slot_costs(self, uav_xy: np.ndarray) -> tuple[Any, np.ndarray]:
        """The coming slot's costs (eqs. (10)-(19)) with the UAVs at ``uav_xy``, and the greedy matching of them."""
        rows = np.arange(self.num_envs)
        slot = np.minimum(self.slot, self.n_slots - 1)
        costs = slot_costs(
            horizontal_distance(self.ue_xy, uav_xy),
            self.task_kb[rows, slot] * BITS_PER_KB,
            self.task_cycles[rows, slot],
            **self._cost_kwargs,
        )
        return costs, greedy_matching_batch(costs, self.template.v_max, self.template.f_max)

    def price(self, actions: np.ndarray) -> np.ndarray:
        """Every sub-env's UE energy of the coming slot (J) if it took ``actions`` (n_envs, M, 2): what
        :meth:`step` would charge, with no state changed (a search compares moves with it)."""
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, *self.action_space.shape)
        costs, assignment = self._slot_costs(self._moved(actions)[0])
        return costs.energies(assignment).sum(axis=1)

    def step_wait(self) -> VecEnvStepReturn:
        rows = np.arange(self.num_envs)
        self._move()
        costs, assignment = self._slot_costs(self.uav_xy)
        energy = costs.energies(assignment)
        offloaded = assignment >= 0
        energy_offload = np.where(offloaded, energy, 0.0).sum(axis=1)
        energy_local = np.where(offloaded, 0.0, energy).sum(axis=1)
        slot_energy = energy_local + energy_offload
        rewards = -slot_energy / self.template.reward_scale  # eq. (40), scaled; the geofence leaves p unpaid
        n_offloaded = offloaded.sum(axis=1)
        self.totals["energy_j"] += slot_energy
        self.totals["energy_local_j"] += energy_local
        self.totals["energy_offload_j"] += energy_offload
        self.totals["all_local"] += costs.energy_local.sum(axis=1)
        self.counts["n_offloaded"] += n_offloaded
        self.counts["n_local"] += self.n_ues - n_offloaded
        self.covered = costs.covered.any(axis=2)
        self.episode_return += rewards
        if self.shared_state_group is not None:
            self._share_leader_state()
        self.slot += 1
        terminated = self.slot >= self.n_slots
        infos: list[dict[str, Any]] = [{"energy_step_j": float(e)} for e in slot_energy]
        done_rows = np.flatnonzero(terminated)
        if done_rows.size:
            terminal = self._observations(done_rows)
            for j, i in enumerate(done_rows.tolist()):
                infos[i].update(self.episode_summary(i))
                infos[i]["terminal_observation"] = {key: value[j] for key, value in terminal.items()}
                infos[i]["episode"] = {
                    "r": round(float(self.episode_return[i]), 6),
                    "l": int(self.slot[i]),
                    "t": round(time.time() - self.episode_start[i], 6),
                }
                self._load(i, None, None)
                self.reset_infos[i] = {"uav_xy": self.uav_xy[i].copy()}
        return self._observations(rows), rewards.astype(np.float32), terminated.copy(), infos

    def _share_leader_state(self) -> None:
        """Give every member of a shared-state group the state (and the episode so far) of its member 0."""
        leader = np.repeat(np.arange(0, self.num_envs, self.shared_state_group), self.shared_state_group)
        for name in ("uav_xy", "uav_energy", "covered", "slot", "episode_return"):
            setattr(self, name, getattr(self, name)[leader])
        for table in (self.totals, self.counts):
            for key in table:
                table[key] = table[key][leader]

    def episode_summary(self, i: int) -> dict[str, Any]:
        """Sub-env ``i``'s final ``info`` figures (the episode keys of ``DisplacementActions(UavMecEnv)``)."""
        energy = float(self.totals["energy_j"][i])
        return {
            "episode_energy_j": energy,
            "episode_energy_local_j": float(self.totals["energy_local_j"][i]),
            "episode_energy_offload_j": float(self.totals["energy_offload_j"][i]),
            "episode_n_offloaded": int(self.counts["n_offloaded"][i]),
            "episode_n_local": int(self.counts["n_local"][i]),
            "episode_boundary_violations": 0,
            "episode_boundary_stops": int(self.counts["stops"][i]),
            "episode_all_local_energy_j": float(self.totals["all_local"][i]),
            "episode_energy_per_ue_slot_j": energy / (self.n_ues * self.n_slots),
        }

    def _observations(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """``UavMecEnv._observation`` of sub-envs ``rows``."""
        t = self.template
        n, k = len(rows), self.n_ues
        nodes = np.zeros((n, t.max_ues, 5), dtype=np.float32)
        nodes[:, :k, :2] = self.ue_xy[rows] / t.area
        slot = self.slot[rows]
        playing = slot < self.n_slots
        index = np.minimum(slot, self.n_slots - 1)
        nodes[:, :k, 2] = np.where(playing[:, None], self.task_kb[rows, index] / t._kb_norm, 0.0)
        nodes[:, :k, 3] = np.where(playing[:, None], self.task_cycles[rows, index] / t._cycles_norm, 0.0)
        nodes[:, :k, 4] = self.covered[rows]
        uavs = np.empty((n, self.n_uavs, 3), dtype=np.float32)
        uavs[..., :2] = self.uav_xy[rows] / t.area
        uavs[..., 2] = self.uav_energy[rows] / t.uav_energy_max
        node_mask = np.zeros((n, t.max_ues), dtype=np.float32)
        node_mask[:, :k] = 1.0
        return {"nodes": nodes, "node_mask": node_mask, "uavs": uavs, "step": slot[:, None].astype(np.float32)}
