"""
``python -m sb3_branching {train,enjoy,report,record-video}``: rl-zoo3's training with this package's algorithms,
test episodes, thesis-style tables and plots, and videos. rl-zoo3 is extended only through what it offers
(``rl_zoo3.ALGOS``, its ``ExperimentManager`` behind ``rl_zoo3.train``, ``get_model_path``, ``get_saved_hyperparams``,
``create_test_env``).

* ``train``: registers ``bppo`` and ``bdq`` in ``rl_zoo3.ALGOS`` and hands the command line to
  ``rl_zoo3.train.train()`` (as ``python -m rl_zoo3.train`` does), so every zoo flag works (``--algo``, ``--env``,
  ``-conf``, ``-n``, ``--seed``, ``--eval-freq``, ``--save-freq``, ``-f``, ``--tensorboard-log``, ``-params``,
  ``--progress``, ``-optimize``, ...). Hyperparameters default to the packaged ``sb3_branching/hyperparams/<algo>.yml``
  (:func:`~sb3_branching.zoo.default_hyperparams_file`; ``-conf FILE`` overrides it). Before anything is created,
  the entry, ``-params`` and the ``*-kwargs`` flags are checked (:func:`check_hyperparams`): a bad one is a
  :class:`CLIError` naming it, and no run folder is left behind. Extra flags:

  - ``--variant NAME``: use the entry ``"<env id>:<NAME>"`` (e.g. ``reduced``, ``demo``, ``demo-reduced``)
  - ``--demos DIR``: the demonstration dataset (MineRL format) of the entry's
    :class:`~sb3_branching.callbacks.LearnFromDemonstrations` callback; without ``--variant`` it selects the
    ``demo`` variant.
  - ``--vec-env {dummy,subproc,ray}``, ``--n-envs N``, and for ``ray`` ``--envs-per-actor N``,
    ``--ray-address ADDRESS``, ``--ray-kwargs KEY:VALUE ...`` (and the entry's ``ray_vec_env_kwargs``): the VecEnv
    class the envs are built with (:mod:`sb3_branching.zoo_vec_env`).

* ``enjoy``: loads a trained run (``get_model_path``), builds its test env (``create_test_env`` with the saved
  config) and plays ``--episodes N`` episodes (or ``-n`` steps), logging each finished test episode in SB3's
  ``Monitor`` format (with the training config's ``monitor_kwargs`` info keywords, e.g. ``is_success``) to
  ``<run>/tests/<name>/`` for ``report``. ``--test-name NAME`` (default: the env name plus any ``--env-kwargs``),
  ``--render`` (off by default: the ViZDoom and toy envs have no ``human`` mode).
* ``report RUN_DIRS... --out DIR``: :func:`sb3_branching.report.write_report`.
* ``record-video``: loads a run as ``enjoy`` does and writes an mp4 of ``-n`` steps to ``-o DIR`` (default
  ``<run>/videos/``) with SB3's ``VecVideoRecorder``, as rl-zoo3's ``record_video`` (which is a script, not a function
  taking this package's algorithms); ``--frame-strip PATH.png`` also writes ``--frames`` frames of it in one row
  (:mod:`sb3_branching.video`).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import yaml
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_branching.callbacks import LearnFromDemonstrations
from sb3_branching.common.save_util import ModelLoadError
from sb3_branching.zoo import (
    CLIError,
    algorithm_class,
    check_env_id,
    check_hyperparams,
    check_key_values,
    default_hyperparams_file,
    import_gym_packages,
    parse_literal,
    register_algorithms,
    resolve_hyperparams,
)
from sb3_branching.zoo_vec_env import (
    RAY_ENTRY_KEY,
    add_vec_env_flags,
    drop_option,
    vec_env_choice,
    zoo_train_arguments,
    zoo_vec_env,
)

__all__ = [
    "CLIError",
    "LearnFromDemonstrations",
    "default_hyperparams_file",
    "enjoy",
    "main",
    "play_episodes",
    "record_video",
    "register_algorithms",
    "report",
    "resolve_hyperparams",
    "train",
]

PROG = "python -m sb3_branching"


# --- train ----------------------------------------------------------------------------------------------------------
def _zoo_train_flags(argv: Sequence[str]) -> argparse.Namespace:
    """The rl-zoo3 train flags this command reads before it hands the command line on (the zoo keeps its defaults)."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--algo")
    parser.add_argument("--env")
    parser.add_argument("-conf", "--conf-file", dest="conf")
    parser.add_argument("--gym-packages", nargs="+", default=[])
    parser.add_argument("-params", "--hyperparams", nargs="+")
    parser.add_argument("--env-kwargs", nargs="+")
    parser.add_argument("--eval-env-kwargs", nargs="+")
    flags, _ = parser.parse_known_args(list(argv))
    if not flags.algo or not flags.env:
        raise CLIError("--algo and --env are required (e.g. --algo bppo --env sb3_branching/DoomNavigateDense-v0)")
    return flags


