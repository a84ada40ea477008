"""``armait/UavMec-v0``: continuous multi-UAV trajectory control for UAV-assisted mobile edge computing.

Case Study 1 of the ARMAIT paper (Sec. IV, Table I), built on the system model of L. Wang et al., "Deep
Reinforcement Learning Based Dynamic Trajectory Control for UAV-Assisted Mobile Edge Computing", IEEE TMC 21(10),
2021. Equation numbers below are that paper's (summarised in docs/mec.md); the physics lives
in :mod:`armait_envs.mec_model`, the association solvers in :mod:`armait_envs.mec_matching`.
"""

from __future__ import annotations

import math
import statistics
from typing import Any

import numpy as np
from gymnasium import spaces

from armait_envs.contract import ArmaitEnv
from armait_envs.mec_matching import MATCHINGS
from armait_envs.mec_model import (
    BITS_PER_KB,
    PROPULSION_KEYS,
    channel_gain_to_noise,
    check_finite_model,
    dbm_to_watt,
    expected_local_energy,
    horizontal_distance,
    local_energy,
    propulsion_power,
    slot_costs,
)
from armait_envs.params import MAX_SLOTS, MAX_UAVS, MAX_UES, Param, instance_arrays, real_array, resolve_params

INSTANCE_KEYS = ("ue_xy", "uav_xy", "task_kb", "task_cycles")
BOUNDARY_TOLERANCE_M = 1e-3
"""Moves overshooting the area by less than this (float32 action rounding is ~4e-6 m) are applied, then clipped."""


