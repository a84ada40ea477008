"""Step-by-step control experiments: Table III and Table II (Case 1, UAV-MEC) and the highway-env benchmark.

- **Table III** (``armait reproduce table3``): A2C (the paper's "AC"), DDPG, SAC, PPO and T-GRPO on
  ``armait/UavMec-v0``, each with the same MAIT features extractor (A2C, PPO and T-GRPO: ``MaitPolicy``, with the
  algorithm's critic where it has one; DDPG and SAC: SB3's ``MultiInputPolicy`` with
  :class:`armait_policies.extractor.MaitExtractor` feeding their own actor and critic networks). Each algorithm's
  other hyperparameters are its rl-zoo config's (``zoo_configs/<algo>.yml``), read when the run starts and
  recorded in the results. The convergence figure plots the held-out episode energy after every chunk against env
  steps and against training wall time.
- **Table II** (``armait reproduce table2``): T-GRPO on the same env with the encoder swapped: Transformer,
  Linformer, Performer, MAIT-1 (70 % attention layers) and MAIT-2 (30 %).
- **highway** (``armait reproduce highway``): ``highway-fast-v0`` with the Kinematics observation (one token per
  vehicle): T-GRPO + MAIT, PPO + MLP and PPO + MAIT at equal env steps; mean return, crash rate and wall time.

Every unit trains in chunks and saves the model (and an off-policy algorithm's replay buffer) after each, so a killed
unit resumes from its last chunk; held-out episodes start from seeds 2^31 + 1000 on, which training never draws.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3 as sb3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise

from armait.evaluation import HELD_OUT_SEED, held_out_instances
from armait.experiments.budgets import ControlBudget, HighwayBudget, budgets_of
from armait.experiments.engines import Unit
from armait.experiments.framework import (
    Experiment,
    figure_png,
    format_mean_std,
    gpus_for,
    mean_std,
    report_header,
)
from armait.pipeline import TrainedPlanner
from armait.resumable import (
    RECORD_FILE,
    STATE_FILE,
    check_identity,
    check_model,
    learn_in_chunks,
    read_record,
    read_state,
)
from armait.zoo.hyperparams import load_hyperparams, resolve_section
from armait.zoo.registry import zoo_config_dir
from armait_envs.contract import evaluate
from armait_envs.mec import UavMecEnv
from armait_envs.mec_actions import DisplacementActions
from armait_envs.mec_baselines import MEC_BASELINES
from armait_envs.mec_batched import MecVecEnv
from armait_envs.mec_search import PRICED_BASELINES
from armait_policies.architectures import ARCHITECTURE_KEYS
from armait_policies.encoders import applicable_options
from armait_policies.extractor import MaitExtractor
from armait_policies.policies import MaitPolicy, extractor_parameters
from sb3_tgrpo import TGRPO

MEC_ENV = "armait/UavMec-v0"
HIGHWAY_ENV = "highway-fast-v0"
#: Paper Table III: episode UE energy (J) per algorithm (PPO is not in the paper's table).
PAPER_TABLE3: dict[str, float | None] = {"A2C": 493.21, "DDPG": 457.79, "SAC": 349.04, "PPO": None, "T-GRPO": 314.53}
#: Paper Table II: episode UE energy (J) and per-episode inference time (s) per encoder.
PAPER_TABLE2: dict[str, tuple[float, float]] = {
    "Transformer": (376.38, 2.25),
    "Linformer": (398.65, 1.54),
    "Performer": (338.43, 1.66),
    "MAIT-1": (317.64, 1.42),
    "MAIT-2": (340.57, 1.15),
}
#: Table II's encoders (``MaitPolicy`` arguments over the budget's policy).
ENCODER_METHODS: dict[str, dict[str, Any]] = {
    "Transformer": {"encoder": "transformer"},
    "Linformer": {"encoder": "linformer"},
    "Performer": {"encoder": "performer"},
    # the budget's own MAIT (its architecture's ratio is 0.7), so that Table III's T-GRPO run is this one
    "MAIT-1": {"attention_ratio": 0.7},
    "MAIT-2": {"encoder": "mait", "attention_ratio": 0.3},
}
#: algorithm name -> its rl-zoo config file (``zoo_configs/<file>.yml``).
ZOO_NAMES = {"A2C": "a2c", "DDPG": "ddpg", "SAC": "sac", "PPO": "ppo", "T-GRPO": "tgrpo"}
OFF_POLICY = ("DDPG", "SAC")
#: rl-zoo keys that are not constructor arguments of the algorithm.
ZOO_ONLY_KEYS = (
    "n_envs",
    "n_timesteps",
    "policy",
    "policy_kwargs",
    "env_kwargs",
    "env_wrapper",
    "noise_type",
    "noise_std",
)
#: The env wrapper of the Case 1 sections: the paper's heading and distance as a geofenced displacement whose zero
#: hovers. Its vectorised equal, stepped in one numpy call, is :class:`armait_envs.mec_batched.MecVecEnv`.
DISPLACEMENT_WRAPPER = "armait_envs.mec_actions.DisplacementActions"

#: Case 1 budgets, one for both tables (Table III's T-GRPO run is Table II's MAIT-1 run), and the highway budgets:
#: ``budgets.control`` and ``budgets.highway`` of ``armait/configuration.yml``, which say why each is as it is.
MEC_BUDGETS: dict[str, ControlBudget] = budgets_of("control", ControlBudget)
HIGHWAY_BUDGETS: dict[str, HighwayBudget] = budgets_of("highway", HighwayBudget)


# ---------------------------------------------------------------------------------------------------- models
def zoo_section(algo: str, env_id: str) -> dict[str, Any]:
    """An algorithm's rl-zoo hyperparameters for an env, checked literal-only and resolved as rl-zoo's runs resolve
    them (:func:`armait.zoo.hyperparams.resolve_section`).

    :param algo: a key of :data:`ZOO_NAMES`
    :param env_id: the section's env id
    """
    name = f"{ZOO_NAMES[algo]}.yml"
    return resolve_section(load_hyperparams(zoo_config_dir() / name)[env_id], env_id, f"{name}:{env_id}")


def episode_length(env_id: str, env_kwargs: dict[str, Any]) -> int:
    """The longest episode of an armait env with these arguments (its ``max_episode_length``)."""
    env = gym.make(env_id, **env_kwargs)
    try:
        return int(env.unwrapped.max_episode_length)
    finally:
        env.close()


def spec_for(algo: str, env_id: str, env_kwargs: dict[str, Any], mait: dict[str, Any] | None, budget: dict) -> dict:
    """Everything that builds one method: the algorithm, its policy and every hyperparameter (JSON-able).

    :param algo: a key of :data:`ZOO_NAMES`
    :param env_id: the gymnasium id
    :param env_kwargs: the env's arguments
    :param mait: the MAIT arguments every method shares, or ``None`` for the rl-zoo config's own policy (an MLP)
    :param budget: the mode's budget (``learning_starts`` and ``timesteps`` size an off-policy replay buffer)
    """
    section = zoo_section(algo, env_id)
    hyper = {key: value for key, value in section.items() if key not in ZOO_ONLY_KEYS}
    if algo == "T-GRPO" and "n_steps" not in hyper:
        # recorded as the env's longest episode, the horizon T-GRPO would take from the env anyway
        hyper["n_steps"] = episode_length(env_id, env_kwargs)
    policy_kwargs = dict(section.get("policy_kwargs") or {})
    if mait is None:
        policy = section["policy"]
    elif algo in OFF_POLICY:
        # their actor and critic keep the config's MLP heads, each on its own MAIT features extractor: T-GRPO's
        policy = "MultiInputPolicy"
        shared = maitpolicy_kwargs(zoo_section("T-GRPO", env_id), mait)
        policy_kwargs = {"net_arch": policy_kwargs.get("net_arch", [256, 256]), "features_extractor": extractor(shared)}
    else:
        policy = "MaitPolicy" if algo == "T-GRPO" else "armait_policies.policies.MaitPolicy"
        policy_kwargs = maitpolicy_kwargs(section, mait)
    timesteps, _ = unit_budget(budget, algo)
    kind = "off_policy" if algo in OFF_POLICY else "on_policy"
    replaced = dict(budget.get(kind) or {})
    n_envs = int(replaced.pop("n_envs", section.get("n_envs", 1)))
    # one dict serves A2C, PPO and T-GRPO: each takes the settings its constructor has (A2C has no minibatches)
    kin = [name for name in ZOO_NAMES if (name in OFF_POLICY) == (algo in OFF_POLICY)]
    taken = {name: inspect.signature(algorithm_class(name).__init__).parameters for name in kin}
    unknown = sorted(key for key in replaced if not any(key in parameters for parameters in taken.values()))
    if unknown:
        raise ValueError(f"budget {kind} settings {unknown} are arguments of none of {kin}")
    replaced = {key: value for key, value in replaced.items() if key in taken[algo]}
    if algo in OFF_POLICY:
        hyper["buffer_size"] = min(int(hyper.get("buffer_size", 1_000_000)), timesteps)
        hyper["learning_starts"] = min(int(hyper.get("learning_starts", 100)), int(budget["learning_starts"]))
    hyper.update(replaced)
    noise = {key: section[key] for key in ("noise_type", "noise_std") if key in section}
    spec = {
        "algo": algo,
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "n_envs": n_envs,
        "policy": policy,
        "policy_kwargs": policy_kwargs,
        "hyperparameters": hyper,
        "noise": noise,
    }
    if section.get("env_wrapper") is not None:
        spec["env_wrapper"] = section["env_wrapper"]
    return spec


def maitpolicy_kwargs(section: dict[str, Any], mait: dict[str, Any]) -> dict[str, Any]:
    """A ``MaitPolicy``'s arguments: the budget's MAIT in place of the section's architecture, and the section's other
    policy settings where the section's own policy is a ``MaitPolicy`` (its head's ``log_std_init``, say).

    :param section: the rl-zoo section (:func:`zoo_section`)
    :param mait: the MAIT arguments every method shares
    """
    own = str(section["policy"]).endswith("MaitPolicy")
    settings = dict(section.get("policy_kwargs") or {}) if own else {}
    return {**{key: value for key, value in settings.items() if key not in ARCHITECTURE_KEYS}, **mait}


def extractor(mait: dict[str, Any]) -> dict[str, Any]:
    """``MaitExtractor`` arguments of a ``MaitPolicy``'s MAIT keywords (its ``extractor_kwargs`` laid flat), for a
    policy that takes the extractor alone (DDPG's and SAC's); the head's keywords (``log_std_init``) are dropped, and
    the features are every UAV's token (``features="agents"``), since their MLP actor maps one vector to all moves."""
    arguments = {key: value for key, value in mait.items() if key not in ("extractor_kwargs", "log_std_init")}
    return {**arguments, **dict(mait.get("extractor_kwargs") or {}), "features": "agents"}