def _run_zoo_train(args: Sequence[str]) -> None:
    """``rl_zoo3.train.train()`` on ``args``: the zoo's script reads ``sys.argv`` (rl-zoo3's own CLI hands it on so)."""
    import rl_zoo3.train

    saved = sys.argv
    sys.argv = [f"{PROG} train", *args]
    try:
        rl_zoo3.train.train()
    finally:
        sys.argv = saved


def train(argv: Sequence[str] | None = None) -> None:
    """
    ``python -m sb3_branching train --algo ALGO --env ID [rl-zoo3 train flags] [--variant NAME] [--demos DIR]``.

    :param argv: the arguments after ``train`` (default: ``sys.argv[2:]``)
    :raises CLIError: for a bad flag value, a missing hyperparameter entry, an unknown hyperparameter or callback
        argument, a ``-params`` item that is not ``KEY:VALUE`` with a Python value (``main`` prints it and exits 2);
        nothing is created then
    """
    argv = list(sys.argv[2:] if argv is None else argv)
    ours = argparse.ArgumentParser(prog=f"{PROG} train", add_help=False, allow_abbrev=False)
    ours.add_argument("--variant", default=None, help="use the hyperparameter entry '<env id>:<variant>'")
    ours.add_argument("--demos", default=None, metavar="DIR", help="demonstration dataset (selects the 'demo' variant)")
    add_vec_env_flags(ours)
    extra, rest = ours.parse_known_args(argv)
    register_algorithms()
    if "-h" in rest or "--help" in rest:
        print(
            f"{PROG} train: rl-zoo3's train with bppo/bdq registered (--algo and --env are required).\n"
            "  --variant NAME   use the entry '<env id>:<NAME>' of the hyperparameter file (reduced, demo, ...)\n"
            "  --demos DIR      demonstration dataset for the entry's LearnFromDemonstrations callback\n"
            "                   (without --variant: the 'demo' variant)\n"
            "  --vec-env {dummy,subproc,ray}  VecEnv class (subproc: sb3_branching's SubprocVecEnv; ray: RayVecEnv)\n"
            "  --n-envs N       number of envs (overrides the entry's n_envs)\n"
            "  --envs-per-actor N, --ray-address ADDRESS, --ray-kwargs KEY:VALUE ...\n"
            "                   RayVecEnv arguments (with --vec-env ray; also the entry's ray_vec_env_kwargs)\n"
            "  -conf FILE       hyperparameter file (default: the packaged sb3_branching/hyperparams/<algo>.yml)\n\n"
            "rl-zoo3 flags:"
        )
        _run_zoo_train(["--help"])
        return
    zoo = _zoo_train_flags(rest)
    algorithm = algorithm_class(zoo.algo)
    if extra.demos is not None:
        if not os.path.isdir(extra.demos):
            raise CLIError(f"--demos {extra.demos}: not a directory")
        extra.variant = extra.variant or "demo"
    if extra.variant is not None and not extra.variant.strip():
        raise CLIError("--variant must not be empty")
    if zoo.conf and not os.path.exists(zoo.conf) and zoo.conf.endswith((".yml", ".yaml", ".py")):
        raise CLIError(f"-conf {zoo.conf}: no such file")
    import_gym_packages(zoo.gym_packages)
    check_env_id(zoo.env)
    params = check_key_values(zoo.hyperparams, "-params")
    check_key_values(zoo.env_kwargs, "--env-kwargs")
    check_key_values(zoo.eval_env_kwargs, "--eval-env-kwargs")
    conf = zoo.conf or default_hyperparams_file(zoo.algo)
    tmp: str | None = None
    forwarded = list(rest)
    if conf is not None and conf.endswith((".yml", ".yaml")):
        key, entry = resolve_hyperparams(conf, zoo.env, extra.variant, extra.demos)
        cli_keys = RAY_ENTRY_KEY in entry
        choice = vec_env_choice(extra, entry, f"{conf} entry '{key}'", params)  # takes its keys out of the entry
        check_hyperparams(algorithm, entry, f"{conf} entry '{key}'", params)
        if extra.variant is not None or cli_keys:
            fd, tmp = tempfile.mkstemp(prefix="sb3_branching_hyperparams_", suffix=".yml")
            with os.fdopen(fd, "w") as fh:
                yaml.safe_dump({zoo.env: entry}, fh, sort_keys=False)
            conf = tmp
        if not zoo.conf or tmp is not None:
            forwarded = drop_option(forwarded, ("-conf", "--conf-file")) + ["-conf", conf]
    elif extra.variant is not None:
        raise CLIError("--variant and --demos need a YAML hyperparameter file (-conf FILE.yml)")
    else:
        choice = vec_env_choice(extra, {}, f"-conf {conf}", params)
        check_hyperparams(algorithm, {}, f"-conf {conf}", params)
    forwarded = zoo_train_arguments(forwarded, extra, params, choice.kind)
    try:
        with zoo_vec_env(choice):
            _run_zoo_train(forwarded)
    finally:
        if tmp is not None:
            os.unlink(tmp)


