"""
``python -m sb3_branching train``: rl-zoo3's ``train`` with this package's algorithms, its hyperparameter entries
checked before anything is created, ``--variant``/``--demos``, the VecEnv flags (:mod:`sb3_branching.zoo.vec_env`),
``--checkpoint-every``/``--resume`` and the run's ``progress.csv`` (:mod:`sb3_branching.zoo.resume`). The command
line is described in :mod:`sb3_branching.zoo.cli`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass

import yaml

from sb3_branching.common.run_folder import unlock_run_folder
from sb3_branching.zoo.registry import (
    CLIError,
    algorithm_class,
    check_env_id,
    check_hyperparams,
    check_key_values,
    default_hyperparams_file,
    demo_callback_kwargs,
    import_gym_packages,
    register_algorithms,
    resolve_hyperparams,
)
from sb3_branching.zoo.resume import (
    CheckpointPlan,
    claim_run_folder,
    finish_run,
    prepare_resume,
    resume_run,
    resume_state,
    run_dir_of,
    zoo_checkpoints,
    zoo_progress_log,
)
from sb3_branching.zoo.vec_env import (
    RAY_ENTRY_KEY,
    VecEnvChoice,
    add_vec_env_flags,
    drop_option,
    vec_env_choice,
    zoo_train_arguments,
    zoo_vec_env,
)

__all__ = ["PROG", "train"]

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
    parser.add_argument("-f", "--log-folder", default="logs")
    parser.add_argument("--verbose", type=int, default=1)
    for flag in ("-optimize", "--uuid", "--track"):
        parser.add_argument(flag, action="store_true")
    parser.add_argument("--optimize-hyperparameters", dest="optimize", action="store_true")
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


def _train_parser() -> argparse.ArgumentParser:
    """``train``'s own flags (everything else goes to rl-zoo3)."""
    ours = argparse.ArgumentParser(prog=f"{PROG} train", add_help=False, allow_abbrev=False)
    ours.add_argument("--variant", default=None, help="use the hyperparameter entry '<env id>:<variant>'")
    ours.add_argument("--demos", default=None, metavar="DIR", help="demonstration dataset (selects the 'demo' variant)")
    ours.add_argument("--checkpoint-every", type=int, default=None, metavar="N", help="checkpoint every N env steps")
    ours.add_argument(
        "--pretrain-checkpoint",
        default=None,
        metavar="FILE",
        help="checkpoint file of the demonstration pretraining (continued from it when it exists)",
    )
    ours.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue a run from its last checkpoint")
    add_vec_env_flags(ours)
    return ours


@dataclass
class _TrainSetup:
    """What ``train`` hands rl-zoo3, once every flag and the entry are checked."""

    zoo: argparse.Namespace
    forwarded: list[str]
    choice: VecEnvChoice
    conf: str | None
    tmp: str | None


def _setup_train(extra: argparse.Namespace, rest: list[str], resuming: bool = False) -> _TrainSetup:
    """
    Check the flags and the hyperparameter entry, and write the entry rl-zoo3 reads (a variant, or ``resuming``: the
    entry without demonstration pretraining) to a temporary file.
    """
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
        no_pretraining = demo_callback_kwargs(entry) if resuming else []
        for kwargs in no_pretraining:
            kwargs["pretrain_steps"] = 0  # a resumed run was pretrained at its start
        if extra.pretrain_checkpoint is not None:
            set_pretrain_checkpoint(entry, f"{conf} entry '{key}'", extra.pretrain_checkpoint)
        if extra.variant is not None or cli_keys or no_pretraining or extra.pretrain_checkpoint is not None:
            fd, tmp = tempfile.mkstemp(prefix="sb3_branching_hyperparams_", suffix=".yml")
            with os.fdopen(fd, "w") as fh:
                yaml.safe_dump({zoo.env: entry}, fh, sort_keys=False)
            conf = tmp
        if not zoo.conf or tmp is not None:
            forwarded = drop_option(forwarded, ("-conf", "--conf-file")) + ["-conf", conf]
    elif extra.variant is not None or extra.pretrain_checkpoint is not None:
        raise CLIError("--variant, --demos and --pretrain-checkpoint need a YAML hyperparameter file (-conf FILE.yml)")
    else:
        choice = vec_env_choice(extra, {}, f"-conf {conf}", params)
        check_hyperparams(algorithm, {}, f"-conf {conf}", params)
    forwarded = zoo_train_arguments(forwarded, extra, params, choice.kind)
    return _TrainSetup(_zoo_train_flags(forwarded), forwarded, choice, conf, tmp)


def set_pretrain_checkpoint(entry: dict, where: str, path: str) -> None:
    """
    Give the demonstration callbacks of ``entry`` the pretraining checkpoint file ``path``.

    :param entry: the hyperparameter entry (changed in place)
    :param where: the entry's name, for the error
    :param path: the ``--pretrain-checkpoint`` file
    :raises CLIError: when the entry has no demonstration callback, or ``path`` is a folder
    """
    callbacks = demo_callback_kwargs(entry)
    if not callbacks:
        raise CLIError(f"--pretrain-checkpoint given, but {where} has no demonstration callback (use --demos DIR)")
    if os.path.isdir(path):
        raise CLIError(f"--pretrain-checkpoint {path}: a folder, expected a file")
    for kwargs in callbacks:
        kwargs["pretrain_checkpoint"] = os.path.abspath(path)


