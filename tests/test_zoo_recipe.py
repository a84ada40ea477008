"""The rl-zoo path trains as ``armait train-planner`` does: the Case 2 section of ``zoo_configs/tgrpo.yml`` carries
the shipped recipe's settings, and a short seeded run of each, scored on the same validation instances against the
same PyVRP references, closes most of the same gap (a learning check, marked slow: about a minute)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

N_DEVICES = 20
#: 20 rounds of the section's 200 envs (4 groups of G = 50) at N = 20 (24 steps an episode).
TIMESTEPS = 96_000
#: The share of the recipe's own fall in validation gap that the rl-zoo run must make at least.
SHARE_OF_THE_FALL = 0.7


@pytest.mark.slow
def test_the_rl_zoo_section_learns_as_the_shipped_recipe_does(tmp_path: Path) -> None:
    import torch as th

    from armait.planner import LearnedPlanner
    from armait.recipes import RECIPES
    from armait.training import CASES, make_model, train_planner, validation_instances
    from armait.zoo.experiment import run_train
    from sb3_tgrpo import TGRPO

    th.set_num_threads(1)
    recipe = RECIPES["dc50-l6"].with_overrides([f"env.n_devices={N_DEVICES}"])
    state = train_planner(recipe, tmp_path / "recipe", TIMESTEPS, seed=0, chunk_timesteps=TIMESTEPS, pyvrp_s=0.2)
    reference = np.array(state["reference_energy_j"])
    case, instances = CASES["data_collection"], validation_instances(recipe)

    def gap(policy: object) -> float:
        planner = LearnedPlanner(policy, recipe.env_kwargs)
        return float(np.mean(np.array(case.score(planner, recipe, instances)["energy_j"]) / reference - 1.0))

    untrained = gap(make_model(recipe, 0, tmp_path / "fresh").policy)
    recipe_gap = state["curve"][-1]["energy_gap"]

    argv = ["--algo", "tgrpo", "--env", "armait/UavDataCollection-v0", "-n", str(TIMESTEPS), "-f", str(tmp_path)]
    argv += ["--eval-freq", "-1", "--num-threads", "1", "--verbose", "0", "--seed", "0"]
    argv += ["--env-kwargs", f"n_devices:{N_DEVICES}", f"max_devices:{N_DEVICES}"]
    assert run_train(argv) == 0
    run = tmp_path / "tgrpo" / "armait-UavDataCollection-v0_1"
    zoo_gap = gap(TGRPO.load(run / "armait-UavDataCollection-v0.zip", device="cpu").policy)

    assert recipe_gap < untrained  # the reference run learned
    assert untrained - zoo_gap >= SHARE_OF_THE_FALL * (untrained - recipe_gap), (untrained, recipe_gap, zoo_gap)
