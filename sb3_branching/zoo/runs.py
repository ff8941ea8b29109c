"""
Trained rl-zoo3 runs for ``enjoy`` and ``record-video``: finding a run's model (``get_model_path``, or the latest
checkpoint of ``train --checkpoint-every``), its saved hyperparameters and the test env built from them
(``create_test_env``).

The run folder's ``config.yml`` and ``args.yml`` are read with the safe loader of
:mod:`sb3_branching.common.run_folder` first: one with a tag rl-zoo3 does not write (``!!python/object/apply:...``)
or a ``normalize`` string that is no literal is refused, naming it, before rl-zoo3's ``get_saved_hyperparams`` (which
reads ``config.yml`` with ``yaml.UnsafeLoader`` and evaluates that string) sees it.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_branching.common.checkpoints import STATE_FILE, CheckpointError, check_checkpoint_files, read_checkpoint
from sb3_branching.common.run_folder import RunFileError, load_zoo_yaml
from sb3_branching.common.save_util import ModelLoadError
from sb3_branching.zoo.registry import (
    CLIError,
    algorithm_class,
    check_env_id,
    import_gym_packages,
    parse_literal,
)


# --- trained runs (enjoy, record-video) -----------------------------------------------------------------------------
def run_parser(prog: str, description: str) -> argparse.ArgumentParser:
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


def episode_log_name(env_id: str, env_kwargs: dict[str, Any] | None) -> str:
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
        saved_args = _safe_yaml(args_file)
        if saved_args.get("env_kwargs") is not None:
            env_kwargs = dict(saved_args["env_kwargs"])
    return env_kwargs


def _safe_yaml(path: str) -> dict[str, Any]:
    """:func:`~sb3_branching.common.run_folder.load_zoo_yaml`, its error a :class:`CLIError`."""
    try:
        return load_zoo_yaml(path)
    except RunFileError as exc:
        raise CLIError(str(exc)) from None


def _check_saved_config(params_dir: str) -> None:
    """
    Check ``config.yml`` before rl-zoo3's ``get_saved_hyperparams`` reads it unsafely (module docstring).

    :raises CLIError: naming the file, for a tag rl-zoo3 does not write or a ``normalize`` string that is no literal
    """
    config_file = os.path.join(params_dir, "config.yml")
    if not os.path.isfile(config_file):
        return
    normalize = _safe_yaml(config_file).get("normalize")
    if isinstance(normalize, str):
        try:
            parse_literal(normalize)
        except (SyntaxError, ValueError, TypeError):
            raise CLIError(
                f'{config_file}: normalize {normalize!r} is not a literal (e.g. "dict(norm_obs=True)"); it would be '
                "evaluated as code"
            ) from None


def _last_checkpoint(run_dir: str, found: tuple[str, str] | None) -> tuple[int, str, str | None] | None:
    """
    The latest checkpoint of a run: ``train --checkpoint-every``'s (``checkpoint.json``, its paths checked) or
    rl-zoo3's ``--save-freq`` one (``found``: ``get_model_path``'s name prefix and path), the one with more steps.

    :return: its env steps, model zip and ``VecNormalize`` statistics folder (``None``: the run's), or ``None``
    """
    candidates: list[tuple[int, str, str | None]] = []
    if found is not None:
        candidates.append((int(found[0].split("-")[1]), found[1], None))
    try:
        state = read_checkpoint(run_dir)
        if state is not None:
            zip_path = check_checkpoint_files(run_dir, state)
            stats = os.path.dirname(os.path.join(run_dir, state["vecnormalize"])) if "vecnormalize" in state else None
            candidates.append((int(state["num_timesteps"]), zip_path, stats))
    except CheckpointError as exc:
        raise CLIError(f"--load-last-checkpoint: {exc}") from None
    return max(candidates, key=lambda candidate: candidate[0]) if candidates else None


def _info_keywords(hyperparams: dict[str, Any], source: str) -> tuple[str, ...]:
    """The ``info_keywords`` of the training config's ``monitor_kwargs`` (logged with each test episode)."""
    monitor_kwargs = hyperparams.pop("monitor_kwargs", None) or {}
    try:
        if isinstance(monitor_kwargs, str):
            monitor_kwargs = parse_literal(monitor_kwargs)
        return tuple(monitor_kwargs.get("info_keywords", ()))
    except (SyntaxError, ValueError, TypeError, AttributeError):
        raise CLIError(f"{source}: monitor_kwargs {monitor_kwargs!r} is not a dict of literals") from None


def load_for_test(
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
class TrainedRun:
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


def find_run(args: argparse.Namespace) -> TrainedRun:
    """
    The run of :func:`run_parser`'s flags: ``rl_zoo3.utils.get_model_path`` and ``get_saved_hyperparams``.

    :param args: the parsed flags
    :return: the run
    :raises CLIError: for an unknown algorithm or env id, bad ``--env-kwargs``, ``--n-envs < 1``, a missing run folder
        or model (naming the path)
    """
    from huggingface_sb3 import EnvironmentName, ModelName
    from rl_zoo3 import get_saved_hyperparams
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import get_latest_run_id, get_model_path

    if args.n_envs < 1:
        raise CLIError(f"--n-envs must be >= 1, got {args.n_envs}")
    algorithm = algorithm_class(args.algo)
    import_gym_packages(args.gym_packages)
    check_env_id(args.env)
    cli_env_kwargs = _literal_items(args.env_kwargs, "--env-kwargs")
    env_name = EnvironmentName(args.env)
    checkpoint = None if args.load_checkpoint is None else str(args.load_checkpoint)
    hint = " (--exp-id 0 takes the latest run; pass --exp-id N for another)" if args.exp_id == 0 else ""
    no_checkpoint = ""
    try:
        name_prefix, model_path, run_dir = get_model_path(
            args.exp_id, args.folder, args.algo, env_name, args.load_best, checkpoint, args.load_last_checkpoint
        )
        zoo_checkpoint: tuple[str, str] | None = (name_prefix, model_path)
    except (AssertionError, ValueError) as exc:
        if not args.load_last_checkpoint or not str(exc).startswith("No checkpoint found"):
            raise CLIError(f"{exc}{hint}") from None
        exp_id = get_latest_run_id(os.path.join(args.folder, args.algo), env_name) if args.exp_id == 0 else args.exp_id
        run_dir, zoo_checkpoint = os.path.join(args.folder, args.algo, f"{env_name}_{exp_id}"), None
        no_checkpoint = f"{exc}{hint}"
    stats_override = None
    if args.load_last_checkpoint:
        last = _last_checkpoint(run_dir, zoo_checkpoint)
        if last is None:
            raise CLIError(f"{no_checkpoint} (and no {os.path.join(run_dir, STATE_FILE)} of --checkpoint-every)")
        steps, model_path, stats_override = last
        name_prefix = f"checkpoint-{steps}-{ModelName(args.algo, env_name)}"
    params_dir = os.path.join(run_dir, env_name)
    _check_saved_config(params_dir)
    hyperparams, stats_path = get_saved_hyperparams(params_dir, norm_reward=args.norm_reward, test_mode=True)
    stats_path = stats_override or stats_path
    env_kwargs = {**_test_env_kwargs(hyperparams, params_dir), **cli_env_kwargs}
    info_keywords = _info_keywords(hyperparams, os.path.join(params_dir, "config.yml"))
    atari_like = ExperimentManager.is_atari(env_name.gym_id) or ExperimentManager.is_minigrid(env_name.gym_id)
    deterministic = not (args.stochastic or (atari_like and not args.deterministic))
    return TrainedRun(
        algorithm, env_name.gym_id, name_prefix, model_path, run_dir, hyperparams, stats_path, env_kwargs,
        cli_env_kwargs, info_keywords, deterministic,
    )  # fmt: skip


def make_test_env(run: TrainedRun, args: argparse.Namespace, should_render: bool = False, **env_kwargs: Any) -> Any:
    """
    The run's test VecEnv: ``rl_zoo3.create_test_env`` with the saved config (wrappers, frame stacking,
    ``VecNormalize`` statistics), after ``--num-threads`` and ``--seed`` are applied.

    :param run: the run
    :param args: the parsed flags of :func:`run_parser`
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