# --- trained runs (enjoy, record-video) -----------------------------------------------------------------------------
def _run_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """The flags of a command that loads a trained run and plays it (rl-zoo3's ``enjoy``/``record_video`` names)."""
    parser = argparse.ArgumentParser(prog=prog, description=description, allow_abbrev=False)
    add = parser.add_argument
    add("--algo", required=True, help="algorithm of the run (bppo, bdq, ppo, a2c, ...)")
    add("--env", required=True, help="gymnasium id the run was trained on")
    add("-f", "--folder", default="logs", help="train's log folder (-f; default: logs)")
    add("--exp-id", type=int, default=0, help="run id (default 0: the latest run; -1: no run folder)")
    add("--load-best", action="store_true", help="load best_model.zip (written with --eval-freq)")
    add("--load-checkpoint", type=int, metavar="STEPS", help="load the checkpoint rl_model_STEPS_steps.zip")
    add("--load-last-checkpoint", action="store_true", help="load the latest checkpoint")
    add("--n-envs", type=int, default=1, help="envs played at once")
    add("--env-kwargs", nargs="+", default=[], metavar="KEY:VALUE", help="env constructor arguments (Python literals)")
    add("--seed", type=int, default=0, help="seed of the test envs")
    add("--deterministic", action="store_true", help="deterministic actions (the default except on Atari/MiniGrid)")
    add("--stochastic", action="store_true", help="sample the actions")
    add("--norm-reward", action="store_true", help="normalise rewards (runs trained with VecNormalize)")
    add("--no-render", action="store_true", help=argparse.SUPPRESS)  # rl-zoo3's flag: no extra render() here
    add("--custom-objects", action="store_true", help=argparse.SUPPRESS)  # rl-zoo3's flag: always on here
    add("--gym-packages", nargs="+", default=[], help="modules to import (they register env ids)")
    add("--device", default="auto", help="PyTorch device")
    add("--num-threads", type=int, default=-1, help="PyTorch threads (-1: the default)")
    add("--verbose", type=int, default=1, help="0: quiet, 1: what was loaded and written")
    return parser


def _test_name(env_id: str, env_kwargs: dict[str, Any] | None) -> str:
    name = env_id.split("/")[-1]
    for key, value in sorted((env_kwargs or {}).items()):
        name += f"-{key}={value}"
    return "".join(c if c.isalnum() or c in "-_.=" else "_" for c in name)


def _literal_items(items: Sequence[str], flag: str) -> dict[str, Any]:
    out = {}
    for item in items:
        key, sep, text = item.partition(":")
        try:
            if not sep or not key:
                raise ValueError("no ':'")
            out[key] = parse_literal(text)
        except (SyntaxError, ValueError, TypeError):
            raise CLIError(f"{flag} {item}: expected KEY:VALUE with a Python literal (e.g. dense:False)") from None
    return out


