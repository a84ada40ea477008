"""Split a data-collection instance into parts the learned policy plans side by side (GLOP / H-TSP style).

Why: a construction policy decodes one stop per step, and each step reads every token. Planning N = 2,000 devices as
one instance takes 2,000 steps over 2,000 tokens, far from the 50 to 200 devices the policies were trained on. Cut
into sectors of one tour each, the same instance is 12 sub-instances of about 170 devices, decoded in one batch in
about 170 steps: the decoding time no longer grows with N, and every sub-instance is of the size the policy knows.

- **Whole** (one part): an instance of at most ``direct_devices`` devices. It flies ``min(n_uavs, trained_fleet)``
  UAVs when that many can carry its data (extra UAVs stay on the depot, so any fleet is served in the fleet size the
  policy was trained with), else the whole fleet.
- **Sectors** (otherwise): the sweep partition of :func:`armait_envs.sectors.sweep_sectors`, one sector per tour the
data
  needs (:func:`armait_envs.solvers.tours_needed`; more when a tour's share would exceed ``direct_devices`` devices; at
  most one per UAV), each flown by one UAV. The policy builds each
  sector's tour (the order of its devices); local search (``polish``) can then move devices between tours.

The parts are independent (every tour starts and ends at the depot), so a plan of the instance is the union of one
plan per part, and its energy is the sum of theirs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.sectors import sector_count, sweep_sectors
from armait_envs.solvers import tours_needed

#: The most devices of one sector. A fleet too small for the data gets larger sectors (each UAV collects what it
#: can); beyond this size the policy's per-step cost and its distance from the trained sizes make it refuse instead.
MAX_PART_DEVICES = 2000


@dataclass(frozen=True)
class Decomposition:
    """The parts of one instance and the UAVs each part's sub-instance flies.

    :param parts: device indices (into the instance) of each part
    :param fleet: UAVs of every part's sub-instance
    """

    parts: tuple[np.ndarray, ...]
    fleet: int

    @property
    def largest(self) -> int:
        """Devices of the largest part (the token slots its batch needs)."""
        return max(len(part) for part in self.parts)

    def sub_instance(self, instance: dict[str, np.ndarray], k: int) -> dict[str, np.ndarray]:
        """Part ``k`` as an instance of its own: the same depot, its devices renumbered from 0."""
        part = self.parts[k]
        return {
            "depot_xy": instance["depot_xy"],
            "devices_xy": instance["devices_xy"][part],
            "data_mb": instance["data_mb"][part],
        }

    def merge(self, part_routes: list[list[list[int]]]) -> list[list[int]]:
        """One plan of the instance from one plan per part: indices mapped back, empty routes dropped."""
        return [
            [int(self.parts[k][device]) for device in route]
            for k, routes in enumerate(part_routes)
            for route in routes
            if route
        ]


def decompose(
    instance: dict[str, np.ndarray], env: UavDataCollectionEnv, fleet: int, direct_devices: int, trained_fleet: int
) -> Decomposition:
    """The parts a learned planner builds for ``instance`` (see the module docstring).

    :param instance: a validated instance
    :param env: the env whose storage the plan respects
    :param fleet: the UAVs the plan may fly
    :param direct_devices: the most devices planned as one part
    :param trained_fleet: the UAVs of the policy's training instances
    """
    n_devices = len(instance["data_mb"])
    tours = tours_needed(instance, env)
    if n_devices <= direct_devices:
        return Decomposition((np.arange(n_devices),), min(fleet, trained_fleet) if tours <= trained_fleet else fleet)
    sector = sweep_sectors(instance, sector_count(n_devices, tours, fleet, direct_devices))
    parts = tuple(part for k in range(int(sector.max()) + 1) if len(part := np.flatnonzero(sector == k)))
    largest = max(len(part) for part in parts)
    if largest > MAX_PART_DEVICES:
        raise ValueError(
            f"n_uavs={fleet} is too small for {n_devices} devices: its sectors, one per UAV, would hold up to "
            f"{largest} devices, and the learned planner plans sectors of at most {MAX_PART_DEVICES} (MAX_PART_DEVICES)"
        )
    return Decomposition(parts, 1)
