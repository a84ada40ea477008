"""Case 1, mobile edge computing (``armait/UavMec-v0``): UAVs hover over user equipments and serve their offloaded
tasks, slot by slot. Two learned planners fly it: the continuous one (the paper's heading-and-distance actions, with
its priced search) and the move-choice one (one of 33 candidate moves per UAV and slot); the classical baselines and
the priced grid are its baselines; a plan is each UAV's path, slot by slot."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv

from armait import checkpoints
from armait.evaluation import PathRecorder
from armait.imitation import behaviour_clone, expert_episodes
from armait.mec_continuous import MecContinuousPlanner
from armait.mec_planner import MecLearnedPlanner
from armait.missions import mec_frame
from armait.report import Image, summary_sentence, trajectory_plot
from armait.scenarios.registry import Recipe, Scenario, TrainingCase, register_scenario
from armait.solve_mec import solve_mec
from armait_envs.baselines import Baseline
from armait_envs.contract import EPISODE_ENERGY_KEY, ArmaitEnv
from armait_envs.mec import UavMecEnv
from armait_envs.mec_actions import DisplacementActions, displacement_toward
from armait_envs.mec_baselines import MEC_BASELINES, GreedyMove
from armait_envs.mec_batched import MecVecEnv
from armait_envs.mec_moves import N_CANDIDATE_FEATURES, MecMoveChoice, best_saving_choice
from armait_envs.mec_search import PRICED_BASELINES, GridPriced
from armait_rag.scenarios import MEC


class MecCase(TrainingCase):
    """Case 1: one candidate move per UAV and slot (:class:`armait_envs.mec_moves.MecMoveChoice`), compared with
    ``greedy_move``; fresh runs start by cloning the one-step pricing expert."""

    validity_keys = ("episode_boundary_violations",)
    tgrpo_profile = "process-supervision"
    static_node_features = N_CANDIDATE_FEATURES
    experts = ("one_step_pricing",)

    def env_params(self) -> dict[str, Any]:
        return {param.name: param for param in UavMecEnv.PARAMS}

    def n_tokens(self, recipe: Recipe) -> int:
        fractions = recipe.move_kwargs.get("distance_fractions", (0.5, 1.0))
        return int(recipe.move_kwargs.get("n_headings", 16)) * len(fractions) + 1  # the candidate moves

    def horizon(self, recipe: Recipe) -> int:
        # each UAV moves in turn, ``passes`` times a slot, and one step ends the episode
        turns = int(recipe.env_kwargs.get("n_uavs", 4)) * int(recipe.move_kwargs.get("passes", 1))
        return int(recipe.env_kwargs.get("n_slots", 60)) * turns + 1

    def validation_env(self, recipe: Recipe) -> UavMecEnv:
        return UavMecEnv(**recipe.env_kwargs)

    def moves(self, recipe: Recipe) -> MecMoveChoice:
        return MecMoveChoice(UavMecEnv(**recipe.env_kwargs), **recipe.move_kwargs)

    def make_venv(self, recipe: Recipe) -> DummyVecEnv:
        return DummyVecEnv([lambda: self.moves(recipe)] * (recipe.group_size * recipe.n_groups))

    def reference(self, recipe: Recipe, instances: list[dict[str, np.ndarray]], pyvrp_s: float) -> tuple[str, list]:
        env = self.validation_env(recipe)
        return "greedy_move", [
            float(GreedyMove().evaluate(env, inst, seed=0)[EPISODE_ENERGY_KEY]) for inst in instances
        ]

    def planner(self, policy: Any, recipe: Recipe, metadata: dict[str, Any]) -> MecLearnedPlanner:
        return MecLearnedPlanner(policy, recipe.env_kwargs, recipe.move_kwargs, metadata=metadata)

    def warm_start(self, model: Any, recipe: Recipe, seed: int) -> None:
        """Behaviour cloning of :func:`armait_envs.mec_moves.best_saving_choice` on ``imitation_episodes`` episodes
        drawn from ``seed`` (cross-entropy; Adam and minibatches as the recipe's ``imitation_learning_rate`` and
        ``imitation_batch_size`` set, by default at 1e-3 on 512 decisions)."""
        if recipe.imitation_episodes <= 0:
            return
        observations, actions = expert_episodes(
            self.moves(recipe), recipe.imitation_episodes, seed, lambda env, obs: best_saving_choice(obs)
        )
        behaviour_clone(
            model.policy,
            observations,
            th.as_tensor(actions),
            recipe.imitation_steps,
            seed,
            lambda distribution, target: -distribution.log_prob(target),
            recipe.imitation_learning_rate,
            recipe.imitation_batch_size,
        )


#: An expert's ``(act, on_reset)`` for :func:`armait.imitation.expert_episodes` on the displacement-action env.
Expert = tuple[Callable[[Any, dict[str, np.ndarray]], np.ndarray], Callable[[Any], None]]


def greedy_move_expert() -> Expert:
    """``greedy_move``'s moves: each UAV toward its target, as a displacement."""
    expert = GreedyMove()

    def act(env: Any, obs: dict[str, np.ndarray]) -> np.ndarray:
        base = env.unwrapped
        return displacement_toward(base.uav_xy, expert.targets(base), base.d_max)

    return act, lambda env: expert.reset(env.unwrapped)


def grid_priced_expert() -> Expert:
    """``grid-priced``'s moves, the strongest non-learned planner: its whole plan is searched at each reset
    (:meth:`armait_envs.mec_search.GridPriced.plan`; it depends on the instance alone), then flown slot by slot."""
    grid, plan = GridPriced(), {}

    def on_reset(env: Any) -> None:
        plan["moves"] = grid.plan(env.unwrapped)

    return lambda env, obs: plan["moves"][env.unwrapped.slot], on_reset