def _test_env_kwargs(hyperparams: dict[str, Any], params_dir: str) -> dict[str, Any]:
    """The training run's env kwargs: its config's, replaced by those of train's ``--env-kwargs`` (``args.yml``)."""
    env_kwargs = dict(hyperparams.pop("env_kwargs", None) or {})
    args_file = os.path.join(params_dir, "args.yml")
    if os.path.isfile(args_file):
        with open(args_file) as fh:
            saved_args = yaml.load(fh, Loader=yaml.UnsafeLoader)  # written by rl-zoo3 (an OrderedDict)
        if saved_args.get("env_kwargs") is not None:
            env_kwargs = dict(saved_args["env_kwargs"])
    return env_kwargs


def _info_keywords(hyperparams: dict[str, Any], source: str) -> tuple[str, ...]:
    """The ``info_keywords`` of the training config's ``monitor_kwargs`` (logged with each test episode)."""
    monitor_kwargs = hyperparams.pop("monitor_kwargs", None) or {}
    try:
        if isinstance(monitor_kwargs, str):
            monitor_kwargs = parse_literal(monitor_kwargs)
        return tuple(monitor_kwargs.get("info_keywords", ()))
    except (SyntaxError, ValueError, TypeError, AttributeError):
        raise CLIError(f"{source}: monitor_kwargs {monitor_kwargs!r} is not a dict of literals") from None


def _load_for_test(
    algorithm: type[BaseAlgorithm], model_path: str, env: Any, hyperparams: dict[str, Any], device: str, seed: int
) -> BaseAlgorithm:
    """``algorithm.load`` for playing: off-policy models with a 1-transition replay buffer, schedules as constants."""
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    kwargs: dict[str, Any] = {"seed": seed}
    if issubclass(algorithm, OffPolicyAlgorithm):
        kwargs["buffer_size"] = 1
        if "optimize_memory_usage" in hyperparams:
            kwargs["optimize_memory_usage"] = False
    if "HerReplayBuffer" in str(hyperparams.get("replay_buffer_class", "")):
        kwargs["env"] = env
    custom_objects = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.0}
    try:
        return algorithm.load(model_path, custom_objects=custom_objects, device=device, **kwargs)
    except ModelLoadError as exc:  # a damaged zip: one line, exit 2
        raise CLIError(str(exc)) from None


@dataclass
class _TrainedRun:
    """
    A trained run as ``enjoy`` and ``record-video`` play it.

    :param algorithm: the algorithm class of ``--algo``
    :param gym_id: the env id
    :param name_prefix: rl-zoo3's name of the model (``final-model-<algo>-<env>``, ``best-model-...``, ...)
    :param model_path: the model zip
    :param run_dir: the run folder (``<folder>/<algo>/<env>_<id>``)
    :param hyperparams: the saved config for ``create_test_env`` (``env_kwargs``, ``monitor_kwargs`` taken out)
    :param stats_path: the ``VecNormalize`` statistics folder, or ``None``
    :param env_kwargs: the env kwargs of the training run, updated with ``--env-kwargs``
    :param cli_env_kwargs: the ``--env-kwargs``
    :param info_keywords: the ``info_keywords`` of the config's ``monitor_kwargs``
    :param deterministic: whether to act deterministically (``--deterministic``/``--stochastic``, rl-zoo3's default)
    """

    algorithm: type[BaseAlgorithm]
    gym_id: str
    name_prefix: str
    model_path: str
    run_dir: str
    hyperparams: dict[str, Any]
    stats_path: str | None
    env_kwargs: dict[str, Any]
    cli_env_kwargs: dict[str, Any]
    info_keywords: tuple[str, ...]
    deterministic: bool


