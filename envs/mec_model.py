"""Physical model of the UAV-assisted MEC case study (L. Wang et al., IEEE TMC 21(10), 2021), pure numpy.

Every function is vectorised over UEs ``i`` (rows) and UAVs ``j`` (columns). Equation numbers refer to the TMC
paper as summarised in docs/mec.md; the propulsion power is the paper's 3-D
extension (its eq. 51), used here only for the UAVs' remaining-energy observation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

BITS_PER_KB = 8 * 1024
"""The paper does not define "KB"; we read it as 1 KB = 8 * 1024 bits."""


def dbm_to_watt(power_dbm: float) -> float:
    """Convert a power in dBm to watts (-90 dBm -> 1e-12 W)."""
    return 10.0 ** ((power_dbm - 30.0) / 10.0)


def channel_gain_to_noise(g0: float, antenna_gain: float, noise_w: float) -> float:
    """alpha = g0 * G0 / sigma^2 of the free-space rate, eq. (13)."""
    return g0 * antenna_gain / noise_w


def horizontal_distance(ue_xy: np.ndarray, uav_xy: np.ndarray) -> np.ndarray:
    """R_ij = ||(X_j, Y_j) - (x_i, y_i)||, eq. (10); shape (..., N, M) for ``ue_xy`` (..., N, 2) and ``uav_xy``
    (..., M, 2), so a batch of episodes (:class:`armait_envs.mec_batched.MecVecEnv`) shares the single env's
    arithmetic."""
    delta = ue_xy[..., :, None, :] - uav_xy[..., None, :, :]
    return np.sqrt(np.einsum("...nmk,...nmk->...nm", delta, delta))


def uplink_rate(distance: np.ndarray, altitude: float, bandwidth: float, tx_power: float, alpha: float) -> np.ndarray:
    """r_ij = B log2(1 + alpha P^Tr / (Z^2 + R_ij^2)) in bit/s, eq. (13) (own OFDM channel, no interference)."""
    return bandwidth * np.log2(1.0 + alpha * tx_power / (altitude**2 + distance**2))


def offload_energy(bits: np.ndarray, rate: np.ndarray, tx_power: float) -> np.ndarray:
    """E^Tr_ij = P^Tr T^Tr_ij with T^Tr_ij = D_i / r_ij, eqs. (14)-(17); result download ignored."""
    return tx_power * bits / rate


def offload_cpu_frequency(cycles: np.ndarray, bits: np.ndarray, rate: np.ndarray, t_max: float) -> np.ndarray:
    """Least UAV CPU frequency meeting the deadline, f^C_ij = F_i / (T^max - D_i / r_ij), eq. (27).

    ``inf`` where the upload alone misses the deadline (D_i / r_ij >= T^max, eq. 22), so such a pair never fits.
    """
    slack = t_max - bits / rate
    with np.errstate(divide="ignore"):
        return np.where(slack > 0.0, cycles / np.where(slack > 0.0, slack, 1.0), np.inf)


def local_energy(cycles: np.ndarray, kappa: float, t_max: float, cpu_exponent: float = 3.0) -> np.ndarray:
    """E^L_i = k (f^L)^v T^L with the deadline-tight f^L = F_i / T^max, eqs. (18), (19), (28).

    With v = 3 this is k F^3 / (T^max)^2. The local CPU has no frequency cap in the paper's model.
    """
    return kappa * cycles**cpu_exponent * t_max ** (1.0 - cpu_exponent)


def expected_local_energy(
    cycles_low: float, cycles_high: float, kappa: float, t_max: float, cpu_exponent: float = 3.0
) -> float:
    """Mean of :func:`local_energy` for F ~ U[cycles_low, cycles_high] (closed form of E[F^v])."""
    if cycles_high > cycles_low:
        power = cpu_exponent + 1.0
        mean_power = (cycles_high**power - cycles_low**power) / (power * (cycles_high - cycles_low))
    else:
        mean_power = cycles_low**cpu_exponent
    return float(kappa * mean_power * t_max ** (1.0 - cpu_exponent))


def propulsion_power(
    speed: np.ndarray,
    blade_profile_power: float,
    induced_power: float,
    tip_speed: float,
    mean_rotor_velocity: float,
    fuselage_drag_ratio: float,
    air_density: float,
    rotor_solidity: float,
    rotor_radius: float,
) -> np.ndarray:
    """Rotary-wing propulsion power P_j(v) of the TMC paper's 3-D extension, eq. (51), in level flight.

    P = P_o (1 + 3 v^2 / U_b^2) + P_s (sqrt(1 + v^4 / (4 V_h^4)) - v^2 / (2 V_h^2))^(1/2)
        + (pi / 2) d_0 rho_a r_s R_r^2 v^3.
    The climb term w g v cos(theta^v) vanishes in the 2-D model (theta^v = pi / 2).
    """
    x = speed**2 / (2.0 * mean_rotor_velocity**2)
    # sqrt(1 + x^2) - x rewritten as 1 / (sqrt(1 + x^2) + x): no cancellation at high speed.
    induced = induced_power * np.sqrt(1.0 / (np.sqrt(1.0 + x**2) + x))
    blade = blade_profile_power * (1.0 + 3.0 * speed**2 / tip_speed**2)
    parasite = 0.5 * np.pi * fuselage_drag_ratio * air_density * rotor_solidity * rotor_radius**2 * speed**3
    return blade + induced + parasite


@dataclass(frozen=True)
class SlotCosts:
    """Everything the association solvers need for one slot.

    :param covered: (N, M) ``R_ij <= R^max`` (eq. 12).
    :param energy_local: (N,) E^L_i (eq. 19 with eq. 28).
    :param energy_offload: (N, M) E^Tr_ij (eq. 17).
    :param cpu_frequency: (N, M) f^C_ij (eq. 27), ``inf`` where the deadline cannot be met.
    :param candidate: (N, M) pairs Algorithm 3 may consider: covered, the task fits in one UAV's f^max, and
        offloading saves energy (E^L_i > E^Tr_ij).
    """

    covered: np.ndarray
    energy_local: np.ndarray
    energy_offload: np.ndarray
    cpu_frequency: np.ndarray
    candidate: np.ndarray

    @property
    def n_ues(self) -> int:
        return self.energy_offload.shape[-2]

    @property
    def n_uavs(self) -> int:
        return self.energy_offload.shape[-1]

    def energies(self, assignment: np.ndarray) -> np.ndarray:
        """Per-UE energy E_i of an assignment (``-1`` = local, ``j`` = UAV j), the summand of eq. (24); shape (N,),
        or (..., N) for a batch of slots."""
        offloaded = assignment >= 0
        uav = np.where(offloaded, assignment, 0)
        chosen = np.take_along_axis(self.energy_offload, uav[..., None], axis=-1)[..., 0]
        return np.where(offloaded, chosen, self.energy_local)


def slot_costs(
    distance: np.ndarray,
    bits: np.ndarray,
    cycles: np.ndarray,
    *,
    coverage_radius: float,
    altitude: float,
    bandwidth: float,
    tx_power: float,
    alpha: float,
    t_max: float,
    kappa: float,
    cpu_exponent: float,
    f_max: float,
) -> SlotCosts:
    """Evaluate eqs. (12)-(19), (27) and (28) for one slot.

    :param distance: (N, M) horizontal UE-UAV distances in metres (or (..., N, M) for a batch of slots).
    :param bits: (N,) task sizes D_i in bits (or (..., N)).
    :param cycles: (N,) task CPU demands F_i in cycles (or (..., N)).
    """
    rate = uplink_rate(distance, altitude, bandwidth, tx_power, alpha)
    energy_offload = offload_energy(bits[..., None], rate, tx_power)
    cpu_frequency = offload_cpu_frequency(cycles[..., None], bits[..., None], rate, t_max)
    energy_local = local_energy(cycles, kappa, t_max, cpu_exponent)
    covered = distance <= coverage_radius
    candidate = covered & (cpu_frequency <= f_max) & (energy_local[..., None] > energy_offload)
    return SlotCosts(covered, energy_local, energy_offload, cpu_frequency, candidate)


PROPULSION_KEYS = (
    "blade_profile_power",
    "induced_power",
    "tip_speed",
    "mean_rotor_velocity",
    "fuselage_drag_ratio",
    "air_density",
    "rotor_solidity",
    "rotor_radius",
)
"""The constructor parameters of :func:`propulsion_power`."""


def _names(config: Mapping[str, Any], *names: str) -> str:
    return ", ".join(f"{name}={config[name]!r}" for name in names)


def check_finite_model(config: Mapping[str, Any], max_ues: int) -> None:
    """Raise ``ValueError`` naming the parameters when the constants alone make a model quantity non-finite.

    Each parameter is finite on its own (``Param.check``), but products and powers of extreme ones overflow to inf
    and inf - inf or 0 * inf give NaN, which would reach the reward or the observation silently. This bounds every
    quantity a slot can produce from the configured ranges: the noise power and alpha (eq. 13), the coverage radius
    (eq. 11), the peak uplink rate, the task bits, the local energy at both ends of the F range (eq. 19), the
    mean local energy, a slot's and an episode's energy and reward (eq. 40), and the propulsion power over
    [0, d_max / t_max] (eq. 51). An explicit instance beyond the ranges is checked at reset, and ``step`` raises if a
    slot's reward is still not finite.

    :param config: the env's constructor arguments.
    :param max_ues: UE rows of the env (the most UEs one slot can charge).
    :raises ValueError: naming the parameters and the quantity.
    """

    def require(value: float, quantity: str, *names: str) -> float:
        if not math.isfinite(value):
            raise ValueError(f"{quantity} is {value!r}, not finite, with {_names(config, *names)}: use milder values")
        return value

    with np.errstate(all="ignore"):
        try:
            noise_w = dbm_to_watt(config["noise_dbm"])
        except OverflowError:
            noise_w = math.inf
        if not require(noise_w, "the noise power sigma^2 (W)", "noise_dbm") > 0.0:
            raise ValueError(f"the noise power sigma^2 underflows to 0 W with {_names(config, 'noise_dbm')}")
        alpha = require(
            channel_gain_to_noise(config["g0"], config["antenna_gain"], noise_w),
            "alpha = g0 G0 / sigma^2",
            "g0",
            "antenna_gain",
            "noise_dbm",
        )
        require(math.tan(config["theta_max"]) * config["altitude"], "the coverage radius", "altitude", "theta_max")
        peak_rate = float(
            uplink_rate(np.float64(0.0), config["altitude"], config["bandwidth"], config["tx_power"], alpha)
        )
        require(peak_rate, "the uplink rate below a UAV", "bandwidth", "tx_power", "g0", "antenna_gain", "altitude")
        require(config["task_kb_high"] * BITS_PER_KB, "the largest task in bits", "task_kb_high")
        local_names = ("kappa", "cpu_exponent", "t_max", "task_cycles_low", "task_cycles_high")
        require(float(np.float64(config["t_max"]) ** (1.0 - config["cpu_exponent"])), "T^(1-v)", *local_names[1:3])
        cycles = np.array([config["task_cycles_low"], config["task_cycles_high"]], dtype=np.float64)
        energies = local_energy(cycles, config["kappa"], config["t_max"], config["cpu_exponent"])
        largest = require(float(energies.max()), "the local energy of a task E^L = k F^v T^(1-v)", *local_names)
        require(float(energies.min()), "the local energy of the smallest task", *local_names)
        try:
            mean = expected_local_energy(
                config["task_cycles_low"],
                config["task_cycles_high"],
                config["kappa"],
                config["t_max"],
                config["cpu_exponent"],
            )
        except OverflowError:
            mean = math.inf
        require(mean, "the mean local energy of a task", *local_names)
        slot = require(
            max_ues * largest + config["boundary_penalty"], "a slot's energy bound", *local_names, "boundary_penalty"
        )
        require(config["n_slots"] * slot, "an episode's energy bound", "n_slots", *local_names)
        if config["reward_scale"] is not None:
            reward = slot / float(config["reward_scale"])
        else:  # the default scale is n_ues x mean (or 1 J when that underflows); an episode of one UE is the worst
            reward = (largest + config["boundary_penalty"]) / mean if mean > 0.0 else slot
        require(
            reward, "a slot's reward bound (energy / reward_scale)", "reward_scale", "boundary_penalty", *local_names
        )
        speeds = np.array([0.0, config["d_max"] / config["t_max"]], dtype=np.float64)
        require(float(speeds[1]), "the top speed d_max / t_max", "d_max", "t_max")
        power = propulsion_power(speeds, **{key: config[key] for key in PROPULSION_KEYS})
        power = float(power.max()) if np.isfinite(power).all() else math.nan
        require(
            power * config["t_max"], "the propulsion energy per slot P(v) T^max", "d_max", "t_max", *PROPULSION_KEYS
        )
