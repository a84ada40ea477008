"""The learned Case 1 planner (armait/mec_planner.py) and its training runs (`train-planner --recipe mec100`)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th

from armait.cli import main
from armait.mec_planner import MecLearnedPlanner, make_mec_policy
from armait.planner import LearnedPlanner, make_policy
from armait.recipes import MEC_POLICY, get_recipe
from armait_envs.mec import UavMecEnv
from armait_envs.mec_moves import MecMoveChoice, best_saving_choice

SMALL = {"n_ues": 12, "n_uavs": 2, "n_slots": 3}
TINY_POLICY = {**MEC_POLICY, "d_model": 16, "n_heads": 2, "n_layers": 1}


def tiny_planner() -> MecLearnedPlanner:
    policy = make_mec_policy(SMALL, {}, TINY_POLICY)
    return MecLearnedPlanner(policy, SMALL, {}, metadata={"policy_kwargs": TINY_POLICY})


def test_planner_flies_its_greedy_choices_through_the_env() -> None:
    planner = tiny_planner()
    env = UavMecEnv(**SMALL)
    instance = env.sample_instance(seed=4)
    info = planner.evaluate(env, instance, seed=0)
    # The same choices, made by hand through the wrapper, give the same episode.
    moves = MecMoveChoice(UavMecEnv(**SMALL))
    obs, _ = moves.reset(options={"instance": instance})
    done = False
    while not done:
        action, _ = planner.policy.predict(obs, deterministic=True)
        obs, _, done, _, reference = moves.step(int(action))
    assert info["episode_energy_j"] == pytest.approx(reference["episode_energy_j"])
    assert info["episode_boundary_violations"] == 0
    assert info["solve_time_s"] > 0.0


def test_checkpoint_round_trip_and_foreign_checkpoints(tmp_path) -> None:
    planner = tiny_planner()
    path = planner.save(tmp_path / "mec.pt")
    loaded = MecLearnedPlanner.load(path)
    env = UavMecEnv(**SMALL)
    instance = env.sample_instance(seed=2)
    assert loaded.evaluate(env, instance)["episode_energy_j"] == planner.evaluate(env, instance)["episode_energy_j"]
    case2_kwargs = {"n_devices": 5, "n_uavs": 2}
    case2 = LearnedPlanner(make_policy(case2_kwargs, {"d_model": 16, "n_heads": 2, "n_layers": 1}), case2_kwargs)
    case2.save(tmp_path / "dc.pt")
    with pytest.raises(ValueError, match="is not a Case 1 \\(mec-moves\\) planner checkpoint"):
        MecLearnedPlanner.load(tmp_path / "dc.pt")


def test_planner_refuses_an_env_of_another_fleet() -> None:
    planner = tiny_planner()
    env = UavMecEnv(**{**SMALL, "n_uavs": 3})
    with pytest.raises(ValueError, match="n_uavs=3 differs from the checkpoint's n_uavs=2"):
        planner.evaluate(env, env.sample_instance(seed=0))


def test_mec_recipe_takes_process_supervision_over_the_whole_episode() -> None:
    recipe = get_recipe("mec100")
    arguments = recipe.tgrpo_arguments()
    assert arguments["n_steps"] == 60 * 4 + 1
    assert arguments["process"] and not arguments["distinct_first_actions"]
    assert get_recipe("dc50").tgrpo_arguments()["distinct_first_actions"]


def test_warm_start_clones_the_pricing_expert() -> None:
    from armait.training import CASES
    from sb3_tgrpo import TGRPO

    # Denser than SMALL, so that most decisions have one best move rather than ties.
    dense = {"n_ues": 40, "n_uavs": 2, "n_slots": 4}
    recipe = get_recipe("mec100").with_overrides(
        [f"env.{k}={v}" for k, v in dense.items()]
        + ["imitation_episodes=6", "imitation_steps=300", "group_size=2", "n_groups=1"]
    )
    recipe = recipe.with_overrides([f"policy.{k}={v}" for k, v in TINY_POLICY.items() if k != "encoding"])
    case = CASES["mec"]
    venv = case.make_venv(recipe)
    model = TGRPO("MaitPolicy", venv, policy_kwargs=recipe.policy_kwargs, seed=0, **recipe.tgrpo_arguments())
    moves = case.moves(recipe)

    def expert_log_prob() -> float:
        """Mean log-probability the policy gives the expert's moves along the first cloned episode (seed 0)."""
        obs, _ = moves.reset(seed=0)
        log_probs, done = [], False
        while not done:
            expert = best_saving_choice(obs)
            batch = {key: th.as_tensor(value[None]) for key, value in obs.items()}
            with th.no_grad():
                log_probs.append(float(model.policy.get_distribution(batch).log_prob(th.tensor([expert]))))
            obs, _, done, _, _ = moves.step(expert)
        return float(np.mean(log_probs))

    before = expert_log_prob()
    case.warm_start(model, recipe, seed=0)
    assert before < np.log(0.1) and expert_log_prob() > np.log(0.4)  # from about uniform over 33 candidates