def _find_run(args: argparse.Namespace) -> _TrainedRun:
    """
    The run of :func:`_run_parser`'s flags: ``rl_zoo3.utils.get_model_path`` and ``get_saved_hyperparams``.

    :param args: the parsed flags
    :return: the run
    :raises CLIError: for an unknown algorithm or env id, bad ``--env-kwargs``, ``--n-envs < 1``, a missing run folder
        or model (naming the path)
    """
    from huggingface_sb3 import EnvironmentName
    from rl_zoo3 import get_saved_hyperparams
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import get_model_path

    if args.n_envs < 1:
        raise CLIError(f"--n-envs must be >= 1, got {args.n_envs}")
    algorithm = algorithm_class(args.algo)
    import_gym_packages(args.gym_packages)
    check_env_id(args.env)
    cli_env_kwargs = _literal_items(args.env_kwargs, "--env-kwargs")
    env_name = EnvironmentName(args.env)
    checkpoint = None if args.load_checkpoint is None else str(args.load_checkpoint)
    try:
        name_prefix, model_path, run_dir = get_model_path(
            args.exp_id, args.folder, args.algo, env_name, args.load_best, checkpoint, args.load_last_checkpoint
        )
    except (AssertionError, ValueError) as exc:
        hint = " (--exp-id 0 takes the latest run; pass --exp-id N for another)" if args.exp_id == 0 else ""
        raise CLIError(f"{exc}{hint}") from None
    params_dir = os.path.join(run_dir, env_name)
    hyperparams, stats_path = get_saved_hyperparams(params_dir, norm_reward=args.norm_reward, test_mode=True)
    env_kwargs = {**_test_env_kwargs(hyperparams, params_dir), **cli_env_kwargs}
    info_keywords = _info_keywords(hyperparams, os.path.join(params_dir, "config.yml"))
    atari_like = ExperimentManager.is_atari(env_name.gym_id) or ExperimentManager.is_minigrid(env_name.gym_id)
    deterministic = not (args.stochastic or (atari_like and not args.deterministic))
    return _TrainedRun(
        algorithm, env_name.gym_id, name_prefix, model_path, run_dir, hyperparams, stats_path, env_kwargs,
        cli_env_kwargs, info_keywords, deterministic,
    )  # fmt: skip


def _test_env(run: _TrainedRun, args: argparse.Namespace, should_render: bool = False, **env_kwargs: Any) -> Any:
    """
    The run's test VecEnv: ``rl_zoo3.create_test_env`` with the saved config (wrappers, frame stacking,
    ``VecNormalize`` statistics), after ``--num-threads`` and ``--seed`` are applied.

    :param run: the run
    :param args: the parsed flags of :func:`_run_parser`
    :param should_render: rl-zoo3's ``should_render`` (``render_mode="human"`` unless ``env_kwargs`` names one)
    :param env_kwargs: env kwargs on top of the run's
    :return: the VecEnv (its episodes are not logged: ``log_dir=None``)
    """
    import torch as th
    from rl_zoo3 import create_test_env
    from stable_baselines3.common.utils import set_random_seed

    if args.num_threads > 0:
        th.set_num_threads(args.num_threads)
    set_random_seed(args.seed)
    return create_test_env(
        run.gym_id,
        n_envs=args.n_envs,
        stats_path=run.stats_path,
        seed=args.seed,
        log_dir=None,
        should_render=should_render,
        hyperparams=run.hyperparams,
        env_kwargs={**run.env_kwargs, **env_kwargs},
    )


# --- enjoy ----------------------------------------------------------------------------------------------------------
def _enjoy_parser() -> argparse.ArgumentParser:
    parser = _run_parser(
        f"{PROG} enjoy",
        "Play a trained run's test episodes; each finished one is logged (Monitor format) to <run>/tests/<name>/ for report.",
    )
    add = parser.add_argument
    add("--episodes", type=int, metavar="N", help="play N episodes (with it, -n is a step cap)")
    add("-n", "--n-timesteps", type=int, help="env steps to play (default: 1000 without --episodes, else no cap)")
    add("--test-name", help="name of the test log folder (default: env name + --env-kwargs)")
    add("--reward-log", default="", metavar="DIR", help="log the test episodes to DIR instead")
    add("--render", action="store_true", help="render (human mode)")
    add("-P", "--progress", action="store_true", help="progress bar")
    return parser


