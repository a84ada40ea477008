"""Sweep sectors of a data-collection instance, and a sampler of the sector sub-instances a decomposed plan is made of.

The learned planner cuts an instance above its trained size into sweep sectors of one tour each and plans every
sector as a sub-instance flown by one UAV (:mod:`armait.decomposition`). Those sub-instances are wedges with the depot
at their apex, unlike the uniform squares of :class:`armait_envs.data_collection.UavDataCollectionEnv`'s default draw.
:class:`SectorSampler` draws them the way the planner makes them: a uniform parent instance, cut by the same rule
(:func:`sector_count`, :func:`sweep_sectors`), one of its sectors kept. Training on these (``layout="sectors"``) is
training on the distribution that is planned (GLOP trains its local policy on its subproblems in the same spirit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Share of a UAV's storage a sector of :func:`tours_for_data` may fill, so that a tour's data fits with some slack.
TOUR_FILL = 0.97
#: The instance layouts :class:`armait_envs.data_collection.UavDataCollectionEnv` draws.
LAYOUTS = ("uniform", "sectors")


def tours_for_data(total_data_mb: float, storage_mb: float) -> int:
    """Tours ``total_data_mb`` needs when each fills at most :data:`TOUR_FILL` of ``storage_mb``."""
    return max(1, math.ceil(float(total_data_mb) / (TOUR_FILL * float(storage_mb))))


def sector_count(n_devices: int, tours: int, fleet: int, direct_devices: int) -> int:
    """Sectors of a decomposed instance: one per tour its data needs, more when a tour's share would exceed
    ``direct_devices`` devices, at most one per UAV of ``fleet``."""
    return min(int(fleet), max(int(tours), -(-int(n_devices) // int(direct_devices))))


def sweep_sectors(instance: dict[str, np.ndarray], n_sectors: int, start_angle: float = 0.0) -> np.ndarray:
    """Sector index of every device: sorted by polar angle around the depot from ``start_angle`` (rad), the circle
    is cut into ``n_sectors`` consecutive sectors holding equal data."""
    offset = instance["devices_xy"] - instance["depot_xy"]
    angle = np.mod(np.arctan2(offset[:, 1], offset[:, 0]) - start_angle, 2 * np.pi)
    order = np.argsort(angle, kind="stable")
    cumulative = np.cumsum(instance["data_mb"][order])
    share = cumulative / cumulative[-1]
    sector = np.empty(len(order), dtype=np.int64)
    sector[order] = np.minimum((share * n_sectors - 1e-12).astype(np.int64), n_sectors - 1)
    return sector


@dataclass(frozen=True)
class SectorSampler:
    """Sector sub-instances as a decomposed plan holds them.

    Each draw makes a parent instance of ``n`` devices, ``log n`` uniform in ``[log parent_low, log parent_high]``,
    uniform in the square with the depot at its centre and U[data_low, data_high] MB per device; cuts it into
    :func:`sector_count` sweep sectors (an unbounded fleet, as the planner's fleets of N / 100 UAVs never bind);
    and keeps one sector, picked uniformly. Its devices keep their coordinates in the square, as the planner's
    sub-instances do. A sector holding more than ``max_devices`` devices is drawn again.

    :param area_m: side of the square
    :param data_low: smallest data per device (MB)
    :param data_high: largest data per device (MB)
    :param storage_mb: a UAV's storage, which sets the tours the data needs
    :param max_devices: the most devices a sector may hold (the env's token slots)
    :param direct_devices: the planner's most devices planned as one part (its policy's trained N)
    :param parent_low: smallest parent instance
    :param parent_high: largest parent instance
    """

    area_m: float
    data_low: float
    data_high: float
    storage_mb: float
    max_devices: int
    direct_devices: int = 200
    parent_low: int = 500
    parent_high: int = 5000

    #: Draws before a sampler whose sectors never fit gives up (a configuration error, not bad luck).
    MAX_TRIES = 100

    def __post_init__(self) -> None:
        if not 1 <= self.parent_low <= self.parent_high:
            raise ValueError(f"parent_low must be in [1, parent_high={self.parent_high}], got {self.parent_low}")

    def parent(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """A uniform parent instance (the kind the planner decomposes)."""
        n = int(round(math.exp(rng.uniform(math.log(self.parent_low), math.log(self.parent_high)))))
        return {
            "depot_xy": np.full(2, self.area_m / 2.0),
            "devices_xy": rng.uniform(0.0, self.area_m, size=(n, 2)),
            "data_mb": rng.uniform(self.data_low, self.data_high, size=n),
        }

    def __call__(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """One sector sub-instance: ``depot_xy`` (2,), ``devices_xy`` (K, 2), ``data_mb`` (K,)."""
        for _ in range(self.MAX_TRIES):
            parent = self.parent(rng)
            n = len(parent["data_mb"])
            tours = tours_for_data(parent["data_mb"].sum(), self.storage_mb)
            n_sectors = sector_count(n, tours, fleet=n, direct_devices=self.direct_devices)
            sector = sweep_sectors(parent, n_sectors)
            members = np.flatnonzero(sector == rng.integers(n_sectors))
            if 1 <= len(members) <= self.max_devices:
                return {
                    "depot_xy": parent["depot_xy"],
                    "devices_xy": parent["devices_xy"][members],
                    "data_mb": parent["data_mb"][members],
                }
        raise ValueError(
            f"no sector of at most max_devices={self.max_devices} devices in {self.MAX_TRIES} draws: raise max_devices"
        )
