"""Replay a trained rl-zoo agent for one episode and save a plot of its trajectories (PNG).

What gets drawn depends on the env:

- ``armait/UavDataCollection*``: the devices, the depot and each UAV's closed route (the final ``info["routes"]``
  over the instance that ``reset(seed)`` drew, from ``sample_instance(seed)``);
- ``armait/UavMec-v0``: the UEs and each UAV's flown path (``info["uav_xy"]`` of every slot);
- any env whose ``unwrapped.vehicle`` has a ``position`` (highway-env): the ego vehicle's path.

The env is built with the run's env kwargs as rl-zoo resolved them: ``config.yml``'s ``env_kwargs`` (the YAML's, or
``--env-kwargs`` when the YAML had some), else ``args.yml``'s (``--env-kwargs`` alone). Both files are read with
bounded aliases and without constructing Python objects; a file that is not YAML, not a mapping, or whose
``env_kwargs`` is not a mapping or does not build the env, is refused by name, as is a model file that does not load.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from huggingface_sb3 import EnvironmentName
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

from armait.zoo.hyperparams import BoundedSafeLoader, load_yaml
from armait.zoo.registry import register_zoo


@dataclass
class Episode:
    """What one replayed episode left for the plot.

    :param env_id: the env id.
    :param seed: the reset seed (it fixes the instance).
    :param episode_return: the sum of rewards.
    :param final_info: the ``info`` of the last step.
    :param path: per-step positions of the moving agents, shape (steps + 1, agents, 2), or ``None``.
    :param instance: the instance the episode ran on, when the env exposes ``sample_instance``.
    """

    env_id: str
    seed: int
    episode_return: float
    final_info: dict[str, Any]
    path: np.ndarray | None = None
    instance: dict[str, np.ndarray] | None = None


def find_run(log_folder: str | Path, algo: str, env_id: str, exp_id: int = 0) -> Path:
    """The run folder ``<log_folder>/<algo>/<env>_<exp_id>`` (``exp_id`` 0: the latest run).

    :raises ValueError: naming the folder when it does not exist.
    """
    base = Path(log_folder) / algo
    env_name = str(EnvironmentName(env_id))
    if exp_id == 0:
        runs = [
            int(path.name.rsplit("_", 1)[1])
            for path in base.glob(f"{env_name}_*")
            if path.name.rsplit("_", 1)[1].isdigit()
        ]
        if not runs:
            raise ValueError(f"no run of {algo} on {env_id} under {base}")
        exp_id = max(runs)
    run = base / f"{env_name}_{exp_id}"
    if not run.is_dir():
        raise ValueError(f"exp_id {exp_id}: run folder {run} does not exist")
    return run


class _TagsAsTextLoader(BoundedSafeLoader):
    """A bounded safe loader that turns any python tag (an optimizer class the algorithm added to ``policy_kwargs``,
    ...) into the text of the tag instead of constructing the object, but for the two plain containers rl-zoo's
    ``yaml.dump`` writes: ``args.yml``'s ``OrderedDict`` (a list of pairs) and a tuple."""


def _tag_as_text(loader: yaml.SafeLoader, suffix: str, node: yaml.Node) -> str:
    value = loader.construct_scalar(node) if isinstance(node, yaml.ScalarNode) else ""
    return f"!{suffix}{' ' + value if value else ''}"


def _ordered_dict_as_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict[str, Any]:
    """``OrderedDict([[key, value], ...])`` as rl-zoo's ``args.yml`` holds it: the apply's one argument, the pairs."""
    arguments = loader.construct_sequence(node, deep=True) if isinstance(node, yaml.SequenceNode) else None
    pairs = arguments[0] if arguments and len(arguments) == 1 and isinstance(arguments[0], list) else None
    if pairs is None or not all(
        isinstance(pair, list) and len(pair) == 2 and isinstance(pair[0], str) for pair in pairs
    ):
        raise yaml.constructor.ConstructorError(
            None, None, "holds an OrderedDict that is not a list of [name, value] pairs", node.start_mark
        )
    return dict(pairs)


def _tuple(loader: yaml.SafeLoader, node: yaml.Node) -> tuple[Any, ...]:
    if not isinstance(node, yaml.SequenceNode):
        raise yaml.constructor.ConstructorError(None, None, "holds a python/tuple that is not a list", node.start_mark)
    return tuple(loader.construct_sequence(node, deep=True))


_TagsAsTextLoader.add_multi_constructor("tag:yaml.org,2002:python/", _tag_as_text)
# exact tags win over the multi constructor
_TagsAsTextLoader.add_constructor(
    "tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict_as_dict
)
_TagsAsTextLoader.add_constructor("tag:yaml.org,2002:python/tuple", _tuple)