def play_episodes(
    model: Any,
    env: Any,
    writers: Sequence[Any],
    n_episodes: int | None = None,
    max_steps: int | None = None,
    deterministic: bool = True,
    info_keywords: Sequence[str] = (),
    render: bool = False,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """
    Play ``model`` on a VecEnv until ``n_episodes`` episodes have finished (over all envs) or ``max_steps`` vector
    steps are done, and write each finished episode (``r``, ``l``, ``t`` and ``info_keywords`` of its last info) with
    the ``writers[i]`` (SB3 ``ResultsWriter``: Monitor format) of its env ``i``.

    :param model: a trained SB3 model
    :param env: the VecEnv (its envs inside a ``Monitor``, which gives each episode's return and length)
    :param writers: one ``ResultsWriter`` per env
    :param n_episodes: episodes to play (``None``: until ``max_steps``)
    :param max_steps: a cap on the vector steps (``None``: none)
    :param deterministic: deterministic actions
    :param info_keywords: info keys logged with each episode
    :param render: call ``env.render()`` after each step
    :param progress: show a progress bar
    :return: the episodes logged, in the order they finished
    """
    if n_episodes is None and max_steps is None:
        raise ValueError("play_episodes needs n_episodes or max_steps")
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_episodes if n_episodes is not None else max_steps)
    t_start = time.time()
    episodes: list[dict[str, Any]] = []
    returns, lengths = np.zeros(env.num_envs), np.zeros(env.num_envs, dtype=int)
    obs, state, episode_start = env.reset(), None, np.ones(env.num_envs, dtype=bool)
    steps = 0
    while (n_episodes is None or len(episodes) < n_episodes) and (max_steps is None or steps < max_steps):
        actions, state = model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        obs, rewards, episode_start, infos = env.step(actions)
        steps += 1
        returns += rewards
        lengths += 1
        if render:
            env.render()
        for i in map(int, np.flatnonzero(episode_start)):
            if n_episodes is not None and len(episodes) == n_episodes:
                break
            summary = infos[i].get("episode") or {"r": returns[i], "l": lengths[i]}
            row = {"r": round(float(summary["r"]), 6), "l": int(summary["l"]), "t": round(time.time() - t_start, 6)}
            row.update({key: infos[i].get(key) for key in info_keywords})
            writers[i].write_row(row)
            episodes.append(row)
            returns[i], lengths[i] = 0.0, 0
            if bar is not None and n_episodes is not None:
                bar.update(1)
        if bar is not None and n_episodes is None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return episodes


def enjoy(argv: Sequence[str] | None = None) -> str:
    """
    ``python -m sb3_branching enjoy --algo ALGO --env ID [-f logs] [--episodes N | -n STEPS] ...``: load the run
    (``rl_zoo3.utils.get_model_path``), build its test env from the saved config (``get_saved_hyperparams``,
    ``create_test_env``: wrappers, frame stacking, ``VecNormalize`` statistics), play, and log the test episodes.

    :param argv: the arguments after ``enjoy`` (default: ``sys.argv[2:]``)
    :return: the folder the test episodes were logged to
    :raises CLIError: for a bad flag value, an unknown algorithm or env id, a run folder without the model asked
        for, or a damaged model zip (:class:`~sb3_branching.ModelLoadError`: naming it; no test log is written)
    """
    from stable_baselines3.common.monitor import ResultsWriter

    args = _enjoy_parser().parse_args(list(sys.argv[2:] if argv is None else argv))
    for flag, value in (("--episodes", args.episodes), ("-n", args.n_timesteps)):
        if value is not None and value < 1:
            raise CLIError(f"{flag} must be >= 1, got {value}")
    run = _find_run(args)
    info_keywords = run.info_keywords
    log_dir = args.reward_log or os.path.join(run.run_dir, "tests", args.test_name or _test_name(args.env, run.cli_env_kwargs))
    env = _test_env(run, args, should_render=args.render)
    header: dict[str, float | str] = {"t_start": time.time(), "env_id": run.gym_id}
    writers: list[Any] = []
    try:
        model = _load_for_test(run.algorithm, run.model_path, env, run.hyperparams, args.device, args.seed)
        writers = [ResultsWriter(os.path.join(log_dir, str(i)), header, tuple(info_keywords)) for i in range(args.n_envs)]
        if args.verbose:
            print(f"Loaded {run.model_path}")
        episodes = play_episodes(
            model,
            env,
            writers,
            n_episodes=args.episodes,
            max_steps=args.n_timesteps or (None if args.episodes else 1000),
            deterministic=run.deterministic,
            info_keywords=info_keywords,
            render=args.render,
            progress=args.progress,
        )
    finally:
        for writer in writers:
            writer.close()
        env.close()
    if args.verbose and episodes:
        rewards, lengths = [e["r"] for e in episodes], [e["l"] for e in episodes]
        print(f"{len(episodes)} episodes: reward {np.mean(rewards):.2f} +/- {np.std(rewards):.2f}", end="")
        print(f", length {np.mean(lengths):.1f}")
        if "is_success" in info_keywords:
            print(f"Success rate: {100 * np.mean([bool(e['is_success']) for e in episodes]):.1f}%")
    print(f"Test episodes logged to {log_dir}")
    return log_dir