class UavMecEnv(ArmaitEnv):
    """M UAVs fly over N static UEs; every slot each UE's new task is offloaded to a UAV in range or run locally.

    **Slot t** (``step``): (1) each UAV j applies its move (heading, distance), eqs. (5)-(9); (2) the chosen
    matching solver associates this slot's tasks with the UAVs at their new positions under the coverage (eq. 12),
    V^max (eq. 3), deadline (eq. 22) and f^max (eq. 23) constraints; (3) each UE pays E^Tr (eq. 17) if it offloads,
    else E^L = k F^3 / (T^max)^2 (eqs. 19, 28); (4) reward = eq. (40) / ``reward_scale``.

    **Observation** (a ``Dict`` of float32 ``Box`` arrays, ``docs/conventions.md``):

    - ``nodes`` (max_ues, 5): ``[x / X^max, y / Y^max, D / task_kb_high, F / task_cycles_high, covered]`` for the
      task the UE will generate in the next slot to be played; ``covered`` = within R^max of some UAV now.
      Padding rows (``max_ues > n_ues``) are zero.
    - ``node_mask`` (max_ues,), ``uavs`` (n_uavs, 3): ``[x / X^max, y / Y^max, e_j / e^max]``, ``step`` (1,).

    **Action**: ``Box(low=[-pi, 0], high=[pi, d_max], shape=(n_uavs, 2))``, heading in radians and distance in
    metres; zeros hover in place.

    **Assumptions** (where the paper is silent or we deviate):

    1. 1 KB = 8 * 1024 bits; D ~ U[task_kb_low, task_kb_high] KB and F ~ U[task_cycles_low, task_cycles_high]
       cycles, continuous, i.i.d. over UEs and slots, one task per UE per slot (eq. 1).
    2. UEs are static and uniform over the area; UAV take-off points are uniform over the area. Both are redrawn
       each episode from the reset seed. ``reset(options={"instance": {...}})`` fixes them and the task trace:
       ``ue_xy`` (N, 2) and ``uav_xy`` (M, 2) in metres, ``task_kb`` and ``task_cycles`` (n_slots, N), with any
       1 <= N <= ``max_ues`` (``n_ues`` is the N of random instances; ``env.n_ues`` is the current episode's).
    3. Headings are in [-pi, pi] (the paper writes [0, 2 pi], the same directions). Actions outside the Box are
       clipped to it; a non-finite, complex, boolean or text action raises ``ValueError``. Constants whose
       combination overflows (a local energy, rate, reward or propulsion power that is not finite) raise
       ``ValueError`` naming them at construction (:func:`armait_envs.mec_model.check_finite_model`), an instance whose
       tasks overflow at ``reset``, and a slot whose reward is not finite at ``step``. Counts are bounded by
       ``armait_envs.params.MAX_UES``, ``MAX_UAVS`` and ``MAX_SLOTS``.
    4. A move that would leave [0, X^max] x [0, Y^max] (eqs. 7-8) is not applied: the UAV hovers for that slot,
       the violation is counted, and eq. (40)'s penalty p is charged once in any slot with a violation (the
       paper only gives p; rejecting the move follows its TCCN companion paper). Overshoots below 1 mm (float32
       rounding of the action) are applied and clipped onto the boundary.
    5. Fixed altitude Z; coverage radius R^max = Z tan(theta^max) (eq. 11); no UAV-UAV collision constraint
       (the TMC paper's 2-D model has none).
    6. Offloading uses the deadline-tight UAV CPU share f^C = F / (T^max - D / r) (eq. 27); result download and
       the UAVs' computing energy are ignored; the local CPU is uncapped with f^L = F / T^max (eq. 28).
    7. The objective counts only UE energy (eq. 24). The UAVs' remaining energy e_j (observed as a fraction of
       e^max) follows the rotary-wing propulsion power of the paper's 3-D extension (eq. 51) in level flight at
       v = d / T^max; it is clipped at 0 and never constrains flight (with the defaults it cannot run out:
       about 10 kJ of 1e6 J over 60 slots).
    8. Rewards: eq. (40) is z(t) = -sum_i E_i(t) - p; we return z(t) / reward_scale. By default reward_scale is
       the episode's N times the mean local energy of one task (22,220 J at the defaults), so an all-local slot
       scores about -1.
    9. Fixed horizon: the episode ends with ``terminated=True`` after ``n_slots`` slots (``truncated`` is never
       set). The final observation shows D = F = 0 (no task follows).
    10. Energy scale: with the paper's F range local execution dominates (0.8 J to 800 J per task, against about
        1e-4 J to offload one), so all-local over 100 UEs and 60 slots is about 1.3e6 J, far above the
        paper's figures; F's range is configurable and ``info`` also reports energy per UE per slot.

    **info** of every ``step``: ``energy_step_j``, ``energy_local_j``, ``energy_offload_j`` (this slot's UE energy),
    ``n_offloaded``, ``n_local``, ``boundary_violations``, ``uav_xy`` (metres, after the move). The final step adds
    ``episode_energy_j``, ``episode_energy_local_j``, ``episode_energy_offload_j``, ``episode_n_offloaded``,
    ``episode_n_local``, ``episode_boundary_violations``, ``episode_energy_per_ue_slot_j`` and
    ``episode_all_local_energy_j`` (what the same task trace costs with no offloading). The shared contract
    (``sample_instance``, ``reset`` options, these energy keys, ``render``, result rows) is
    :class:`armait_envs.contract.ArmaitEnv`'s.

    The scalar constructor arguments are declared once, with units, ranges and sources, in :attr:`PARAMS` (the
    table in ``docs/mec.md``), and taken as keywords; defaults are the paper's values.

    :param matching: association solver, a key of :data:`armait_envs.mec_matching.MATCHINGS`: ``"greedy"`` (Algorithm 3,
        default), ``"min_cost"`` (exact MILP) or ``"local"`` (no offloading).
    :param render_mode: ``None``, ``"human"`` or ``"rgb_array"``
    :param params: the scalar parameters by name (:attr:`PARAMS`); an unknown name, or a value outside its range,
        raises ``ValueError`` naming it
    """

    N_STATIC_NODE_FEATURES = 2
    PLAN_KIND = "trajectories"
    ROW_COLUMNS = (
        ("energy_j", "episode UE energy (J)", "{:.0f}"),
        ("offloaded", "offloaded tasks", "{:.1f}"),
        ("boundary_violations", "boundary violations", "{:.1f}"),
        ("solve_time_s", "time (s)", "{:.2f}"),
    )
    ENERGY_COLUMN = ("energy_j", "J")
    PARAMS: tuple[Param, ...] = (
        Param(
            "n_ues", 100, "", "UEs N of a random instance (Table I; the text also uses 200)", 1, MAX_UES, integer=True
        ),
        Param("n_uavs", 4, "", "number of UAVs M (Table I)", low=1, high=MAX_UAVS, integer=True),
        Param("n_slots", 60, "", "slots per episode T (Table I)", low=1, high=MAX_SLOTS, integer=True),
        Param("area_width", 400.0, "m", "area side X^max (Sec. IV)", low=0.0, low_open=True),
        Param("area_height", 400.0, "m", "area side Y^max (Sec. IV)", low=0.0, low_open=True),
        Param("v_max", 30, "", "offloaded tasks per UAV per slot V^max (Table I, eq. 3)", low=0, integer=True),
        Param("d_max", 30.0, "m", "flight distance per slot d^max (Table I)", low=0.0, low_open=True),
        Param("t_max", 1.0, "s", "slot length and task deadline T^max (Table I, eq. 22)", low=0.0, low_open=True),
        Param(
            "theta_max", math.pi / 4, "rad", "coverage half-angle theta^max (Table I, eq. 11)", 0.0, math.pi / 2, True
        ),
        Param("altitude", 75.0, "m", "UAV altitude Z (Table I)", low=0.0, low_open=True),
        Param("g0", 1.42e-4, "", "channel power gain g0 (Table I, eq. 13)", low=0.0, low_open=True),
        Param("antenna_gain", 2.2846, "", "G0 of alpha = g0 G0 / sigma^2 (TMC eq. 13)", low=0.0, low_open=True),
        Param("tx_power", 0.1, "W", "UE transmit power P^Tr (Table I)", low=0.0, low_open=True),
        Param("bandwidth", 10e6, "Hz", "per-UE OFDM channel bandwidth B (Table I)", low=0.0, low_open=True),
        Param("noise_dbm", -90.0, "dBm", "noise power sigma^2 (Table I)"),
        Param("kappa", 1e-28, "", "effective switched capacitance k_i (Table I, eq. 19)", low=0.0, low_open=True),
        Param("cpu_exponent", 3.0, "", "exponent v_i of E^L = k f^v T^L (TMC eq. 19)", low=1.0),
        Param("f_max", 100e9, "Hz", "computing capacity per UAV f^max (Table I, eq. 23)", low=0.0, low_open=True),
        Param("task_kb_low", 10.0, "KB", "smallest task size D (Sec. IV)", low=0.0),
        Param("task_kb_high", 50.0, "KB", "largest task size D (Sec. IV)", low=0.0),
        Param("task_cycles_low", 2e9, "cycles", "smallest task demand F (Sec. IV)", low=0.0),
        Param("task_cycles_high", 2e10, "cycles", "largest task demand F (Sec. IV)", low=0.0),
        Param("boundary_penalty", 100.0, "J", "penalty p of eq. (40) for a slot with a rejected move", low=0.0),
        Param(
            "reward_scale",
            None,
            "J",
            "energy per reward unit; None = episode's N x mean local task energy",
            low=0.0,
            low_open=True,
            optional=True,
        ),
        Param("uav_energy_max", 1e6, "J", "UAV battery e^max (Table I)", low=0.0, low_open=True),
        Param("blade_profile_power", 79.86, "W", "P_o of eq. (51)", low=0.0),
        Param("induced_power", 88.63, "W", "P_s of eq. (51)", low=0.0),
        Param("tip_speed", 120.0, "m/s", "rotor blade tip speed U_b of eq. (51)", low=0.0, low_open=True),
        Param("mean_rotor_velocity", 4.03, "m/s", "mean induced velocity in hover V_h of eq. (51)", 0.0, None, True),
        Param("fuselage_drag_ratio", 0.6, "", "d_0 of eq. (51)", low=0.0),
        Param("air_density", 1.25, "kg/m^3", "rho_a of eq. (51)", low=0.0),
        Param("rotor_solidity", 0.05, "", "r_s of eq. (51)", low=0.0),
        Param("rotor_radius", 0.4, "m", "R_r of eq. (51)", low=0.0),
        Param("max_ues", None, "", "UE token rows (padding); None = n_ues", 1, MAX_UES, integer=True, optional=True),
    )

    def __init__(self, *, matching: str = "greedy", render_mode: str | None = None, **params: Any) -> None:
        self._check_render_mode(render_mode)
        self.render_mode = render_mode
        config = resolve_params(type(self).__name__, self.PARAMS, {**params, "matching": matching}, ("matching",))
        for low, high in (("task_kb_low", "task_kb_high"), ("task_cycles_low", "task_cycles_high")):
            if config[low] > config[high]:
                raise ValueError(f"{low} must be <= {high} ({config[high]!r}), got {config[low]!r}")
        n_ues, max_ues = config["n_ues"], config["max_ues"]
        if max_ues is not None and max_ues < n_ues:
            raise ValueError(f"max_ues must be >= n_ues ({n_ues}), got {max_ues!r}")
        if matching not in MATCHINGS:
            raise ValueError(f"matching must be one of {sorted(MATCHINGS)}, got {matching!r}")
        check_finite_model(config, int(n_ues if max_ues is None else max_ues))
        self._config = config

        self.n_ues, self.n_uavs, self.n_slots = int(n_ues), int(config["n_uavs"]), int(config["n_slots"])
        self.max_ues = self.n_ues if max_ues is None else int(max_ues)
        self.area = np.array([config["area_width"], config["area_height"]], dtype=np.float64)
        self.v_max, self.d_max, self.t_max = int(config["v_max"]), float(config["d_max"]), float(config["t_max"])
        self.altitude = float(config["altitude"])
        self.coverage_radius = self.altitude * math.tan(config["theta_max"])  # R^max = Z tan(theta^max), eq. (11)
        self.tx_power, self.bandwidth = float(config["tx_power"]), float(config["bandwidth"])
        self.alpha = channel_gain_to_noise(
            config["g0"], config["antenna_gain"], dbm_to_watt(config["noise_dbm"])
        )  # eq. (13)
        self.kappa, self.cpu_exponent = float(config["kappa"]), float(config["cpu_exponent"])
        self.f_max = float(config["f_max"])
        task_kb_high, task_cycles_high = config["task_kb_high"], config["task_cycles_high"]
        self.task_kb_range = (float(config["task_kb_low"]), float(task_kb_high))
        self.task_cycles_range = (float(config["task_cycles_low"]), float(task_cycles_high))
        self.boundary_penalty = float(config["boundary_penalty"])
        self.mean_local_energy = expected_local_energy(
            config["task_cycles_low"], task_cycles_high, config["kappa"], config["t_max"], config["cpu_exponent"]
        )
        self._reward_scale = config["reward_scale"]
        self.reward_scale = self._episode_reward_scale()
        self.uav_energy_max = float(config["uav_energy_max"])
        self._propulsion = {name: config[name] for name in PROPULSION_KEYS}
        self.matching = matching
        self._match = MATCHINGS[matching]
        self._kb_norm = task_kb_high if task_kb_high > 0 else 1.0
        self._cycles_norm = task_cycles_high if task_cycles_high > 0 else 1.0

        self.action_space = spaces.Box(
            low=np.tile(np.array([-np.pi, 0.0], dtype=np.float32), (self.n_uavs, 1)),
            high=np.tile(np.array([np.pi, self.d_max], dtype=np.float32), (self.n_uavs, 1)),
            dtype=np.float32,
        )
        self._action_low = np.array([-np.pi, 0.0])
        self._action_high = np.array([np.pi, self.d_max])
        node_high = np.tile(np.array([1.0, 1.0, np.inf, np.inf, 1.0], dtype=np.float32), (self.max_ues, 1))
        self.observation_space = spaces.Dict(
            {
                "nodes": spaces.Box(0.0, node_high, dtype=np.float32),
                "node_mask": spaces.Box(0.0, 1.0, shape=(self.max_ues,), dtype=np.float32),
                "uavs": spaces.Box(0.0, 1.0, shape=(self.n_uavs, 3), dtype=np.float32),
                "step": spaces.Box(0.0, float(self.n_slots), shape=(1,), dtype=np.float32),
            }
        )
        self._instance: dict[str, np.ndarray] | None = None
        self._t = 0
        self.last_assignment = np.full(self.n_ues, -1, dtype=np.int64)

    def _episode_reward_scale(self) -> float:
        """``reward_scale`` if given, else the episode's N times the mean local energy of one task."""
        if self._reward_scale is not None:
            return float(self._reward_scale)
        return self.n_ues * self.mean_local_energy or 1.0

    @property
    def max_episode_length(self) -> int:
        """The number of steps of every episode, ``n_slots`` (T-GRPO sizes its rollout buffer by it)."""
        return self.n_slots

    @property
    def config(self) -> dict[str, Any]:
        """The constructor arguments, so a variant can be built with ``UavMecEnv(**{**env.config, ...})``."""
        return dict(self._config)

    @property
    def instance(self) -> dict[str, np.ndarray]:
        """A copy of the current episode's instance (positions in metres, task trace)."""
        if self._instance is None:
            raise RuntimeError("UavMecEnv.instance: call reset() first")
        return {key: value.copy() for key, value in self._instance.items()}

    @property
    def uav_xy(self) -> np.ndarray:
        """Current UAV positions in metres, shape (n_uavs, 2)."""
        return self._uav_xy.copy()

    @property
    def uav_energy(self) -> np.ndarray:
        """Remaining UAV energy e_j in joules, shape (n_uavs,)."""
        return self._uav_energy.copy()

    @property
    def slot(self) -> int:
        """Index of the next slot to be played (0-based)."""
        return self._t

    def _render_figure(self) -> Any:
        """The UEs (filled when covered), the UAVs and their coverage discs."""
        from armait_envs.plotting import plot_coverage

        return plot_coverage(self._ue_xy, self._uav_xy, self.coverage_radius, self.area, title=f"slot {self._t}")

    @classmethod
    def _own_row(cls, infos: list[dict[str, Any]]) -> dict[str, Any]:
        return {
            "energy_j": statistics.mean(info["episode_energy_j"] for info in infos),
            "offloaded": statistics.mean(info["episode_n_offloaded"] for info in infos),
            "boundary_violations": statistics.mean(info["episode_boundary_violations"] for info in infos),
        }

    def _draw_instance(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """An instance drawn from ``rng``: ``ue_xy`` (N, 2), ``uav_xy`` (M, 2) in metres, ``task_kb`` (T, N) in KB
        and ``task_cycles`` (T, N) in cycles."""
        n_ues = int(self._config["n_ues"])
        return {
            "ue_xy": rng.uniform(0.0, self.area, size=(n_ues, 2)),
            "uav_xy": rng.uniform(0.0, self.area, size=(self.n_uavs, 2)),
            "task_kb": rng.uniform(*self.task_kb_range, size=(self.n_slots, n_ues)),
            "task_cycles": rng.uniform(*self.task_cycles_range, size=(self.n_slots, n_ues)),
        }

    def validate_instance(self, instance: Any) -> dict[str, np.ndarray]:
        """Check an explicit instance and return float64 copies of its arrays.

        :raises ValueError: naming the key and the problem.
        """
        validated = instance_arrays(instance, INSTANCE_KEYS)
        n_ues = validated["ue_xy"].shape[0] if validated["ue_xy"].ndim == 2 else 0
        if validated["ue_xy"].shape != (n_ues, 2) or not 1 <= n_ues <= self.max_ues:
            raise ValueError(
                f"instance['ue_xy'] must have shape (N, 2) with 1 <= N <= max_ues={self.max_ues}, "
                f"got {validated['ue_xy'].shape}"
            )
        shapes = {"uav_xy": (self.n_uavs, 2), "task_kb": (self.n_slots, n_ues), "task_cycles": (self.n_slots, n_ues)}
        for key, shape in shapes.items():
            if validated[key].shape != shape:
                raise ValueError(f"instance[{key!r}] must have shape {shape}, got {validated[key].shape}")
        for key in ("ue_xy", "uav_xy"):
            outside = np.any((validated[key] < 0.0) | (validated[key] > self.area), axis=1)
            if outside.any():
                row = int(np.flatnonzero(outside)[0])
                raise ValueError(
                    f"instance[{key!r}] row {row} = {validated[key][row].tolist()} lies outside the area "
                    f"[0, {self.area[0]:g}] x [0, {self.area[1]:g}]"
                )
        for key in ("task_kb", "task_cycles"):
            if (validated[key] < 0.0).any():
                raise ValueError(f"instance[{key!r}] must be >= 0, got min {validated[key].min()!r}")
        # The constructor bounds the configured ranges; an explicit trace may go beyond them.
        with np.errstate(all="ignore"):
            bits = float(validated["task_kb"].max()) * BITS_PER_KB
            cycles = float(validated["task_cycles"].max())
            energy = float(local_energy(np.float64(cycles), self.kappa, self.t_max, self.cpu_exponent)) * n_ues
        if not math.isfinite(bits):
            raise ValueError(f"instance['task_kb'] max {validated['task_kb'].max()!r} KB overflows in bits")
        if not math.isfinite(energy):
            raise ValueError(
                f"instance['task_cycles'] max {cycles!r} cycles gives a non-finite slot energy "
                f"(kappa={self.kappa!r}, cpu_exponent={self.cpu_exponent!r}, t_max={self.t_max!r})"
            )
        return validated

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self._instance = self._episode_instance(options)
        self._ue_xy = self._instance["ue_xy"]
        self.n_ues = len(self._ue_xy)
        self.reward_scale = self._episode_reward_scale()
        self._uav_xy = self._instance["uav_xy"].copy()
        self._task_bits = self._instance["task_kb"] * BITS_PER_KB
        self._uav_energy = np.full(self.n_uavs, self.uav_energy_max)
        self._t = 0
        self._covered = (horizontal_distance(self._ue_xy, self._uav_xy) <= self.coverage_radius).any(axis=1)
        self._static_nodes = np.zeros((self.max_ues, 5), dtype=np.float32)
        self._static_nodes[: self.n_ues, :2] = self._ue_xy / self.area
        self._node_mask = np.zeros(self.max_ues, dtype=np.float32)
        self._node_mask[: self.n_ues] = 1.0
        self._totals = dict.fromkeys(("energy_j", "energy_local_j", "energy_offload_j", "all_local_energy_j"), 0.0)
        self._totals.update(dict.fromkeys(("n_offloaded", "n_local", "boundary_violations"), 0))
        self.last_assignment = np.full(self.n_ues, -1, dtype=np.int64)
        return self._observation(), {"uav_xy": self._uav_xy.copy()}

    def _observation(self) -> dict[str, np.ndarray]:
        nodes = self._static_nodes.copy()
        if self._t < self.n_slots:
            nodes[: self.n_ues, 2] = self._instance["task_kb"][self._t] / self._kb_norm
            nodes[: self.n_ues, 3] = self._instance["task_cycles"][self._t] / self._cycles_norm
        nodes[: self.n_ues, 4] = self._covered
        uavs = np.empty((self.n_uavs, 3), dtype=np.float32)
        uavs[:, :2] = self._uav_xy / self.area
        uavs[:, 2] = self._uav_energy / self.uav_energy_max
        return {
            "nodes": nodes,
            "node_mask": self._node_mask.copy(),
            "uavs": uavs,
            "step": np.array([self._t], dtype=np.float32),
        }

    def _move(self, action: Any) -> int:
        """Apply eqs. (5)-(9) and (51)-(52) in place; return the number of rejected (out-of-area) moves."""
        action = real_array(action, "action")  # complex, boolean or text entries are refused, not cast
        if action.shape != (self.n_uavs, 2):
            raise ValueError(f"action must have shape ({self.n_uavs}, 2), got {action.shape}")
        heading, distance = np.clip(action, self._action_low, self._action_high).T
        target = self._uav_xy + distance[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)  # eqs. (5)-(6)
        inside = ((target >= -BOUNDARY_TOLERANCE_M) & (target <= self.area + BOUNDARY_TOLERANCE_M)).all(axis=1)
        self._uav_xy = np.where(inside[:, None], np.clip(target, 0.0, self.area), self._uav_xy)
        speed = np.where(inside, distance, 0.0) / self.t_max  # v_j = d_j / T^max, eq. (9)
        power = propulsion_power(speed, **self._propulsion)  # eq. (51)
        self._uav_energy = np.maximum(self._uav_energy - power * self.t_max, 0.0)  # e_j(t), eq. (52)
        return int(self.n_uavs - inside.sum())

    def _slot_costs(self, uav_xy: np.ndarray) -> Any:
        """The coming slot's :class:`~armait_envs.mec_model.SlotCosts` with the UAVs at ``uav_xy`` (eqs. 10-19,
        27-28)."""
        return slot_costs(
            horizontal_distance(self._ue_xy, uav_xy),
            self._task_bits[self._t],
            self._instance["task_cycles"][self._t],
            coverage_radius=self.coverage_radius,
            altitude=self.altitude,
            bandwidth=self.bandwidth,
            tx_power=self.tx_power,
            alpha=self.alpha,
            t_max=self.t_max,
            kappa=self.kappa,
            cpu_exponent=self.cpu_exponent,
            f_max=self.f_max,
        )

    def price_positions(self, uav_xy: np.ndarray) -> float:
        """The UE energy (J) the coming slot would cost with the UAVs at ``uav_xy`` (M, 2), under the env's own
        matching; the state is not changed. Planners use it to compare candidate moves the way ``step`` scores them.

        :param uav_xy: UAV positions in metres, inside the area.
        """
        if self._instance is None or self._t >= self.n_slots:
            raise RuntimeError("UavMecEnv.price_positions: no coming slot (call reset(); the episode may be over)")
        costs = self._slot_costs(np.asarray(uav_xy, dtype=np.float64))
        return float(costs.energies(self._match(costs, self.v_max, self.f_max)).sum())

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._instance is None or self._t >= self.n_slots:
            raise RuntimeError("UavMecEnv.step: call reset() before stepping (the episode is over or not started)")
        violations = self._move(action)
        costs = self._slot_costs(self._uav_xy)
        assignment = self._match(costs, self.v_max, self.f_max)
        energy = costs.energies(assignment)
        offloaded = assignment >= 0
        n_offloaded = int(offloaded.sum())
        energy_offload = float(energy[offloaded].sum())
        energy_local = float(energy[~offloaded].sum())
        slot_energy = energy_local + energy_offload
        penalty = self.boundary_penalty if violations else 0.0
        reward = -(slot_energy + penalty) / self.reward_scale  # eq. (40), scaled
        if not math.isfinite(reward):  # a backstop: the constructor and reset bound every term
            raise ValueError(
                f"UavMecEnv.step: slot {self._t} reward is {reward!r} (energy_local_j={energy_local!r}, "
                f"energy_offload_j={energy_offload!r}, boundary_penalty={penalty!r}, "
                f"reward_scale={self.reward_scale!r})"
            )
        self.last_assignment = assignment
        self._covered = costs.covered.any(axis=1)
        self._t += 1

        slot = {
            "energy_j": slot_energy,
            "energy_local_j": energy_local,
            "energy_offload_j": energy_offload,
            "n_offloaded": n_offloaded,
            "n_local": self.n_ues - n_offloaded,
            "boundary_violations": violations,
        }
        for key, value in slot.items():
            self._totals[key] += value
        # The slot's total is "energy_step_j", as in the data-collection env: there "energy_j" is an episode total.
        info: dict[str, Any] = {"energy_step_j": slot.pop("energy_j"), **slot, "uav_xy": self._uav_xy.copy()}
        self._totals["all_local_energy_j"] += float(costs.energy_local.sum())
        terminated = self._t >= self.n_slots
        if terminated:
            info.update({f"episode_{key}": value for key, value in self._totals.items()})
            info["episode_energy_per_ue_slot_j"] = self._totals["energy_j"] / (self.n_ues * self.n_slots)
        return self._observation(), float(reward), terminated, False, info