def _saved_argv(argv: Sequence[str]) -> list[str]:
    """``argv`` with the paths a resume reads again (``-conf``, ``--demos``, ``--pretrain-checkpoint``) made absolute."""
    out, absolute = [], False
    for arg in argv:
        if absolute and not arg.startswith("-"):
            arg = os.path.abspath(arg)
        absolute = arg in ("-conf", "--conf-file", "--demos", "--pretrain-checkpoint")
        out.append(arg)
    return out


def _checkpoint_plan(argv: Sequence[str], setup: _TrainSetup, every: int) -> CheckpointPlan:
    """The checkpoints of a run started with ``--checkpoint-every``: its folder is the one rl-zoo3 is about to create."""
    zoo = setup.zoo
    if every < 1:
        raise CLIError(f"--checkpoint-every must be >= 1 env step, got {every}")
    for flag, given in (("-optimize", zoo.optimize), ("--uuid", zoo.uuid), ("--track", zoo.track)):
        if given:
            raise CLIError(f"--checkpoint-every cannot be combined with {flag}")
    run_dir, env_name = run_dir_of(zoo.log_folder, zoo.algo, zoo.env)
    return CheckpointPlan(run_dir, every, _saved_argv(argv), env_name, verbose=zoo.verbose)


def _run_logs(
    zoo: argparse.Namespace, plan: CheckpointPlan | None
) -> tuple[contextlib.AbstractContextManager[None], str | None]:
    """
    The checkpoints of ``plan`` and the progress log of the run rl-zoo3 is about to create (``<run>/progress.csv``;
    its ``learn`` locks the folder); nothing for ``-optimize`` (its trials have no run folder) or ``--uuid`` (rl-zoo3
    draws the folder's name). Also the run folder (``None`` for those two).
    """
    if plan is not None:
        return zoo_checkpoints(zoo.algo, plan), plan.run_dir
    if zoo.optimize or zoo.uuid:
        return contextlib.nullcontext(), None
    run_dir, env_name = run_dir_of(zoo.log_folder, zoo.algo, zoo.env)
    return zoo_progress_log(zoo.algo, run_dir, env_name), run_dir


def _resume(run_dir: str) -> None:
    """
    ``train --resume RUN_DIR``: the run folder locked and checked, then the run's start flags from its checkpoint,
    its entry without pretraining.
    """
    claim_run_folder(run_dir, "--resume")
    try:
        state = resume_state(run_dir)
        extra, rest = _train_parser().parse_known_args(list(state["argv"]))
        setup = _setup_train(extra, rest, resuming=True)
        try:
            state = prepare_resume(run_dir, state)
            with zoo_vec_env(setup.choice):
                plan = resume_run(run_dir, state, setup.conf)
        finally:
            if setup.tmp is not None:
                os.unlink(setup.tmp)
        finish_run(plan)
    finally:
        unlock_run_folder(run_dir)


def train(argv: Sequence[str] | None = None) -> None:
    """
    ``python -m sb3_branching train --algo ALGO --env ID [rl-zoo3 train flags] [--variant NAME] [--demos DIR]
    [--checkpoint-every N]``, or ``python -m sb3_branching train --resume RUN_DIR`` (:mod:`sb3_branching.zoo.resume`).

    :param argv: the arguments after ``train`` (default: ``sys.argv[2:]``)
    :raises CLIError: for a bad flag value, a missing hyperparameter entry, an unknown hyperparameter or callback
        argument, a ``-params`` item that is not ``KEY:VALUE`` with a Python value, or a run that cannot be resumed
        (``main`` prints it and exits 2); nothing is created then
    :raises SystemExit: 130 when a checkpointed run was interrupted (its checkpoint is kept for ``--resume``)
    """
    argv = list(sys.argv[2:] if argv is None else argv)
    extra, rest = _train_parser().parse_known_args(argv)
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
            "  -conf FILE       hyperparameter file (default: the packaged sb3_branching/hyperparams/<algo>.yml)\n"
            "  --pretrain-checkpoint FILE  checkpoints of the demonstration pretraining (every 1,000 BC steps); a\n"
            "                   pretraining killed part of the way continues from it when started again\n"
            "  --checkpoint-every N  checkpoint every N env steps into the run folder (model, replay buffer,\n"
            "                   VecNormalize, Monitor log sizes); removed when the run finishes\n"
            "  --resume RUN_DIR continue that run from its last checkpoint, in its folder, with its flags\n"
            "                   (alone: python -m sb3_branching train --resume logs/bppo/ENV_1)\n"
            "  (every run also writes its logger records to progress.csv in the run folder; not with -optimize or\n"
            "  --uuid)\n\n"
            "rl-zoo3 flags:"
        )
        _run_zoo_train(["--help"])
        return
    if extra.resume is not None:
        others = [a for a in argv if a not in ("--resume", extra.resume) and not a.startswith("--resume=")]
        if others:
            raise CLIError(f"--resume RUN_DIR takes no other flags (the run's own come from its checkpoint), got {others}")
        _resume(extra.resume)
        return
    setup = _setup_train(extra, rest)
    plan = None if extra.checkpoint_every is None else _checkpoint_plan(argv, setup, extra.checkpoint_every)
    run_logs, run_dir = _run_logs(setup.zoo, plan)
    try:
        try:
            with zoo_vec_env(setup.choice), run_logs:
                _run_zoo_train(setup.forwarded)
        finally:
            if setup.tmp is not None:
                os.unlink(setup.tmp)
        if plan is not None:
            finish_run(plan)
    finally:
        if run_dir is not None:
            unlock_run_folder(run_dir)