# --- record-video ---------------------------------------------------------------------------------------------------
def _record_video_parser() -> argparse.ArgumentParser:
    parser = _run_parser(
        f"{PROG} record-video",
        "Record an mp4 of a trained run playing N steps (rl-zoo3's record_video: SB3's VecVideoRecorder), optionally "
        "with a PNG strip of frames spread over it.",
    )
    add = parser.add_argument
    add("-n", "--n-timesteps", type=int, default=1000, help="steps to record; the video has N + 1 frames (default 1000)")
    add("-o", "--output-folder", metavar="DIR", help="folder of the mp4 (default: <run>/videos/)")
    add("--frame-strip", metavar="PATH.png", help="also write a PNG of --frames frames of the video in one row")
    add("--frames", type=int, default=6, help="frames in the strip, first and last included (default 6)")
    add("--strip-width", type=int, default=800, metavar="PIXELS", help="the strip's largest width; frames are "
        "downscaled to fit, never upscaled (default 800)")  # fmt: skip
    return parser


def record_video(argv: Sequence[str] | None = None) -> str:
    """
    ``python -m sb3_branching record-video --algo ALGO --env ID [-f logs] [-n STEPS] [-o DIR] [--frame-strip PNG]``:
    load the run as ``enjoy`` does, build its test env with ``render_mode="rgb_array"`` and write
    ``<DIR>/<name_prefix>-step-0-to-step-<STEPS>.mp4`` (:func:`sb3_branching.video.record_video`; ``DIR`` defaults
    to ``<run>/videos/``, ``name_prefix`` is rl-zoo3's, e.g. ``final-model-bppo-sb3_branching-DoomAttack-v0``).
    ``--frame-strip PATH`` also writes ``--frames`` of its frames, spread evenly from the first to the last, in one
    row at most ``--strip-width`` pixels wide (:func:`sb3_branching.video.frame_strip`).

    :param argv: the arguments after ``record-video`` (default: ``sys.argv[2:]``)
    :return: the mp4's path
    :raises CLIError: for a bad flag value, an unknown algorithm or env id, a missing run folder or model (naming
        the path), a damaged model zip, or an env that renders no RGB frames (nothing is written then)
    """
    from sb3_branching.video import NoFrameError, frame_strip, save_png
    from sb3_branching.video import record_video as record

    args = _record_video_parser().parse_args(list(sys.argv[2:] if argv is None else argv))
    for flag, value in (("-n", args.n_timesteps), ("--frames", args.frames), ("--strip-width", args.strip_width)):
        if value < 1:
            raise CLIError(f"{flag} must be >= 1, got {value}")
    if args.frame_strip is not None and not args.frame_strip.lower().endswith(".png"):
        raise CLIError(f"--frame-strip {args.frame_strip}: expected a file name ending in .png")
    run = _find_run(args)
    video_folder = args.output_folder or os.path.join(run.run_dir, "videos")
    env = _test_env(run, args, render_mode="rgb_array")
    try:
        model = _load_for_test(run.algorithm, run.model_path, env, run.hyperparams, args.device, args.seed)
    except BaseException:
        env.close()
        raise
    if args.verbose:
        print(f"Loaded {run.model_path}")
    try:
        recording = record(
            model,
            env,
            video_folder,
            args.n_timesteps,
            name_prefix=run.name_prefix,
            deterministic=run.deterministic,
            strip_frames=args.frames if args.frame_strip else 0,
        )
    except NoFrameError as exc:
        raise CLIError(f"--env {args.env}: {exc}") from None
    print(f"Video of {recording.n_frames} frames written to {recording.video_path}")
    if args.frame_strip:
        strip = frame_strip(recording.strip, max_width=args.strip_width)
        save_png(args.frame_strip, strip)
        print(f"Frame strip ({len(recording.strip)} frames, {strip.shape[1]}x{strip.shape[0]}) written to {args.frame_strip}")
    return recording.video_path


