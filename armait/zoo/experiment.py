"""rl-zoo3's trainer with armait's defaults, literal-only configs, resumable studies and heartbeat storages.

:class:`ArmaitExperimentManager` is rl-zoo3's ``ExperimentManager`` with these changes:

- the hyperparameter section a run uses is checked with :func:`~armait.zoo.hyperparams.check_literal` before
  rl-zoo eval()s its strings, and resolved with :func:`~armait.zoo.hyperparams.resolve_section` (``architecture:``
  from ``architectures.yml``, the env's static node features); the YAML file is read with bounded aliases
  (:func:`~armait.zoo.hyperparams.load_yaml`) before rl-zoo reads it, and its ``n_envs`` (or ``-params n_envs``) is
  bounded before any env is built;
- ``-params``, ``--env-kwargs`` and ``--eval-env-kwargs`` values are parsed as literals
  (:func:`parse_store_dict`), where rl-zoo's ``StoreDict`` would eval() them;
- a study records the problem it ranks trials on (env id, env kwargs, budget) and refuses a worker with another one
  (:func:`~armait.zoo.tune.check_study_problem`); a T-GRPO study whose ``-n`` is below one round is refused;
- ``--trial-id`` loads every trial id, 0 included (rl-zoo tests ``if self.trial_id:`` and so skips trial 0), and
  takes the default storage and study name when they are not given;
- the YAML's ``env_kwargs`` also build the evaluation env (rl-zoo gives it the env's defaults);
- a trial's sampled ``policy_kwargs`` are merged over the YAML's instead of replacing them (rl-zoo's update is
  shallow, which would drop e.g. MAIT's encoder settings);
- studies default to a journal file under ``logs/optuna/``, RDB URLs get heartbeats with retries of stale trials,
  and the report (:func:`~armait.zoo.tune.write_report`) has the best trial and a PNG against attention_ratio;
- the storage may come from ``$ARMAIT_STORAGE`` (``--storage`` wins); workers started together on a new study all
  join it; and no password of a storage URL reaches what rl-zoo or armait writes or prints (``args.yml``,
  ``command.txt``, the study's ``command`` attribute, the report, the log lines).
"""

from __future__ import annotations

import argparse
import functools
import inspect
import sys
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from gymnasium import spaces
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
from rl_zoo3.utils import StoreDict
from stable_baselines3.common.vec_env import VecEnv

from armait.zoo.hyperparams import check_literal, load_yaml, parse_literal, resolve_section
from armait.zoo.registry import DEFAULT_ALGO, DEFAULT_ENV, register_zoo, zoo_config_dir
from armait.zoo.tune import (
    StudyOptions,
    check_storage,
    check_study_arguments,
    check_study_name,
    check_study_problem,
    default_journal_path,
    default_study_name,
    fail_running_trials,
    join_study,
    make_storage,
    resolve_storage,
    run_study,
    study_problem,
    write_report,
)
from armait_rag.redact import redact_argv, redact_url, redacted_command
from sb3_tgrpo.tgrpo import EPISODE_LENGTH_ATTR, MAX_N_ENVS, TGRPO


def parse_store_dict(values: Sequence[str], flag: str) -> dict[str, Any]:
    """rl-zoo's ``key:value`` arguments (``-params``, ``--env-kwargs``) as rl-zoo reads them, without eval().

    rl-zoo's ``StoreDict`` splits at the first ``:`` and eval()s the rest; here the rest must be a Python literal or a
    ``dict(key=literal, ...)`` call (:func:`~armait.zoo.hyperparams.parse_literal`), which gives the same value.

    :param values: the arguments after the flag.
    :param flag: the flag, for the error message.
    :return: the mapping.
    :raises ValueError: naming the flag and key of an argument without ``:`` or whose value is not a literal.
    """
    parsed: dict[str, Any] = {}
    for argument in values:
        key, colon, text = argument.partition(":")
        if not colon or not key:
            raise ValueError(f"{flag} {argument!r}: expected key:value")
        try:
            parsed[key] = parse_literal(text, f"{flag} {key}")
        except ValueError as error:
            raise ValueError(
                f"{error}; values are Python literals (quote a string: {key}:\"'text'\"), never code"
            ) from None
    return parsed