#: The experts a ``"mec-continuous"`` recipe may clone (``Recipe.imitation_expert``), the default first.
CONTINUOUS_EXPERTS: dict[str, Callable[[], Expert]] = {
    GreedyMove.name: greedy_move_expert,
    GridPriced.name: grid_priced_expert,
}


class MecContinuousCase(TrainingCase):
    """Case 1 in the paper's action space: a heading and a distance per UAV and slot, as geofenced displacements
    (:mod:`armait_envs.mec_actions`), stepped in the batched :class:`armait_envs.mec_batched.MecVecEnv` and compared
    with ``greedy_move``. With ``imitation_episodes`` a fresh run first clones an expert's moves
    (:data:`CONTINUOUS_EXPERTS`)."""

    validity_keys = ("episode_boundary_violations", "episode_boundary_stops")
    tgrpo_profile = "process-supervision"
    shares_state = True
    experts = tuple(CONTINUOUS_EXPERTS)

    env_params = MecCase.env_params

    def n_tokens(self, recipe: Recipe) -> int:
        return int(recipe.env_kwargs.get("n_ues", 100)) + int(recipe.env_kwargs.get("n_uavs", 4))  # UEs and UAVs

    def horizon(self, recipe: Recipe) -> int:
        return int(recipe.env_kwargs.get("n_slots", 60))

    def validation_env(self, recipe: Recipe) -> UavMecEnv:
        return UavMecEnv(**recipe.env_kwargs)

    def make_venv(self, recipe: Recipe) -> MecVecEnv:
        shared = recipe.group_size if recipe.shared_state else None
        return MecVecEnv(recipe.group_size * recipe.n_groups, shared_state_group=shared, **recipe.env_kwargs)

    reference = MecCase.reference

    def planner(self, policy: Any, recipe: Recipe, metadata: dict[str, Any]) -> MecContinuousPlanner:
        # The policy's own mean moves: the curve measures what training learned, without the search.
        return MecContinuousPlanner(policy, recipe.env_kwargs, metadata=metadata, search="mean")

    def warm_start(self, model: Any, recipe: Recipe, seed: int) -> None:
        """Behaviour cloning of the recipe's expert (:data:`CONTINUOUS_EXPERTS`) on ``imitation_episodes`` episodes
        drawn from ``seed``: the mean action (``tanh`` of the Gaussian's mean) regressed on the expert's
        displacement, squared error (Adam and minibatches as for ``"mec"``); the exploration noise is left as
        initialised."""
        if recipe.imitation_episodes <= 0:
            return
        env = DisplacementActions(UavMecEnv(**recipe.env_kwargs))
        act, on_reset = CONTINUOUS_EXPERTS[recipe.imitation_expert or self.experts[0]]()
        observations, actions = expert_episodes(env, recipe.imitation_episodes, seed, act, on_reset)
        behaviour_clone(
            model.policy,
            observations,
            th.as_tensor(np.stack(actions)).flatten(1),
            recipe.imitation_steps,
            seed,
            lambda distribution, target: ((distribution.mode() - target) ** 2).sum(dim=1),
            recipe.imitation_learning_rate,
            recipe.imitation_batch_size,
        )


class MecScenario(Scenario):
    """Case 1: UAVs as edge servers (the module docstring)."""

    mission = MEC
    env_id = "armait/UavMec-v0"
    env_class = UavMecEnv
    training_cases = {"mec": MecCase(), "mec-continuous": MecContinuousCase()}

    def area_sides(self, env: Any) -> tuple[float, float]:
        width, height = env.unwrapped.area
        return float(width), float(height)

    def baselines(self, time_limit: float) -> dict[str, Baseline]:
        # with the strongest non-learned ones, which price their moves on the coming slot
        return {name: factory() for name, factory in {**MEC_BASELINES, **PRICED_BASELINES}.items()}

    def shipped_planner(self, env_kwargs: Mapping[str, Any], search: str, device: str) -> Baseline | None:
        # The continuous planner (the paper's actions) first, then the move-choice one, whichever serves the mission.
        config = UavMecEnv(**env_kwargs).config
        # read from the module at each call: which files ship is the checkpoints package's to say
        shipped = (
            (checkpoints.MEC_CONTINUOUS_SHIPPED, checkpoints.load_mec_continuous_planner),
            (checkpoints.MEC_SHIPPED, checkpoints.load_mec_planner),
        )
        for name, load in shipped:
            if checkpoints.shipped_path(name).is_file():
                planner = load(device=device)
                if not planner.mismatches(config):
                    return planner
        return None

    def shipped_words(self, planner: Any, search: str) -> tuple[str, str]:
        # --search is for the route planners; each MEC planner says how it decodes
        return planner.decoding, f"{planner.description}: "

    def recorder(self, env: ArmaitEnv) -> PathRecorder:
        return PathRecorder(env)

    def summary(self, header: list[str], cells: list[list[str]], n_instances: int, learned_label: str) -> str:
        return summary_sentence(header, cells, False, n_instances, learned_label)

    def plan_images(self, comparison: dict[str, Any], anchor: tuple[float, float] | None) -> list[Image]:
        env, first = comparison["env"], comparison["instances"][0]
        return [
            Image(
                f"trajectories_{name}.png",
                f"{name}: UAV trajectories over the UE map, instance 0",
                trajectory_plot(
                    first,
                    comparison["paths"][name],
                    env.coverage_radius,
                    env.area,
                    name,
                    infos[0]["episode_energy_j"],
                    frame=None if anchor is None else mec_frame(anchor, env),
                ),
            )
            for name, infos in comparison["results"].items()
        ]

    def solve(self, args: argparse.Namespace) -> int:
        return solve_mec(args)


SCENARIO = register_scenario(MecScenario())