def read_run_config(path: str | Path) -> dict[str, Any]:
    """A run's ``config.yml`` or ``args.yml`` (what rl-zoo saved), read without constructing Python objects.

    :param path: the file.
    :return: the mapping; python-tagged values come back as their tag text (an ``OrderedDict`` as a dict).
    :raises ValueError: naming the file when it is not YAML within the bounds of
        :func:`~armait.zoo.hyperparams.load_yaml`, or not a mapping.
    """
    with Path(path).open() as stream:
        config = load_yaml(stream, str(path), loader=_TagsAsTextLoader)
    if config is None:
        return {}
    if not isinstance(config, dict):
        raise ValueError(f"{path}: expected a mapping, got {type(config).__name__} (is it rl-zoo's file?)")
    return config


def run_env_kwargs(run: Path, env_id: str) -> tuple[dict[str, Any], Path | None]:
    """The env kwargs of a run as rl-zoo resolved them, and the file they came from.

    rl-zoo saves the YAML's ``env_kwargs`` in ``config.yml``, replaced by ``--env-kwargs`` when both are given;
    ``--env-kwargs`` alone is in ``args.yml`` only.

    :param run: the run folder.
    :param env_id: its env id.
    :return: the kwargs and their file (``None``: the env's defaults).
    :raises ValueError: naming the file whose content is not a mapping, or whose ``env_kwargs`` is not one.
    """
    params = run / str(EnvironmentName(env_id))
    found: dict[str, Any] = {}
    for name in ("config.yml", "args.yml"):
        path = params / name
        if path.is_file():
            found[name] = read_run_config(path)  # both read, so that a broken one is named whichever is used
    for name, config in found.items():
        env_kwargs = config.get("env_kwargs")
        if env_kwargs is None:
            continue
        if not isinstance(env_kwargs, dict) or not all(isinstance(key, str) for key in env_kwargs):
            raise ValueError(
                f"{params / name}: env_kwargs must be a mapping of names, got {type(env_kwargs).__name__} "
                f"{str(env_kwargs)[:80]!r}"
            )
        return dict(env_kwargs), params / name
    return {}, None


def _positions(env: gym.Env, info: dict[str, Any], done: bool) -> np.ndarray | None:
    """Positions (agents, 2) after a step: the MEC env's ``info["uav_xy"]``, else a highway ego vehicle's."""
    if "uav_xy" in info:
        return np.asarray(info["uav_xy"], dtype=float)
    vehicle = getattr(env.unwrapped, "vehicle", None)
    if done or vehicle is None or not hasattr(vehicle, "position"):
        return None  # after the last step DummyVecEnv has already reset the env: its state is the next episode's
    return np.asarray(vehicle.position, dtype=float)[None, :]


def replay(
    model: Any,
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    seed: int = 0,
    deterministic: bool = True,
    vec_normalize_path: str | Path | None = None,
) -> Episode:
    """Run ``model`` for one episode of ``env_id`` and record what :func:`plot_episode` draws.

    :param model: a loaded SB3 algorithm.
    :param env_id: the env id.
    :param env_kwargs: the env's constructor arguments (those of the training run).
    :param seed: the reset seed.
    :param deterministic: act with the distribution's mode.
    :param vec_normalize_path: ``vecnormalize.pkl`` of the run, when it normalised observations.
    :return: the episode.
    """
    env = gym.make(env_id, **(env_kwargs or {}))
    venv: VecEnv = DummyVecEnv([lambda: env])
    if vec_normalize_path is not None and os.path.isfile(vec_normalize_path):
        venv = VecNormalize.load(str(vec_normalize_path), venv)
        venv.training, venv.norm_reward = False, False
    venv.seed(seed)
    obs = venv.reset()
    start = _positions(env, venv.reset_infos[0], done=False)
    path = [] if start is None else [start]
    episode_return, done, info = 0.0, False, {}
    while not done:
        action, _ = model.predict(obs, deterministic=deterministic)
        obs, reward, dones, infos = venv.step(action)
        episode_return += float(reward[0])
        done, info = bool(dones[0]), infos[0]
        position = _positions(env, info, done)
        if path and position is not None:
            path.append(position)
    sample_instance = getattr(env.unwrapped, "sample_instance", None)
    instance = sample_instance(seed) if callable(sample_instance) else None
    venv.close()
    return Episode(env_id, seed, episode_return, dict(info), np.stack(path) if path else None, instance)