def make_venv(spec: dict[str, Any], seed: int) -> Any:
    """The spec's training VecEnv: Case 1 with displacement actions as the batched ``MecVecEnv`` (the same episodes
    as a ``DummyVecEnv`` of wrapped envs, tests/test_mec_batched.py), anything else through SB3's ``make_vec_env``.

    :param spec: the method (:func:`spec_for`)
    :param seed: seeds the envs
    """
    register_envs()
    wrapper = spec.get("env_wrapper")
    if wrapper == DISPLACEMENT_WRAPPER and spec["env_id"] == MEC_ENV:
        venv = MecVecEnv(spec["n_envs"], **spec["env_kwargs"])
        venv.seed(seed)
        return venv
    if wrapper is not None:
        raise ValueError(f"env_wrapper {wrapper!r} is not one the experiments build (only {DISPLACEMENT_WRAPPER!r})")
    return make_vec_env(spec["env_id"], n_envs=spec["n_envs"], seed=seed, env_kwargs=spec["env_kwargs"])


def register_envs() -> None:
    """Register highway-env's envs with gymnasium (the armait envs registered when :mod:`envs` was imported)."""
    # here, not above: highway-env takes seconds, and every `armait reproduce` imports this module
    import highway_env  # noqa: F401 - registers highway-fast-v0