def test_train_planner_runs_and_resumes_a_mec_recipe(tmp_path) -> None:
    run = tmp_path / "mec"
    sets = [f"env.{k}={v}" for k, v in SMALL.items()] + ["group_size=2", "n_groups=2", "n_validation=2"]
    sets += ["imitation_episodes=1", "imitation_steps=5", "policy.d_model=16", "policy.n_heads=2", "policy.n_layers=1"]
    argv = ["train-planner", "--recipe", "mec100", "--out", str(run), "--chunk", "24"]
    argv += [item for s in sets for item in ("--set", s)]
    assert main([*argv, "--timesteps", "24"]) == 0
    first = json.loads((run / "state.json").read_text())
    assert first["reference"] == "greedy_move" and len(first["reference_energy_j"]) == 2
    assert 0.0 < first["warm_start_s"] <= first["wall_s"]  # behaviour cloning counts as training time
    cloned = (run / "cloned.pt").read_bytes()  # the cloned planner, before T-GRPO: the cloning-only row
    assert MecLearnedPlanner.load(run / "cloned.pt").metadata["timesteps"] == 0
    assert main([*argv, "--timesteps", "48"]) == 0
    assert (run / "cloned.pt").read_bytes() == cloned  # a resume clones nothing again
    state = json.loads((run / "state.json").read_text())
    assert state["timesteps"] >= 48 and state["curve"][:1] == first["curve"]
    assert "episode_boundary_violations" in state["curve"][-1]
    planner = MecLearnedPlanner.load(run / "planner.pt")
    assert planner.evaluate(UavMecEnv(**SMALL), UavMecEnv(**SMALL).sample_instance(seed=1))["episode_energy_j"] > 0


def test_the_report_records_the_learned_flight() -> None:
    from armait.evaluation import PathRecorder

    recorder = PathRecorder(UavMecEnv(**SMALL))
    instance = recorder.unwrapped.sample_instance(seed=3)
    info = tiny_planner().evaluate(recorder, instance)
    path = recorder.take(instance)
    assert path.shape == (SMALL["n_slots"] + 1, SMALL["n_uavs"], 2)
    np.testing.assert_allclose(path[-1], info["uav_xy"])


def test_the_shipped_mec_planners_serve_missions_of_their_fleets_and_horizons(monkeypatch: pytest.MonkeyPatch) -> None:
    """The continuous planner first (any N and horizon, up to its 4 UAVs), then the move-choice one (M = 4, 60
    slots); a mission neither serves gets None (and is trained for)."""
    from types import SimpleNamespace

    import armait.checkpoints
    from armait.mec_continuous import MecContinuousPlanner
    from armait.pipeline import shipped_planner

    def served(**kwargs: int):
        return shipped_planner(SimpleNamespace(scenario="mec", env_kwargs=kwargs), "greedy")

    for kwargs in ({"n_ues": 200, "n_uavs": 4}, {"n_uavs": 3}, {"n_uavs": 4, "n_slots": 30}):
        assert isinstance(served(**kwargs), MecContinuousPlanner), kwargs
    assert served(n_uavs=8) is None
    monkeypatch.setattr(armait.checkpoints, "MEC_CONTINUOUS_SHIPPED", "no-such-checkpoint")
    assert isinstance(served(n_ues=200, n_uavs=4), MecLearnedPlanner)
    for kwargs in ({"n_uavs": 3}, {"n_uavs": 4, "n_slots": 30}):
        assert served(**kwargs) is None