def plot_episode(episode: Episode, out: str | Path) -> Path:
    """Save the episode's trajectory plot as a PNG.

    :param episode: a replayed episode.
    :param out: the PNG path.
    :return: ``out``.
    :raises ValueError: when the episode has neither routes nor positions to draw.
    """
    import matplotlib

    from armait_envs.plotting import finish_axes, new_map, plot_routes

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    title = f"{episode.env_id}, seed {episode.seed}: return {episode.episode_return:.4g}"
    if "routes" in episode.final_info and episode.instance is not None:
        figure = plot_routes(episode.instance, episode.final_info["routes"], title=title)
    elif episode.path is not None:
        figure, axes = new_map()
        if episode.instance is not None and "ue_xy" in episode.instance:
            ues = episode.instance["ue_xy"]
            axes.scatter(ues[:, 0], ues[:, 1], s=8, c="grey", label=f"UEs ({len(ues)})")
        colours = matplotlib.colormaps["tab10"]
        agent_name = "UAV" if "uav_xy" in episode.final_info else "vehicle"
        for agent in range(episode.path.shape[1]):
            xy = episode.path[:, agent]
            axes.plot(xy[:, 0], xy[:, 1], "-", lw=1.2, color=colours(agent % 10), label=f"{agent_name} {agent}")
            axes.scatter(xy[:1, 0], xy[:1, 1], marker="o", s=30, color=colours(agent % 10))
            axes.scatter(xy[-1:, 0], xy[-1:, 1], marker="^", s=50, color=colours(agent % 10))
        finish_axes(figure, axes, title, equal=episode.instance is not None)
    else:
        raise ValueError(f"{episode.env_id}: the episode has no routes and no positions to plot")
    figure.savefig(out, dpi=120)  # a plain Figure: Agg renders it, and nothing holds it once it goes out of scope
    return out


def _shapes(space: gym.Space) -> Any:
    """A space's shapes (a ``Dict`` space's by key): what a model and an env must agree on."""
    if isinstance(space, gym.spaces.Dict):
        return {key: _shapes(sub) for key, sub in space.spaces.items()}
    return tuple(space.shape) if space.shape is not None else type(space).__name__


def enjoy(
    algo: str,
    env_id: str,
    log_folder: str | Path = "logs",
    exp_id: int = 0,
    load_best: bool = False,
    seed: int = 0,
    deterministic: bool = True,
    out: str | Path | None = None,
) -> Path:
    """Load a run of ``train.py``, replay one episode and save its trajectory plot.

    :param algo: the algorithm key (``tgrpo``, ``ppo``, ...).
    :param env_id: the env id.
    :param log_folder: ``train.py``'s ``-f`` folder.
    :param exp_id: the run number (0: the latest).
    :param load_best: load ``best_model.zip`` (kept by the evaluation callback) instead of the final model.
    :param seed: the reset seed (it fixes the instance).
    :param deterministic: act with the distribution's mode.
    :param out: the PNG path (default: ``<run>/trajectory_seed<seed>.png``).
    :return: the PNG path.
    """
    from rl_zoo3.utils import ALGOS

    register_zoo()
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {sorted(ALGOS)}, got {algo!r}")
    run = find_run(log_folder, algo, env_id, exp_id)
    model_path = run / ("best_model.zip" if load_best else f"{EnvironmentName(env_id)}.zip")
    if not model_path.is_file():
        raise ValueError(f"no model at {model_path}")
    if out is not None:  # the plot is written in place: never over the model, its config or a shipped file
        from armait.outputs import check_output_target

        saved = run / str(EnvironmentName(env_id))
        inputs = {"model": model_path, "config.yml": saved / "config.yml", "args.yml": saved / "args.yml"}
        check_output_target(out, "--out", {**inputs, "vecnormalize.pkl": saved / "vecnormalize.pkl"})
    env_kwargs, source = run_env_kwargs(run, env_id)
    try:
        env = gym.make(env_id, **env_kwargs)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{source or env_id}: env_kwargs {env_kwargs} do not build {env_id}: {error}") from None
    observation_space = env.observation_space
    env.close()
    try:
        model = ALGOS[algo].load(str(model_path), device="cpu")
    except Exception as error:  # noqa: BLE001 - a zip, pickles and tensors can each fail in their own way
        raise ValueError(f"cannot load the model {model_path}: {type(error).__name__}: {error}") from None
    if _shapes(model.observation_space) != _shapes(observation_space):
        raise ValueError(
            f"the model {model_path} observes {_shapes(model.observation_space)}, but {env_id} with the env_kwargs "
            f"of {source or 'its defaults'} ({env_kwargs}) gives {_shapes(observation_space)}"
        )
    episode = replay(
        model,
        env_id,
        env_kwargs,
        seed=seed,
        deterministic=deterministic,
        vec_normalize_path=run / str(EnvironmentName(env_id)) / "vecnormalize.pkl",
    )
    out_path = plot_episode(episode, out or run / f"trajectory_seed{seed}.png")
    print(f"{env_id} seed {seed}: return {episode.episode_return:.6g}; plot {out_path}")
    return out_path