def algorithm_class(algo: str) -> type:
    """The SB3 (or sb3_tgrpo) class of an algorithm name of :data:`ZOO_NAMES`."""
    return {"A2C": sb3.A2C, "DDPG": sb3.DDPG, "SAC": sb3.SAC, "PPO": sb3.PPO, "T-GRPO": TGRPO}[algo]


def model_policy_kwargs(spec: dict[str, Any]) -> dict[str, Any]:
    """The ``policy_kwargs`` a spec's model is built with (its ``features_extractor`` entry as SB3's class and
    keyword arguments), which a resumed model file must hold too.

    :param spec: the method (:func:`spec_for`)
    """
    policy_kwargs = dict(spec["policy_kwargs"])
    if "features_extractor" in policy_kwargs:
        policy_kwargs["features_extractor_class"] = MaitExtractor
        policy_kwargs["features_extractor_kwargs"] = policy_kwargs.pop("features_extractor")
    return policy_kwargs


def make_model(spec: dict[str, Any], seed: int, venv: Any, device: str = "cpu") -> Any:
    """A fresh model of the spec (the spec's literal values turned into the objects SB3 takes).

    :param spec: the method (:func:`spec_for`)
    :param seed: the model's seed
    :param venv: its training VecEnv
    :param device: the torch device it trains on
    """
    policy_kwargs = model_policy_kwargs(spec)
    policy: Any = spec["policy"]
    if policy == "armait_policies.policies.MaitPolicy":
        policy = MaitPolicy
    hyper = dict(spec["hyperparameters"])
    if spec["noise"].get("noise_type") == "normal":
        # shaped like the whole (n_uavs, 2) action, as armait's rl-zoo layer does
        shape = venv.action_space.shape
        hyper["action_noise"] = NormalActionNoise(np.zeros(shape), spec["noise"]["noise_std"] * np.ones(shape))
    cls = algorithm_class(spec["algo"])
    return cls(policy, venv, seed=seed, device=device, policy_kwargs=policy_kwargs, **hyper)