# --- report ---------------------------------------------------------------------------------------------------------
def report(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """
    ``python -m sb3_branching report RUN_DIRS... --out DIR``: tables (Markdown, CSV) and PNG plots across runs and
    seeds.

    A ``*.monitor.csv`` that cannot be read is skipped with a warning naming it (``--strict``: exit 2 naming it);
    runs without a finished episode are listed as failed, not counted.

    :param argv: the arguments after ``report``
    :return: what :func:`~sb3_branching.report.write_report` returns
    """
    from sb3_branching.report import MonitorFileError, write_report

    parser = argparse.ArgumentParser(
        prog=f"{PROG} report",
        description="Thesis-style tables (mean ± std across seeds) and plots from rl-zoo3 run folders.",
    )
    parser.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders or folders above them (e.g. logs/)")
    parser.add_argument("--out", default="report", help="output folder (default: report/)")
    parser.add_argument("--window", type=int, default=100, help="episodes of the best moving average (default 100)")
    parser.add_argument("--smooth", type=int, default=100, help="moving average of the training curves, in episodes")
    parser.add_argument("--last", type=int, default=None, help="statistics over the last N training episodes only")
    parser.add_argument(
        "--label",
        action="append",
        default=[],
        metavar="MODEL=NAME",
        help="rename a model (MODEL: its generated name, or a folder: every run under it); repeatable",
    )
    parser.add_argument("--strict", action="store_true", help="fail on an unreadable *.monitor.csv instead of skipping it")
    args = parser.parse_args(list(sys.argv[2:] if argv is None else argv))
    for flag, value in (("--window", args.window), ("--smooth", args.smooth), ("--last", args.last)):
        if value is not None and value < 1:
            parser.error(f"{flag} must be >= 1, got {value}")
    labels = {}
    for item in args.label:
        if "=" not in item:
            parser.error(f"--label expects MODEL=NAME, got {item!r}")
        old, new = item.split("=", 1)
        labels[old] = new
    on_error = "raise" if args.strict else "skip"
    try:
        result = write_report(
            args.runs, args.out, window=args.window, smooth=args.smooth, last=args.last, labels=labels, on_error=on_error
        )
    except (FileNotFoundError, MonitorFileError) as exc:
        parser.error(str(exc))
    for run in result["failed"]:
        print(f"failed run (no finished episode): {run.path}: {run.failure}")
    print(f"{len(result['runs'])} runs; wrote " + ", ".join(result["files"]))
    return result


# --- entry point ----------------------------------------------------------------------------------------------------
COMMANDS = {"train": train, "enjoy": enjoy, "report": report, "record-video": record_video}


def main(argv: Sequence[str] | None = None) -> Any:
    """
    ``python -m sb3_branching {train,enjoy,report,record-video} ...``.

    :param argv: the arguments (default: ``sys.argv[1:]``)
    :return: what the command returns
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(
            f"usage: {PROG} {{train,enjoy,report,record-video}} ...\n\n"
            "  train   rl-zoo3 train (bppo, bdq, ppo, ...; sb3_branching/hyperparams/<algo>.yml), plus --variant, --demos\n"
            "  enjoy   play a trained run's test episodes (--episodes N); logs them to <run>/tests/<name>/\n"
            "  report  tables and plots from run folders: report logs/ --out report/\n"
            "  record-video  an mp4 of a trained run (-n STEPS), and a PNG frame strip with --frame-strip PATH\n\n"
            f"{PROG} COMMAND --help shows a command's flags."
        )
        if not argv:
            raise SystemExit(2)
        return None
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"{PROG}: error: unknown command {command!r}; choose from {sorted(COMMANDS)}", file=sys.stderr)
        raise SystemExit(2)
    try:
        return COMMANDS[command](rest)
    except CLIError as exc:
        print(f"{PROG} {command}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
