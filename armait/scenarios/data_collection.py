"""Case 2, data collection (``armait/UavDataCollection-v0``): UAVs fly routes to ground IoT devices, charge them and
collect their data. The learned planner builds the routes device by device; PyVRP and the construction heuristics
are its baselines; a plan is a set of routes (``DIR/plan.json``)."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

import numpy as np

from armait.checkpoints import SHIPPED, checkpoint_for, load_planner
from armait.evaluation import plan_record
from armait.geo import anchored_place
from armait.planner import LearnedPlanner
from armait.report import Image, geo_route_plot, route_plot, summary_sentence
from armait.scenarios.registry import Recipe, Scenario, TrainingCase, register_scenario
from armait.solve import solve_routes
from armait_envs.baselines import Baseline
from armait_envs.batched import DataCollectionVecEnv
from armait_envs.data_collection import UavDataCollectionEnv
from armait_envs.params import MAX_VEC_CELLS
from armait_envs.solvers import PyVrpSolver, make_solvers
from armait_rag.scenarios import DATA_COLLECTION


def reference_energies(recipe: Recipe, instances: list[dict[str, np.ndarray]], time_limit_s: float) -> list[float]:
    """PyVRP's energy (J) of each validation instance, searched ``time_limit_s`` seconds."""
    env = UavDataCollectionEnv(**recipe.env_kwargs)
    return [float(PyVrpSolver(time_limit_s).evaluate(env, inst, seed=0)["energy_j"]) for inst in instances]


class DataCollectionCase(TrainingCase):
    """Case 2: sequential construction in the batched env, compared with PyVRP."""

    validity_keys = ("uncollected", "invalid_actions")
    tgrpo_profile = "distinct-starts"
    static_node_features = UavDataCollectionEnv.N_STATIC_NODE_FEATURES
    symmetric = True

    def env_params(self) -> dict[str, Any]:
        return {param.name: param for param in UavDataCollectionEnv.PARAMS}

    def n_tokens(self, recipe: Recipe) -> int:
        return recipe.n_devices + 2  # the devices, the depot and the UAV

    def check_vec_size(self, recipe: Recipe, n_envs: int, sizes: str) -> None:
        if n_envs * recipe.n_devices > MAX_VEC_CELLS:
            raise ValueError(
                f"{sizes} envs of env.n_devices={recipe.n_devices} = {n_envs * recipe.n_devices:,} device slots, "
                f"above the bound {MAX_VEC_CELLS:,}"
            )

    def horizon(self, recipe: Recipe) -> int:
        # every device once, each UAV's return to the depot, and the step that ends the episode
        return recipe.n_devices + int(recipe.env_kwargs.get("n_uavs", 4)) + 1

    def validation_env(self, recipe: Recipe) -> UavDataCollectionEnv:
        return UavDataCollectionEnv(**recipe.env_kwargs)

    def make_venv(self, recipe: Recipe) -> DataCollectionVecEnv:
        return DataCollectionVecEnv(
            recipe.group_size * recipe.n_groups, symmetries=recipe.member_symmetries(), **recipe.env_kwargs
        )

    def reference(self, recipe: Recipe, instances: list[dict[str, np.ndarray]], pyvrp_s: float) -> tuple[str, list]:
        return f"pyvrp {pyvrp_s:g} s", reference_energies(recipe, instances, pyvrp_s)

    def planner(self, policy: Any, recipe: Recipe, metadata: dict[str, Any]) -> LearnedPlanner:
        return LearnedPlanner(policy, recipe.env_kwargs, metadata=metadata)


class DataCollectionScenario(Scenario):
    """Case 2: routes to ground IoT devices (the module docstring)."""

    mission = DATA_COLLECTION
    env_id = "armait/UavDataCollection-v0"
    env_class = UavDataCollectionEnv
    training_cases = {"data_collection": DataCollectionCase()}
    routing = True
    anchor_point = "depot"

    def baselines(self, time_limit: float) -> dict[str, Baseline]:
        return dict(make_solvers(time_limit))

    def area_sides(self, env: Any) -> tuple[float, float]:
        side = float(env.unwrapped.area_m)
        return side, side

    def shipped_planner(self, env_kwargs: Mapping[str, Any], search: str, device: str) -> Baseline | None:
        if not SHIPPED:
            return None
        n_devices = int(env_kwargs.get("n_devices", 500))
        try:
            path = checkpoint_for(n_devices)
        except ValueError:  # larger than any shipped checkpoint serves
            return None
        return load_planner(path, search, n_devices=n_devices, polish=True, device=device)

    def shipped_words(self, planner: Any, search: str) -> tuple[str, str]:
        return f"{search} search + local search", ""

    def summary(self, header: list[str], cells: list[list[str]], n_instances: int, learned_label: str) -> str:
        return summary_sentence(header, cells, True, n_instances, learned_label)

    def budget_note(self, time_limit: float) -> str:
        return f" PyVRP searched {time_limit:g} s per instance."

    def plan_images(self, comparison: dict[str, Any], anchor: tuple[float, float] | None) -> list[Image]:
        first = comparison["instances"][0]
        if anchor is None:
            return [
                Image(f"routes_{name}.png", f"{name}: routes on held-out instance 0", route_plot(first, infos[0], name))
                for name, infos in comparison["results"].items()
            ]
        # on the map: true scale, north arrow, no basemap (armait.geomap)
        place = anchored_place(anchor, first["depot_xy"], first["devices_xy"], "devices_xy")
        return [
            Image(
                f"routes_{name}.png",
                f"{name}: routes on held-out instance 0, its depot at {anchor[0]:g}, {anchor[1]:g}",
                geo_route_plot(first, infos[0], name, place),
            )
            for name, infos in comparison["results"].items()
        ]

    def plan_record(self, comparison: dict[str, Any]) -> dict[str, Any]:
        return plan_record(comparison["instances"], comparison["results"])

    def solve(self, args: argparse.Namespace) -> int:
        return solve_routes(args)


SCENARIO = register_scenario(DataCollectionScenario())