class LiteralStoreDict(StoreDict):
    """rl-zoo's ``StoreDict`` with :func:`parse_store_dict` in place of its eval(); ``-params`` also gets the
    literal-only check of a YAML section (its class paths, its eval()'d keys), since it overrides one."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        flag = option_string or "/".join(self.option_strings)
        parsed = parse_store_dict(values, flag)
        if self.dest == "hyperparams":
            check_literal(parsed, where=flag)
        setattr(namespace, self.dest, parsed)


def merge_policy_kwargs(base: Mapping[str, Any] | str | None, update: dict[str, Any]) -> dict[str, Any]:
    """``update`` with its ``policy_kwargs`` laid over ``base`` (the YAML's), key by key.

    :param base: the configured ``policy_kwargs``: a mapping, a literal ``"dict(...)"`` string, or ``None``.
    :param update: sampled or converted hyperparameters.
    :return: a copy of ``update`` whose ``policy_kwargs`` keeps the configured keys it does not set.
    """
    if "policy_kwargs" not in update or not base:
        return dict(update)
    configured = parse_literal(base, "policy_kwargs") if isinstance(base, str) else dict(base)
    return {**update, "policy_kwargs": {**configured, **update["policy_kwargs"]}}


class ArmaitExperimentManager(ExperimentManager):
    """rl-zoo3's experiment manager for armait (see the module docstring for what changes).

    :param args: the parsed ``train.py`` arguments, then rl-zoo3's ``ExperimentManager`` arguments.
    :param study_options: heartbeat and retry settings of RDB study storages.
    :param storage_url: the study storage with its password; rl-zoo's own ``storage`` argument is then its redacted
        form, which rl-zoo may write (``args.yml``) or print.
    """

    def __init__(
        self, *args: Any, study_options: StudyOptions | None = None, storage_url: str | None = None, **kwargs: Any
    ) -> None:
        super().__init__(*args, **kwargs)
        self.study_options = study_options or StudyOptions()
        if storage_url is not None:
            self.storage = storage_url
        # refused here, before rl-zoo creates the run's folders; a name goes into the journal's file name
        if self.study_name is not None:
            check_study_name(self.study_name)
        if self.optimize_hyperparameters:
            check_study_arguments(
                n_trials=self.n_trials,
                max_total_trials=self.max_total_trials,
                n_jobs=self.n_jobs,
                eval_episodes=self.n_eval_episodes,
                n_evaluations=self.n_evaluations,
            )

    @property
    def resolved_study_name(self) -> str:
        """``--study-name``, or ``<algo>-<env>`` so that re-running the same command resumes the study."""
        return self.study_name or default_study_name(self.algo, self.env_name.gym_id)

    @property
    def resolved_storage(self) -> str:
        """``--storage``, else ``$ARMAIT_STORAGE``, else the study's journal file under the log folder."""
        return resolve_storage(self.storage) or str(default_journal_path(self.log_folder, self.resolved_study_name))

    def _config_section(self) -> tuple[str, Any]:
        with open(self.config) as stream:
            config = load_yaml(stream, Path(self.config).name) or {}
        if not isinstance(config, Mapping):
            raise ValueError(f"{Path(self.config).name}: expected a mapping of env ids, got {type(config).__name__}")
        for key in (self.env_name.gym_id, "atari" if self._is_atari else None, "default"):
            if key is not None and key in config:
                return key, config[key]
        raise ValueError(f"Hyperparameters not found for {self.algo}-{self.env_name.gym_id} in {self.config}")

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """rl-zoo's reader, after the literal-only check, with ``--trial-id`` handled for every id."""
        if self.config.endswith((".yml", ".yaml")):
            key, section = self._config_section()
            check_literal(section, where=f"{Path(self.config).name}:{key}")
        trial_id, self.trial_id = self.trial_id, None
        try:
            hyperparams, _ = super().read_hyperparameters()
        finally:
            self.trial_id = trial_id
        where = f"{Path(str(self.config)).name}:{self.env_name.gym_id}"
        hyperparams = resolve_section(hyperparams, self.env_name.gym_id, where)
        self._check_n_envs(hyperparams, where)
        if trial_id is None:
            return hyperparams, OrderedDict((key, hyperparams[key]) for key in sorted(hyperparams))
        print(
            f"Loading trial {trial_id} of study {self.resolved_study_name!r} from {redact_url(self.resolved_storage)}"
        )
        trial_hyperparams = self.load_trial(self.resolved_storage, self.resolved_study_name, trial_id)
        hyperparams.update(merge_policy_kwargs(hyperparams.get("policy_kwargs"), trial_hyperparams))
        # the command line still has the last word, as in rl-zoo
        hyperparams.update(self.custom_hyperparams or {})
        self._check_n_envs(hyperparams, where)
        return hyperparams, OrderedDict((key, hyperparams[key]) for key in sorted(hyperparams))

    def _check_n_envs(self, hyperparams: Mapping[str, Any], where: str) -> None:
        """Refuse an ``n_envs`` beyond :data:`~sb3_tgrpo.tgrpo.MAX_N_ENVS` before rl-zoo builds that many envs (the
        algorithm's own bound comes only after the vector env exists)."""
        n_envs = hyperparams.get("n_envs", 1)
        if isinstance(n_envs, bool) or not isinstance(n_envs, int) or not 1 <= n_envs <= MAX_N_ENVS:
            source = "-params n_envs" if "n_envs" in (self.custom_hyperparams or {}) else f"{where}.n_envs"
            raise ValueError(f"{source} must be an integer in [1, {MAX_N_ENVS:,}], got {n_envs!r}")

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]) -> tuple[dict[str, Any], Any, Any, Any]:
        """rl-zoo's preprocessing, then the YAML's ``env_kwargs`` for the evaluation env too.

        rl-zoo binds the eval env's kwargs before it reads the YAML, so without ``--env-kwargs`` the evaluation env
        would be built with the env's defaults (e.g. N = 500 devices for a policy trained on 100 tokens).
        """
        if "n_timesteps" not in hyperparams:
            # rl-zoo reads and deletes hyperparams["n_timesteps"] unguarded: a bare KeyError naming no file
            if self.n_timesteps <= 0:
                raise ValueError(
                    f"{Path(str(self.config)).name}: the section for {self.env_name.gym_id} has no n_timesteps; add "
                    "one or pass -n/--n-timesteps"
                )
            hyperparams = {**hyperparams, "n_timesteps": self.n_timesteps}
        processed = super()._preprocess_hyperparams(hyperparams)
        if self._eval_env_kwargs_args is None:
            self.eval_env_kwargs = self.env_kwargs
        return processed

    def _preprocess_action_noise(
        self, hyperparams: dict[str, Any], saved_hyperparams: dict[str, Any], env: VecEnv
    ) -> dict[str, Any]:
        """rl-zoo's action noise, shaped like the whole action: rl-zoo sizes it by ``shape[0]``, which breaks on
        the MEC env's (n_uavs, 2) Box."""
        noise_std = hyperparams.get("noise_std")
        hyperparams = super()._preprocess_action_noise(hyperparams, saved_hyperparams, env)
        noise = hyperparams.get("action_noise")
        shape = env.action_space.shape if isinstance(env.action_space, spaces.Box) else ()
        if noise is not None and len(shape) > 1:
            hyperparams["action_noise"] = type(noise)(mean=np.zeros(shape), sigma=noise_std * np.ones(shape))
        return hyperparams

    def _save_config(self, saved_hyperparams: dict[str, Any]) -> None:
        """rl-zoo's ``config.yml`` as a plain mapping (rl-zoo would tag it as an OrderedDict), which
        :func:`~armait.zoo.enjoy.read_run_config` reads without constructing Python objects."""
        super()._save_config(dict(saved_hyperparams))

    def load_trial(
        self, storage: str, study_name: str, trial_id: int | None = None, convert: bool = True
    ) -> dict[str, Any]:
        """The hyperparameters of trial ``trial_id`` (by trial number; ``None``: the best trial)."""
        check_storage(storage)  # a missing driver or an unreachable server, named (with its password redacted)
        study = optuna.load_study(storage=make_storage(storage, self.study_options), study_name=study_name)
        if trial_id is None:
            trial = study.best_trial
        else:
            numbers = {trial.number: trial for trial in study.get_trials(deepcopy=False)}
            if trial_id not in numbers:
                raise ValueError(f"trial_id {trial_id} is not in study {study_name!r} (trials 0..{len(numbers) - 1})")
            trial = numbers[trial_id]
        return HYPERPARAMS_CONVERTER[self.algo](trial.params) if convert else dict(trial.params)

    @contextmanager
    def _sampler_keeping_policy_kwargs(self) -> Iterator[None]:
        sampler = HYPERPARAMS_SAMPLER[self.algo]
        base = self._hyperparams.get("policy_kwargs")

        def sample_merged(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
            return merge_policy_kwargs(base, sampler(trial, n_actions, n_envs, additional_args))

        HYPERPARAMS_SAMPLER[self.algo] = sample_merged
        try:
            yield
        finally:
            HYPERPARAMS_SAMPLER[self.algo] = sampler

    def _tgrpo_horizon(self) -> int:
        """The env steps one T-GRPO rollout of a round takes: ``n_steps``, or the env's longest episode when shorter,
        as :class:`~sb3_tgrpo.tgrpo.TGRPO` sizes it."""
        n_steps = int(self._hyperparams.get("n_steps", inspect.signature(TGRPO).parameters["n_steps"].default))
        env = self.create_envs(1, no_log=True)
        try:
            limits = [getattr(env.get_attr("spec", indices=[0])[0], "max_episode_steps", None)]
            if env.has_attr(EPISODE_LENGTH_ATTR):
                limits.append(env.get_attr(EPISODE_LENGTH_ATTR, indices=[0])[0])
        finally:
            env.close()
        return min([n_steps, *(int(limit) for limit in limits if isinstance(limit, int) and limit >= 1)])

    def _fit_trial_budget(self) -> None:
        """Fit a T-GRPO study's trials to its ``-n``: a trial trains whole rounds of ``n_envs`` rollouts of the
        horizon (rl-zoo cannot stop one early, and SB3 finishes the round that crosses ``-n``), so at the YAML's
        ``n_envs`` one trial could train many times ``-n`` (256 x 60 = 15,360 steps on MEC for a ``-n 512`` smoke
        study). Below one round the trials run the most envs whose round fits ``-n`` (``group_size`` is drawn among
        their divisors, so every group still holds two rollouts or more); every trial then trains the most whole
        rounds within ``-n``. Below a round of two envs, or below one round when ``-params n_envs`` fixed the count,
        the study is refused before it is made, naming the smallest budget.

        :raises ValueError: naming ``-n``, the round and the smallest budget.
        """
        if self.algo != "tgrpo":
            return
        horizon = self._tgrpo_horizon()
        asked = (
            f"-n {self.n_timesteps}: one T-GRPO round of {self.env_name.gym_id} is n_envs {self.n_envs} x {horizon} "
            f"steps = {self.n_envs * horizon:,} env steps"
        )
        fitted = self.n_timesteps // horizon
        fits = self.n_timesteps >= self.n_envs * horizon
        if not fits and "n_envs" in (self.custom_hyperparams or {}):
            fewer = f"2 <= K <= {fitted}" if fitted >= 2 else f"K = 2 with -n {2 * horizon}"
            raise ValueError(
                f"{asked}, and every trial trains at least one round; pass -n {self.n_envs * horizon} or more, or "
                f"fewer envs (-params n_envs:K, {fewer})"
            )
        if not fits and fitted < 2:
            raise ValueError(
                f"{asked}, and every trial trains at least one round; pass -n {2 * horizon} or more: the smallest "
                "round is one group of 2 envs"
            )
        if not fits:
            asked += f"; the trials run {fitted} envs (group_size is drawn among {fitted}'s divisors)"
            self.n_envs = fitted
        round_steps = self.n_envs * horizon
        whole = self.n_timesteps // round_steps * round_steps
        if not fits or whole != self.n_timesteps:
            print(f"{asked}; each trial trains {whole // round_steps} round(s) of {round_steps:,}: {whole:,} env steps")
            self.n_timesteps = whole

    def hyperparameters_optimization(self) -> None:
        """Fit the trials to the budget, check the storage, join (or create) the study and check that it was made for
        this problem, run this worker's trials and write the report."""
        self._fit_trial_budget()
        storage_url = self.resolved_storage
        check_storage(storage_url)
        study = join_study(
            storage_url,
            self.resolved_study_name,
            self.study_options,
            sampler=self._create_sampler(self.sampler),
            pruner=self._create_pruner(self.pruner),
            direction="maximize",
        )
        problem = study_problem(
            self.algo, self.env_name.gym_id, self.env_kwargs, self.n_timesteps, self.n_evaluations, self.n_eval_episodes
        )
        check_study_problem(study, problem)
        if "command" not in study.user_attrs:
            study.set_user_attr("command", redacted_command())
            for key in sorted(self._hyperparams):
                study.set_user_attr(key, str(self._hyperparams[key]))
        print(f"Study {study.study_name!r} in {redact_url(storage_url)}, sampler {self.sampler}, pruner {self.pruner}")
        if self.study_options.fail_stale:
            failed = fail_running_trials(study)
            print(
                f"--fail-stale: marked {len(failed)} RUNNING trial(s) of study {study.study_name!r} FAIL"
                + (f" (trials {', '.join(map(str, failed))})" if failed else "")
            )
        try:
            with self._sampler_keeping_policy_kwargs():
                run_study(study, self.objective, self.n_trials, self.max_total_trials, self.n_jobs)
        except KeyboardInterrupt:
            pass
        paths = write_report(
            study, Path(self.log_folder) / self.algo, stem=f"report_{study.study_name}", storage=storage_url
        )
        print(f"Report: {paths['md']}" + (f", plot: {paths['png']}" if "png" in paths else ""))


def with_defaults(argv: Sequence[str]) -> list[str]:
    """Add armait's defaults to a ``train.py`` command line: ``--algo tgrpo``, ``--env
    armait/UavDataCollection-v0`` and ``--conf-file <zoo_configs>/<algo>.yml``, each only when it is absent.

    ``<zoo_configs>`` is :func:`~armait.zoo.registry.zoo_config_dir`: ``$ARMAIT_ZOO_CONFIGS``, else the shipped files.

    :param argv: the arguments (without the program name).
    :return: the arguments with the defaults appended.
    :raises ValueError: when ``$ARMAIT_ZOO_CONFIGS`` is not a folder.
    """
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--algo")
    parser.add_argument("--env")
    parser.add_argument("-conf", "--conf-file")
    known, _ = parser.parse_known_args(argv)
    argv = list(argv)
    if known.algo is None:
        argv += ["--algo", DEFAULT_ALGO]
    if known.env is None:
        argv += ["--env", DEFAULT_ENV]
    if known.conf_file is None:
        algo = known.algo or DEFAULT_ALGO
        config = zoo_config_dir() / f"{algo}.yml"
        if config.is_file():
            argv += ["--conf-file", str(config)]
    return argv


def check_conf_file(argv: Sequence[str]) -> None:
    """Refuse a YAML ``--conf-file`` that does not exist, or is not YAML within
    :func:`~armait.zoo.hyperparams.load_yaml`'s bounds (an alias bomb), before rl-zoo creates the run's folders and
    reads it (a Python module path, which rl-zoo also takes, is left to rl-zoo).

    :param argv: ``train.py`` arguments.
    :raises ValueError: naming the file.
    """
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("-conf", "--conf-file")
    conf_file = parser.parse_known_args(argv)[0].conf_file
    if conf_file is None or not conf_file.endswith((".yml", ".yaml")):
        return
    if not Path(conf_file).is_file():
        raise ValueError(f"--conf-file {conf_file!r} is not a file")
    # the bounded read, before rl-zoo (whose own yaml.safe_load has no alias bound) sees the file
    with open(conf_file) as stream:
        load_yaml(stream, Path(conf_file).name)


#: ``--storage`` and the abbreviations of it that rl-zoo's parser (``allow_abbrev``) accepts
_STORAGE_FLAGS = frozenset("--storage"[:length] for length in range(5, len("--storage") + 1))


def split_storage(argv: Sequence[str]) -> tuple[list[str], str | None]:
    """``argv`` with the ``--storage`` value redacted, and that value as given (the last one wins, as in argparse).

    :param argv: ``train.py`` arguments.
    :return: the arguments rl-zoo may write or print, and the storage URL to connect with (``None`` if absent).
    """
    argv = list(argv)
    storage = None
    for index, argument in enumerate(argv):
        flag, equals, value = argument.partition("=")
        if flag not in _STORAGE_FLAGS:
            continue
        if equals:
            storage, argv[index] = value, f"{flag}={redact_url(value)}"
        elif index + 1 < len(argv):
            storage, argv[index + 1] = argv[index + 1], redact_url(argv[index + 1])
    return argv, storage


def run_train(
    argv: Sequence[str] | None = None, study_options: StudyOptions | None = None, prog: str | None = None
) -> int:
    """Run rl-zoo3's ``train`` with tgrpo registered and :class:`ArmaitExperimentManager`.

    rl-zoo writes its parsed arguments (``args.yml``) and the process's command line (``command.txt``, W&B) into
    the run, so it sees the storage URL and ``sys.orig_argv`` only with passwords redacted; the manager gets the
    URL itself.

    :param argv: ``train.py`` arguments (default: ``sys.argv[1:]``), see ``python train.py --help``; without
        ``--storage``, ``$ARMAIT_STORAGE`` (when set) is the study storage.
    :param study_options: heartbeat settings for ``-optimize`` with an RDB ``--storage``.
    :param prog: the program name in rl-zoo's usage and argument errors (default: ``sys.argv[0]``).
    :return: the exit status (0).
    :raises ValueError: naming a bad option or config file.
    """
    import rl_zoo3.train

    register_zoo()
    argv = with_defaults(sys.argv[1:] if argv is None else argv)
    check_conf_file(argv)
    argv, storage_url = split_storage(argv)
    manager: Callable[..., ArmaitExperimentManager] = functools.partial(
        ArmaitExperimentManager, study_options=study_options, storage_url=storage_url
    )
    saved_manager, saved_argv = rl_zoo3.train.ExperimentManager, sys.argv
    saved_store_dict = rl_zoo3.train.StoreDict
    saved_orig_argv = getattr(sys, "orig_argv", None)
    rl_zoo3.train.ExperimentManager = manager  # train() builds its manager through this module global
    rl_zoo3.train.StoreDict = LiteralStoreDict  # and its parser's key:value action, which would eval() the values
    if prog is None:
        prog = saved_argv[0] if saved_argv else "train.py"
    sys.argv = [prog, *argv]  # train() parses sys.argv
    if saved_orig_argv is not None:
        sys.orig_argv = redact_argv(saved_orig_argv)
    try:
        rl_zoo3.train.train()
    finally:
        rl_zoo3.train.ExperimentManager, sys.argv = saved_manager, saved_argv
        rl_zoo3.train.StoreDict = saved_store_dict
        if saved_orig_argv is not None:
            sys.orig_argv = saved_orig_argv
    return 0