def train_sb3(
    spec: dict[str, Any],
    seed: int,
    timesteps: int,
    chunk: int,
    run_dir: Path,
    score: Callable[[Any], dict],
    device: str = "cpu",
) -> dict[str, Any]:
    """Train in chunks of ``chunk`` env steps, scoring the held-out episodes after each; resumable by chunk from the
    run's record (:mod:`armait.resumable`: model, replay buffer, generators and state in one ``model.zip``), or once
    from the earlier layout's ``model.zip``, ``state.json`` and ``replay_buffer.pkl``.

    :param spec: the method (:func:`spec_for`)
    :param seed: the training seed
    :param timesteps: the budget in env steps
    :param chunk: env steps between evaluations and saves
    :param run_dir: where the record (and ``state.json``, its readable copy) live
    :param score: ``score(model) -> dict`` of the held-out episodes (the curve's points)
    :param device: the torch device it trains on (the saved model loads on any)
    :return: the final state: timesteps, training wall time and the curve
    :raises ValueError: naming the file, for a record of another method or seed, a model of another architecture or
        env, or a damaged file
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    state_path, model_path, buffer_path = run_dir / STATE_FILE, run_dir / RECORD_FILE, run_dir / "replay_buffer.pkl"
    venv = make_venv(spec, seed)
    identity = {"command": "reproduce", "algo": spec["algo"], "spec": spec, "seed": seed}
    what = f"the {spec['algo']} unit of seed {seed}"
    record = read_record(model_path) if model_path.is_file() else None
    state: dict[str, Any] = {"timesteps": 0, "wall_s": 0.0, "curve": []}
    if record is not None or (model_path.is_file() and state_path.is_file()):
        if record is not None:
            check_identity(record, identity, what)
            state = record.state
        else:
            state = read_state(state_path)
        # SB3's load builds the saved architecture whatever the spec says; its algorithms add their own entries
        check_model(model_path, what, model_policy_kwargs(spec), venv.observation_space, venv.action_space, False)
        model = algorithm_class(spec["algo"]).load(model_path, env=venv, device=device)
        if record is not None:
            record.restore(model)
        elif spec["algo"] in OFF_POLICY and buffer_path.is_file():
            model.load_replay_buffer(buffer_path)
    else:
        model = make_model(spec, seed, venv, device)
    state = learn_in_chunks(model, state, run_dir, timesteps, chunk, lambda m, _: score(m), identity=identity)
    venv.close()
    return state


def mec_score(model: Any, env_kwargs: dict[str, Any], count: int, env_wrapper: str | None = None) -> dict[str, Any]:
    """Deterministic episodes of a model on the held-out MEC instances, scored by the env.

    :param model: the SB3 model
    :param env_kwargs: the MEC env's arguments
    :param count: held-out instances
    :param env_wrapper: the spec's env wrapper (:data:`DISPLACEMENT_WRAPPER` or ``None``)
    """
    base = UavMecEnv(**env_kwargs)
    env = DisplacementActions(base) if env_wrapper == DISPLACEMENT_WRAPPER else base
    cases = held_out_instances(base, count)
    _, infos = evaluate(TrainedPlanner(model), env, cases, "learned", seed=0)
    return {
        "energy_j": float(np.mean([info["episode_energy_j"] for info in infos])),
        "boundary_violations": float(np.mean([info["episode_boundary_violations"] for info in infos])),
        "inference_s": float(np.mean([info["solve_time_s"] for info in infos])),
    }


def highway_score(model: Any, env_kwargs: dict[str, Any], count: int) -> dict[str, Any]:
    """Deterministic held-out highway episodes: mean return, crash rate, episode length.

    :param model: the SB3 model
    :param env_kwargs: highway-env's arguments (its ``config``)
    :param count: episodes
    """
    register_envs()
    env = gym.make(HIGHWAY_ENV, **env_kwargs)
    returns, crashes, lengths = [], [], []
    for k in range(count):
        obs, _ = env.reset(seed=HELD_OUT_SEED + k)
        done, total, steps, info = False, 0.0, 0, {}
        while not done:
            obs, reward, terminated, truncated, info = env.step(model.predict(obs, deterministic=True)[0])
            total, steps, done = total + float(reward), steps + 1, terminated or truncated
        returns.append(total)
        crashes.append(bool(info.get("crashed", False)))
        lengths.append(steps)
    env.close()
    return {"return": float(np.mean(returns)), "crash_rate": float(np.mean(crashes)), "length": float(np.mean(lengths))}


def evaluation_count(budget: dict[str, Any], scorer: str) -> int:
    """Held-out episodes per evaluation: highway episodes, or MEC instances.

    :param budget: the mode's budget
    :param scorer: ``"mec"`` or ``"highway"``
    """
    return int(budget["n_episodes"] if scorer == "highway" else budget["n_instances"])


def unit_budget(budget: dict[str, Any], algo: str) -> tuple[int, int]:
    """(timesteps, chunk) of one method's runs: the budget's ``timesteps_of`` for the algorithms it names.

    :param budget: the mode's budget
    :param algo: a key of :data:`ZOO_NAMES`
    """
    timesteps = int(budget.get("timesteps_of", {}).get(algo, budget["timesteps"]))
    return timesteps, min(int(budget["chunk"]), timesteps)


def train_unit(spec: dict, seed: int, budget: dict, run_dir: Path, scorer: str, device: str) -> dict[str, Any]:
    """One (method, seed): train, scoring after every chunk; the result is the final state.

    :param spec: the method (:func:`spec_for`)
    :param seed: the training seed
    :param budget: the mode's budget
    :param run_dir: the training run's folder
    :param scorer: ``"mec"`` (held-out MEC instances) or ``"highway"`` (held-out highway episodes)
    :param device: the torch device it trains on
    """
    count = evaluation_count(budget, scorer)
    if scorer == "mec":
        score = partial(mec_score, env_kwargs=spec["env_kwargs"], count=count, env_wrapper=spec.get("env_wrapper"))
    else:
        score = partial(highway_score, env_kwargs=spec["env_kwargs"], count=count)
    timesteps, chunk = unit_budget(budget, spec["algo"])
    return train_sb3(spec, seed, timesteps, chunk, run_dir, score, device)


def anchor_unit(name: str, env_kwargs: dict[str, Any], count: int) -> dict[str, Any]:
    """A non-learned MEC baseline (:data:`armait_envs.mec_baselines.MEC_BASELINES`,
    :data:`armait_envs.mec_search.PRICED_BASELINES`) on the held-out instances.

    :param name: the baseline's name
    :param env_kwargs: the MEC env's arguments
    :param count: held-out instances
    """
    env = UavMecEnv(**env_kwargs)
    cases = held_out_instances(env, count)
    row, _ = evaluate({**MEC_BASELINES, **PRICED_BASELINES}[name](), env, cases, name, seed=0)
    return {"energy_j": row["episode_energy_j"], "inference_s": row["solve_time_s"]}


# ---------------------------------------------------------------------------------------------------- experiments
#: The strongest non-learned rows first (issue 36): the priced search over a fixed grid, and the one-step pricing
#: expert.
MEC_ANCHORS = ("grid-priced", "one_step_pricing", "greedy_move", "kmeans_hover", "hover", "random_moves", "all_local")
#: The anchor a learned row must beat to count as having learned (issue 24): every UAV hovers where it starts.
NO_LEARNING_ANCHOR = "hover"


def table3_settings(mode: str) -> dict[str, Any]:
    """The budget and every method's spec of a mode. T-GRPO's spec is Table II's MAIT-1 spec, so its runs are
    shared (``shared``: method -> (experiment, method) whose units it reads).

    :param mode: one of :data:`armait.experiments.framework.MODES`
    """
    budget = MEC_BUDGETS[mode].as_dict()
    methods = {algo: spec_for(algo, MEC_ENV, budget["env"], budget["policy"], budget) for algo in ZOO_NAMES}
    shared = {}
    if methods["T-GRPO"] == table2_settings(mode)["methods"]["MAIT-1"]:
        shared["T-GRPO"] = ("table2", "MAIT-1")
    return {"mode": mode, "budget": budget, "methods": methods, "shared": shared}


def run_source(settings: dict[str, Any], name: str, method: str) -> tuple[str, str]:
    """The (experiment, method) whose units hold a method's runs: its own, or the shared one's.

    :param settings: the experiment's settings
    :param name: the experiment
    :param method: one of its methods
    """
    experiment, source = settings.get("shared", {}).get(method, (name, method))
    return str(experiment), str(source)


def table2_settings(mode: str) -> dict[str, Any]:
    """The budget and every method's spec of a mode.

    :param mode: one of :data:`armait.experiments.framework.MODES`
    """
    budget = MEC_BUDGETS[mode].as_dict()
    methods = {}
    for name, encoder in ENCODER_METHODS.items():
        policy = {**budget["policy"], **encoder}
        if "encoder_kwargs" in policy:  # the budget's options are the MAIT's: each encoder takes those that apply
            chosen = policy.get("encoder", extractor_parameters()["encoder"].default)
            policy["encoder_kwargs"] = applicable_options(chosen, policy["encoder_kwargs"])
        methods[name] = spec_for("T-GRPO", MEC_ENV, budget["env"], policy, budget)
    return {"mode": mode, "budget": budget, "methods": methods}


def highway_settings(mode: str) -> dict[str, Any]:
    """The budget and every method's spec of a mode.

    :param mode: one of :data:`armait.experiments.framework.MODES`
    """
    budget = HIGHWAY_BUDGETS[mode].as_dict()
    tgrpo = zoo_section("T-GRPO", HIGHWAY_ENV)
    env_kwargs, mait = tgrpo["env_kwargs"], dict(tgrpo["policy_kwargs"])
    methods = {
        "T-GRPO+MAIT": spec_for("T-GRPO", HIGHWAY_ENV, env_kwargs, mait, budget),
        "PPO+MLP": spec_for("PPO", HIGHWAY_ENV, env_kwargs, None, budget),
        "PPO+MAIT": spec_for("PPO", HIGHWAY_ENV, env_kwargs, mait, budget),
    }
    return {"mode": mode, "budget": budget, "methods": methods}


def control_units(name: str, scorer: str, anchors: tuple[str, ...]) -> Callable[[dict, list[int]], list[Unit]]:
    """The units of a control experiment: every (method, seed) trained and scored, then the anchors.

    :param name: the experiment (the units' folder)
    :param scorer: ``"mec"`` or ``"highway"`` (:func:`train_unit`)
    :param anchors: the MEC baselines scored beside the methods
    """

    def units(settings: dict[str, Any], seeds: list[int]) -> list[Unit]:
        budget, mode = settings["budget"], settings["mode"]
        out = []
        for method, spec in settings["methods"].items():
            experiment, source = run_source(settings, name, method)
            for seed in seeds:
                # what the result depends on (not the budget's time-estimate speeds)
                timesteps, chunk = unit_budget(budget, spec["algo"])
                config = {"spec": spec, "seed": seed, "timesteps": timesteps, "chunk": chunk}
                config["evaluation"] = evaluation_count(budget, scorer)
                run_dir = Path(settings["runs_folder"]) / f"{experiment}-{mode}" / f"{source}-s{seed}"
                run = partial(train_unit, spec, seed, budget, run_dir, scorer, settings["device"])
                speed = budget["steps_per_s"]
                if isinstance(speed, dict):
                    speed = speed["off_policy" if spec["algo"] in OFF_POLICY else "on_policy"]
                estimate = timesteps / speed
                path = f"{experiment}-{mode}/train/{source}-s{seed}.json"
                out.append(Unit(path, config, run, estimate, gpus=gpus_for(settings["device"])))
        env_kwargs = next(iter(settings["methods"].values()))["env_kwargs"]
        for anchor in anchors:
            config = {"env": env_kwargs, "instances": budget["n_instances"], "held_out_seed": HELD_OUT_SEED}
            run = partial(anchor_unit, anchor, env_kwargs, budget["n_instances"])
            out.append(Unit(f"{name}-{mode}/anchor/{anchor}.json", config, run, 10.0 * budget["n_instances"]))
        return out

    return units


def control_summary(
    name: str, metrics: tuple[str, ...], anchors: tuple[str, ...]
) -> Callable[[dict, dict[str, dict]], dict[str, Any]]:
    """The summary of a control experiment: per method, mean +- std over seeds of the final point's metrics.

    :param name: the experiment (the units' folder)
    :param metrics: the curve keys summarised
    :param anchors: the anchor units listed beside the methods
    """

    def summarise(settings: dict[str, Any], results: dict[str, dict[str, Any]]) -> dict[str, Any]:
        mode = settings["mode"]
        rows = []
        for method in settings["methods"]:
            experiment, source = run_source(settings, name, method)
            prefix = f"{experiment}-{mode}/train/{source}-s"
            runs = [result for path, result in results.items() if path.startswith(prefix)]
            row: dict[str, Any] = {"method": method, "train_wall_s": mean_std([run["wall_s"] for run in runs])}
            # on-policy methods stop after whole rollouts (T-GRPO: rounds of whole episodes), so record what they took
            row["timesteps"] = mean_std([run["timesteps"] for run in runs])
            row.update({metric: mean_std([run["curve"][-1][metric] for run in runs]) for metric in metrics})
            row["curves"] = [run["curve"] for run in runs]
            rows.append(row)
        anchor_rows = [{"method": a, **results[f"{name}-{mode}/anchor/{a}.json"]} for a in anchors]
        return {"rows": rows, "anchors": anchor_rows}

    return summarise


def control_header(summary: dict[str, Any], what: str) -> list[str]:
    """:func:`armait.experiments.framework.report_header` with the budget line of a control experiment."""
    budget = summary["settings"]["budget"]
    steps = f"{budget['timesteps']:,} env steps per method and seed"
    algos = {spec["algo"] for spec in summary["settings"]["methods"].values()}
    fewer = {algo: value for algo, value in budget.get("timesteps_of", {}).items() if algo in algos}
    if fewer:
        listed = ", ".join(f"{algo} {value:,}" for algo, value in fewer.items())
        steps += f" ({listed}: their steps cost far more here)"
    return report_header(
        summary,
        f"{what}; seeds {summary['seeds']}; {steps}; deterministic held-out episodes after every chunk of "
        f"{budget['chunk']:,} steps",
    )


def energy_ordering(rows: list[dict[str, Any]], paper: dict[str, Any]) -> str:
    """Our ordering by energy against the paper's, over the methods the paper reports."""
    ranked = [r["method"] for r in sorted(rows, key=lambda r: r["energy_j"]["mean"]) if paper.get(r["method"])]

    def energy(method: str) -> float:
        value = paper[method]
        return value[0] if isinstance(value, tuple) else value

    theirs = sorted((m for m in paper if paper[m] is not None), key=energy)
    verdict = "agrees with" if ranked == theirs else "**differs from**"
    ours, paper_order = " < ".join(ranked), " < ".join(theirs)
    return f"Ordering by energy (least first): ours {ours}; the paper's {paper_order}. Ours {verdict} the paper's."


def learned(row: dict[str, Any], hover: float | None) -> str:
    """Whether a method's runs ended below hovering, seed by seed: ``"yes (2 / 2 seeds)"``, or ``"no: ..."`` saying
    how many did not (a row that did not learn says so in its own cell).

    :param row: a summary row (its ``curves``, one per seed)
    :param hover: the hover anchor's energy, or ``None`` where the experiment did not score it
    """
    if hover is None:
        return "-"
    finals = [curve[-1]["energy_j"] for curve in row["curves"]]
    below = sum(energy < hover for energy in finals)
    if below == len(finals):
        return f"yes ({below} / {len(finals)} seeds)"
    return f"no: did not learn in {len(finals) - below} / {len(finals)} seeds"


def mec_markdown(paper: dict[str, Any], what: str) -> Callable[[dict[str, Any]], str]:
    """The Markdown report of a Case 1 table.

    :param paper: the paper's numbers per method (energy, or (energy, time))
    :param what: one line on what was trained
    """

    def markdown(summary: dict[str, Any]) -> str:
        env = summary["settings"]["budget"]["env"]
        lines = control_header(summary, what) + [
            f"Episode UE energy (J) on {summary['settings']['budget']['n_instances']} held-out instances of "
            f"armait/UavMec-v0 (N = {env['n_ues']} UEs, M = {env['n_uavs']}, {env['n_slots']} slots; every method "
            "acts in displacement actions, docs/mec.md), scored by the env, mean +- std over seeds. Our env's energy "
            "scale is not the paper's (see docs/mec.md).",
            "",
            "| method | energy (J) | paper (J) | learned: below hover | boundary violations | inference per episode "
            "(s) | training (s) | env steps |",
            "|---|---|---|---|---|---|---|---|",
        ]
        hover = next((row["energy_j"] for row in summary["anchors"] if row["method"] == NO_LEARNING_ANCHOR), None)
        for row in summary["rows"]:
            value = paper.get(row["method"])
            theirs = "-" if value is None else f"{value[0] if isinstance(value, tuple) else value:.2f}"
            lines.append(
                f"| {row['method']} | {format_mean_std(row['energy_j'], 0)} | {theirs} | {learned(row, hover)} | "
                f"{row['boundary_violations']['mean']:.1f} | {format_mean_std(row['inference_s'])} | "
                f"{row['train_wall_s']['mean']:.0f} | {row['timesteps']['mean']:,.0f} |"
            )
        for row in summary["anchors"]:
            lines.append(f"| {row['method']} | {row['energy_j']:.0f} | - | - | - | {row['inference_s']:.2f} | - | - |")
        lines += ["", energy_ordering(summary["rows"], paper), ""]
        return "\n".join(lines)

    return markdown


def convergence_plot(metric: str, label: str) -> Callable[[dict[str, Any]], bytes]:
    """Each method's mean curve (over seeds) against env steps and against training wall time.

    :param metric: the curve key plotted
    :param label: its axis label
    """

    def plot(summary: dict[str, Any]) -> bytes:
        import matplotlib  # here, not above: importing a module must choose no backend

        matplotlib.use("Agg")
        from matplotlib import pyplot as plt

        figure, (steps, wall) = plt.subplots(1, 2, figsize=(11, 4))
        for row in summary["rows"]:
            length = min(len(curve) for curve in row["curves"])
            points = {
                key: np.mean([[point[key] for point in curve[:length]] for curve in row["curves"]], axis=0)
                for key in ("timesteps", "wall_s", metric)
            }
            steps.plot(points["timesteps"], points[metric], marker=".", label=row["method"])
            wall.plot(points["wall_s"] / 60, points[metric], marker=".", label=row["method"])
        styles = ((0, (5, 1)), (0, (3, 1, 1, 1)), ":", "--", "-.", (0, (1, 4)))  # all_local, far above, is left out
        for row, style in zip(summary["anchors"], styles, strict=False):
            steps.axhline(row[metric], linestyle=style, color="grey", label=row["method"])
            wall.axhline(row[metric], linestyle=style, color="grey")
        steps.set_xlabel("env steps")
        wall.set_xlabel("training wall time (min)")
        for axis in (steps, wall):
            axis.set_ylabel(label)
            axis.grid(alpha=0.3)
        steps.legend(fontsize=8)
        figure.suptitle(summary["title"])
        return figure_png(figure)

    return plot


def highway_markdown(summary: dict[str, Any]) -> str:
    lines = control_header(summary, "highway-fast-v0, Kinematics observation (10 vehicles x 5 features)") + [
        f"{summary['settings']['budget']['n_episodes']} held-out episodes per run, mean +- std over seeds.",
        "",
        "| method | mean return | crash rate | training (s) | env steps |",
        "|---|---|---|---|---|",
    ]
    for row in summary["rows"]:
        lines.append(
            f"| {row['method']} | {format_mean_std(row['return'])} | {format_mean_std(row['crash_rate'])} | "
            f"{format_mean_std(row['train_wall_s'], 0)} | {row['timesteps']['mean']:,.0f} |"
        )
    return "\n".join([*lines, ""])


TABLE3 = Experiment(
    "table3",
    "Table III: A2C, DDPG, SAC, PPO and T-GRPO on Case 1 (UAV-MEC), each with the MAIT features extractor",
    table3_settings,
    control_units("table3", "mec", MEC_ANCHORS),
    control_summary("table3", ("energy_j", "boundary_violations", "inference_s"), MEC_ANCHORS),
    mec_markdown(PAPER_TABLE3, "Case 1, each algorithm with its rl-zoo hyperparameters and the same MAIT extractor"),
    convergence_plot("energy_j", "held-out episode UE energy (J)"),
)
TABLE2 = Experiment(
    "table2",
    "Table II: T-GRPO on Case 1 (UAV-MEC) with Transformer, Linformer, Performer, MAIT-1 and MAIT-2 encoders",
    table2_settings,
    control_units("table2", "mec", MEC_ANCHORS),
    control_summary("table2", ("energy_j", "boundary_violations", "inference_s"), MEC_ANCHORS),
    mec_markdown(PAPER_TABLE2, "Case 1, T-GRPO with its rl-zoo hyperparameters, only the encoder differs"),
    convergence_plot("energy_j", "held-out episode UE energy (J)"),
)
HIGHWAY = Experiment(
    "highway",
    "highway-fast-v0: T-GRPO + MAIT, PPO + MLP and PPO + MAIT at equal env steps",
    highway_settings,
    control_units("highway", "highway", ()),
    control_summary("highway", ("return", "crash_rate"), ()),
    highway_markdown,
    convergence_plot("return", "held-out mean return"),
    # its default budget takes about 3.4 h one unit at a time (docs/paper_results.md), so two units run at once
    workers=2,
)
