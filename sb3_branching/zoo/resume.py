"""
``train --checkpoint-every N`` and ``train --resume RUN_DIR``: rl-zoo3 runs that survive their process.

**Checkpoints.** With ``--checkpoint-every N`` the run's algorithm reaches rl-zoo3 (through ``rl_zoo3.ALGOS``, for this
run only) as a subclass whose ``learn`` adds a :class:`~sb3_branching.common.checkpoints.TrainingCheckpoints` callback
writing into the run folder rl-zoo3 creates (``<-f>/<algo>/<env>_<id>/``): every N env steps, between rollouts, the
model, an off-policy model's replay buffer and the ``VecNormalize`` statistics into ``checkpoint-<steps>/``, then
``checkpoint.json`` (the state: env steps, the size of each Monitor log, wall time, the command's arguments). A run
that finishes removes its checkpoints; one that is killed or interrupted (Ctrl-C: rl-zoo3 saves the model reached,
and ``train`` exits with status 130) keeps its latest one.

**Resume.** ``--resume RUN_DIR`` continues that run in its own folder, with the flags and hyperparameter entry of its
start (read again from the same files), once the folder is locked and its checkpoint checked
(:mod:`sb3_branching.zoo.resume_checks`):

* the Monitor logs are cut back to their size at the checkpoint (episodes finished after it are trained again, not
  logged twice) and kept as ``<rank>.s<k>.monitor.csv``; the resumed segment ``k + 1`` writes ``<rank>.monitor.csv``
  as rl-zoo3 does;
* rl-zoo3's own ``ExperimentManager`` rebuilds the envs from the run's ``args.yml`` and loads the checkpoint as it
  loads ``-i`` agents (the replay buffer beside the zip, the ``VecNormalize`` statistics); the model keeps every
  attribute it was saved with (the entry's values are not applied again, so e.g. the ``learning_starts = 0`` of a
  pretrained DQfD model stays), and ``learn`` continues: ``num_timesteps``, the learning-rate, clip-range and
  exploration schedules and ``learning_starts`` go on from the checkpoint to the run's budget (``-n``);
* demonstration pretraining (the ``pretrain_steps`` of the entry's ``LearnFromDemonstrations``) is not repeated; the
  demonstrations are loaded again (DQfD: back into the replay buffer with fresh priorities; interleaved BC: its
  episode count and its optimizer start again);
* a resumed segment ``k`` seeds the RNGs and envs with ``seed + 100003 * k`` (not the run's first episodes again);
* the progress log ``progress.csv`` (below) is cut back to the checkpoint: the rows after its ``num_timesteps``
  (``time/total_timesteps``) are removed, the rows before it (the pretraining's, without ``time/total_timesteps``,
  included) stay, and the resumed segment appends its rows to the same file (a key new in the segment becomes a new
  column, empty in the earlier rows). The records of the update just before the checkpoint are lost with the
  killed process (SB3 dumps them with the next row), so an on-policy run's first row after the resume has no
  ``train/*`` values;
* ``config.yml``, ``args.yml`` and ``command.txt`` stay those of the start. ``--eval-freq``'s ``evaluations.npz`` and
  ``best_model.zip`` and ``--save-freq``'s counters start again with the segment.

**Progress log.** Every run that ``train`` hands to rl-zoo3 with one run folder (not ``-optimize``, whose trials
have none, nor ``--uuid``, whose folder name rl-zoo3 draws at random), checkpointed or not, writes its SB3 logger
records to ``progress.csv`` in the run folder, beside the Monitor logs and the final model zip
(:class:`~sb3_branching.common.progress_log.ProgressLog`: one row per ``logger.dump``, the demonstration
pretraining's ``pretrain/*`` rows first, then ``time/*``, ``rollout/*``, ``train/*`` and interleaved BC's ``bc/*``),
on top of the console output. Its algorithm reaches rl-zoo3 as a subclass whose ``learn`` adds that callback
(:func:`progress_logging_algorithm`, for the run only, as the checkpoints' subclass does).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_branching.common.checkpoints import (
    MONITOR_SUFFIX,
    CheckpointError,
    TrainingCheckpoints,
    check_monitor_logs,
    cut_monitor_logs,
    cut_progress_log,
    read_checkpoint,
    remove_checkpoints,
    remove_stale_temporaries,
    write_checkpoint,
)
from sb3_branching.common.progress_log import PROGRESS_FILE, ProgressLog
from sb3_branching.zoo.registry import CLIError
from sb3_branching.zoo.resume_checks import (
    VERSION_KEY,
    claim_run_folder,
    load_run_args,
    package_version,
    resume_state,
)

__all__ = [
    "SEED_STRIDE",
    "VERSION_KEY",
    "CheckpointPlan",
    "checkpointing_algorithm",
    "claim_run_folder",
    "finish_run",
    "prepare_resume",
    "progress_logging_algorithm",
    "resume_run",
    "resume_state",
    "run_dir_of",
    "segment_seed",
    "zoo_checkpoints",
    "zoo_progress_log",
]

#: a resumed segment ``k`` is seeded with ``seed + SEED_STRIDE * k``
SEED_STRIDE = 100_003
#: the run files rl-zoo3 writes at every start, kept as they were written by the run's first start
_START_FILES = ("config.yml", "args.yml", "command.txt")


@dataclass
class CheckpointPlan:
    """
    One run's checkpoints, and what became of its training.

    :param run_dir: the rl-zoo3 run folder
    :param every: env steps between checkpoints
    :param argv: the ``train`` arguments of the run's start (saved in each checkpoint)
    :param env_name: rl-zoo3's name of the env (``EnvironmentName``: the id with ``/`` replaced by ``-``)
    :param segment: 0 for the start, ``k`` for the ``k``-th resume
    :param wall_before: training wall seconds of the earlier segments
    :param resumed: the model is loaded from a checkpoint (``learn`` continues its step count)
    :param verbose: print a line per checkpoint
    """

    run_dir: str
    every: int
    argv: list[str]
    env_name: str
    segment: int = 0
    wall_before: float = 0.0
    resumed: bool = False
    verbose: int = 1
    #: ``learn`` returned after reaching its budget (or a callback stopped it)
    completed: bool = False
    #: ``learn`` was interrupted (``KeyboardInterrupt``)
    interrupted: bool = False
    #: env steps when ``learn`` returned or was interrupted
    num_timesteps: int = 0
    #: the checkpoint callback of the segment's ``learn``
    checkpoints: TrainingCheckpoints | None = None

    def callback(self) -> TrainingCheckpoints:
        """:return: a checkpoint callback for one ``learn`` call of this run"""
        self.checkpoints = TrainingCheckpoints(
            self.run_dir,
            self.every,
            wall_before=self.wall_before,
            vecnormalize_path=os.path.join(self.env_name, "vecnormalize.pkl"),  # where rl-zoo3's loader looks
            extra_state={
                "argv": list(self.argv),
                "segment": self.segment,
                "every": self.every,
                VERSION_KEY: package_version(),
            },
            verbose=self.verbose,
        )
        return self.checkpoints


def segment_seed(seed: int, segment: int) -> int:
    """:return: the seed of a run's segment ``segment`` (``seed`` itself for the start)"""
    return (int(seed) + SEED_STRIDE * int(segment)) % 2**32


def _check_run_folder(run_dir: str, env_name: str, flag: str) -> None:
    """:raises CLIError: when rl-zoo3 did not create the run folder it was expected to (``config.yml`` missing)"""
    if not os.path.isfile(os.path.join(run_dir, env_name, "config.yml")):
        raise CLIError(
            f"{flag}: rl-zoo3 did not create the expected run folder {run_dir} (another run started in the same -f "
            "folder at the same time?)"
        )


def _renamed_like(cls: type[BaseAlgorithm], base: type[BaseAlgorithm]) -> type[BaseAlgorithm]:
    cls.__name__ = base.__name__
    cls.__qualname__ = base.__qualname__
    cls.__doc__ = base.__doc__
    return cls


def _callback_list(callback: Any) -> list[Any]:
    return [] if callback is None else list(callback) if isinstance(callback, list) else [callback]


def progress_logging_algorithm(base: type[BaseAlgorithm], run_dir: str, env_name: str) -> type[BaseAlgorithm]:
    """
    ``base`` with a ``learn`` that writes the logger records to ``<run_dir>/progress.csv``
    (:class:`~sb3_branching.common.progress_log.ProgressLog`, the first callback, so that it logs what the
    others log at the start of training).

    :param base: the algorithm class rl-zoo3 would build (``rl_zoo3.ALGOS[algo]``)
    :param run_dir: the run folder rl-zoo3 creates
    :param env_name: rl-zoo3's name of the env (the folder of ``config.yml`` in ``run_dir``)
    :return: the subclass (same name; its zips are ``base``'s)
    """

    class ProgressLogging(base):  # type: ignore[valid-type, misc]
        def learn(self, total_timesteps: int, callback: Any = None, **kwargs: Any) -> Any:
            _check_run_folder(run_dir, env_name, f"train ({PROGRESS_FILE})")
            claim_run_folder(run_dir, "train into")  # (this process' own resume holds it already)
            return super().learn(total_timesteps, callback=[ProgressLog(run_dir), *_callback_list(callback)], **kwargs)

    return _renamed_like(ProgressLogging, base)


def checkpointing_algorithm(base: type[BaseAlgorithm], plan: CheckpointPlan) -> type[BaseAlgorithm]:
    """
    ``base`` with a ``learn`` that writes the checkpoints of ``plan`` (and, for a resumed run, continues the step count
    to the budget it is given) and, for a resumed run, a ``load`` that keeps the saved attributes.

    :param base: the algorithm class rl-zoo3 would build (``rl_zoo3.ALGOS[algo]``)
    :param plan: the run's checkpoints
    :return: the subclass (same name; its zips are ``base``'s)
    """

    class Checkpointing(base):  # type: ignore[valid-type, misc]
        def learn(self, total_timesteps: int, callback: Any = None, **kwargs: Any) -> Any:
            _check_run_folder(plan.run_dir, plan.env_name, "--checkpoint-every")
            if plan.resumed:
                total_timesteps = max(int(total_timesteps) - self.num_timesteps, 0)  # SB3 adds num_timesteps back
                kwargs["reset_num_timesteps"] = False
            callbacks = _callback_list(callback)
            try:
                result = super().learn(total_timesteps, callback=[*callbacks, plan.callback()], **kwargs)
            except KeyboardInterrupt:
                plan.interrupted = True
                raise
            finally:
                plan.num_timesteps = int(self.num_timesteps)
            plan.completed = True
            return result

        @classmethod
        def load(cls, path: Any, env: Any = None, device: Any = "auto", **kwargs: Any) -> Any:
            if plan.resumed:  # the checkpoint's attributes are the run's state: the entry's values are not applied
                kwargs = {k: v for k, v in kwargs.items() if k in ("seed", "tensorboard_log", "verbose", "force_reset")}
            return super().load(path, env=env, device=device, **kwargs)

    return _renamed_like(Checkpointing, base)


@contextlib.contextmanager
def _zoo_algorithm(algo: str, wrap: Any) -> Iterator[None]:
    """``rl_zoo3.ALGOS[algo]`` replaced by ``wrap(ALGOS[algo])`` for the duration of the block (restored afterwards)."""
    import rl_zoo3

    from sb3_branching.zoo.registry import register_algorithms

    register_algorithms()
    saved = rl_zoo3.ALGOS[algo]
    rl_zoo3.ALGOS[algo] = wrap(saved)
    try:
        yield
    finally:
        rl_zoo3.ALGOS[algo] = saved


def zoo_checkpoints(algo: str, plan: CheckpointPlan) -> contextlib.AbstractContextManager[None]:
    """
    Let rl-zoo3 build ``algo`` as :func:`checkpointing_algorithm` of :func:`progress_logging_algorithm` for the
    duration of the block (``rl_zoo3.ALGOS`` is restored afterwards): a checkpointed run also writes its progress log.

    :param algo: the ``--algo`` name
    :param plan: the run's checkpoints
    :return: the context manager
    """
    return _zoo_algorithm(
        algo, lambda base: checkpointing_algorithm(progress_logging_algorithm(base, plan.run_dir, plan.env_name), plan)
    )


def zoo_progress_log(algo: str, run_dir: str, env_name: str) -> contextlib.AbstractContextManager[None]:
    """
    Let rl-zoo3 build ``algo`` as :func:`progress_logging_algorithm` for the duration of the block (``rl_zoo3.ALGOS``
    is restored afterwards).

    :param algo: the ``--algo`` name
    :param run_dir: the run folder rl-zoo3 is about to create (:func:`run_dir_of`)
    :param env_name: rl-zoo3's name of the env
    :return: the context manager
    """
    return _zoo_algorithm(algo, lambda base: progress_logging_algorithm(base, run_dir, env_name))


def run_dir_of(log_folder: str, algo: str, env_id: str) -> tuple[str, str]:
    """
    The folder rl-zoo3's ``ExperimentManager`` will create for the next run (as it computes it).

    :param log_folder: ``-f``
    :param algo: ``--algo``
    :param env_id: ``--env``
    :return: the run folder and rl-zoo3's env name
    """
    from huggingface_sb3 import EnvironmentName
    from rl_zoo3.utils import get_latest_run_id

    env_name = EnvironmentName(env_id)
    log_path = f"{log_folder}/{algo}/"
    return os.path.join(log_path, f"{env_name}_{get_latest_run_id(log_path, env_name) + 1}"), str(env_name)


# --- resume ---------------------------------------------------------------------------------------------------------
def _rotated_name(name: str, segment: int) -> str | None:
    """``<rank>.monitor.csv`` (rl-zoo3's name, the current segment's log) -> ``<rank>.s<segment>.monitor.csv``."""
    rank = name[: -len("." + MONITOR_SUFFIX)] if name.endswith("." + MONITOR_SUFFIX) else ""
    return f"{rank}.s{segment}.{MONITOR_SUFFIX}" if rank.isdigit() else None


def prepare_resume(run_dir: str, state: dict[str, Any]) -> dict[str, Any]:
    """
    Make ``run_dir`` ready to go on from its checkpoint: its Monitor logs cut back to the checkpoint (the current
    segment's ``<rank>.monitor.csv`` renamed ``<rank>.s<k>.monitor.csv``), its ``progress.csv`` cut back to the
    checkpoint's ``num_timesteps``, the state moved to segment ``k + 1``. Every log is checked before anything is
    changed; safe to repeat after a crash at any point.

    :param run_dir: the run folder
    :param state: its checkpoint state (:func:`resume_state`)
    :return: the new state (its ``segment`` is the resumed segment's)
    :raises CLIError: for Monitor logs that do not match the checkpoint (missing or shorter) or a progress log that is
        no CSV table; nothing is changed then
    """
    remove_stale_temporaries(run_dir)  # of a writer killed before its rename (the run folder is locked)
    segment = int(state.get("segment", 0))
    sizes: dict[str, int] = {}  # the logs after the renames
    present: dict[str, int] = {}  # the same logs under the names they have now
    renames: list[tuple[str, str, int]] = []
    for name, size in state.get("monitor_bytes", {}).items():
        rotated = _rotated_name(name, segment)
        if rotated is not None and os.path.isfile(os.path.join(run_dir, name)):
            renames.append((os.path.join(run_dir, name), os.path.join(run_dir, rotated), size))
            present[name] = size
        elif rotated is not None and os.path.isfile(os.path.join(run_dir, rotated)):
            present[rotated] = size  # renamed already by an earlier attempt
        else:
            present[name] = size  # a log of an earlier segment (or one that is missing: named as the checkpoint has it)
        sizes[rotated or name] = size
    try:
        check_monitor_logs(run_dir, present)
        cut_progress_log(os.path.join(run_dir, PROGRESS_FILE), int(state["num_timesteps"]))  # checked, then replaced
    except CheckpointError as exc:
        raise CLIError(f"--resume {run_dir}: {exc}") from None
    for current, target, size in renames:
        with open(current, "r+b") as fh:
            fh.truncate(size)
        os.replace(current, target)
    try:
        cut_monitor_logs(run_dir, sizes)
    except CheckpointError as exc:  # (checked above: only a log changed meanwhile)
        raise CLIError(f"--resume {run_dir}: {exc}") from None
    state = {**state, "monitor_bytes": sizes, "segment": segment + 1}
    write_checkpoint(run_dir, state)
    return state


def resume_run(run_dir: str, state: dict[str, Any], conf: str | None, verbose: int | None = None) -> CheckpointPlan:
    """
    Train the run of ``run_dir`` on from its checkpoint (after :func:`prepare_resume`) with rl-zoo3's
    ``ExperimentManager``, built from the run's ``args.yml`` as ``rl_zoo3.train`` builds it, in the run's own folder.

    :param run_dir: the run folder
    :param state: its checkpoint state
    :param conf: the hyperparameter file of the resumed segment (the start's entry, without pretraining)
    :param verbose: verbosity of the checkpoint lines (default: the run's ``--verbose``)
    :return: the plan, with what became of the training
    """
    import torch as th
    from rl_zoo3.exp_manager import ExperimentManager
    from stable_baselines3.common.utils import set_random_seed

    args, params_path = load_run_args(run_dir)
    if getattr(args, "optimize_hyperparameters", False):
        raise CLIError(f"--resume {run_dir}: a hyperparameter optimisation (-optimize) cannot be resumed")
    seed = segment_seed(args.seed, state["segment"])
    set_random_seed(seed)
    if getattr(args, "num_threads", -1) > 0:
        th.set_num_threads(args.num_threads)
    env_name = os.path.basename(params_path)
    plan = CheckpointPlan(
        run_dir,
        int(state["every"]),
        list(state["argv"]),
        env_name,
        segment=int(state["segment"]),
        wall_before=float(state.get("wall_s", 0.0)),
        resumed=True,
        verbose=int(args.verbose if verbose is None else verbose),
    )
    print(
        f"Resuming {run_dir} at {state['num_timesteps']} env steps (segment {plan.segment}, seed {seed}) from {state['zip']}",
        flush=True,
    )
    exp_manager = ExperimentManager(
        args,
        args.algo,
        args.env,
        args.log_folder,
        args.tensorboard_log,
        args.n_timesteps,
        args.eval_freq,
        args.eval_episodes,
        args.save_freq,
        args.hyperparams,
        args.env_kwargs,
        args.eval_env_kwargs,
        trained_agent=os.path.join(run_dir, state["zip"]),  # loaded as -i is, with the replay buffer beside it
        truncate_last_trajectory=args.truncate_last_trajectory,
        seed=seed,
        log_interval=args.log_interval,
        save_replay_buffer=args.save_replay_buffer,
        verbose=args.verbose,
        vec_env_type=args.vec_env,
        n_eval_envs=args.n_eval_envs,
        device=args.device,
        config=conf,
        show_progress=args.progress,
    )
    exp_manager.save_path, exp_manager.params_path = run_dir, params_path
    kept = {}
    for name in _START_FILES:
        path = os.path.join(params_path, name)
        if os.path.isfile(path):
            with open(path, "rb") as fh:
                kept[path] = fh.read()
    with zoo_checkpoints(args.algo, plan):
        try:
            results = exp_manager.setup_experiment()
        finally:
            for path, content in kept.items():  # rl-zoo3 rewrote them for this segment
                with open(path, "wb") as fh:
                    fh.write(content)
        assert results is not None
        model, _ = results
        exp_manager.learn(model)
        exp_manager.save_trained_model(model)
    return plan


def finish_run(plan: CheckpointPlan) -> None:
    """
    After rl-zoo3 saved the final model: remove the checkpoints of a completed run, or tell how to resume.

    :param plan: the run
    :raises SystemExit: 130 when training was interrupted (the checkpoint is kept)
    """
    if plan.completed:
        remove_checkpoints(plan.run_dir, state=True)
        if plan.checkpoints is not None and plan.verbose:
            wall = plan.checkpoints.wall_s()
            print(f"Finished at {plan.num_timesteps} env steps, {wall:.0f} s of training in {plan.segment + 1} segment(s)")
        return
    state = read_checkpoint(plan.run_dir)
    where = f"its checkpoint at {state['num_timesteps']} env steps" if state else "no checkpoint yet"
    print(
        f"Training stopped at {plan.num_timesteps} env steps ({where}); continue with: "
        f"python -m sb3_branching train --resume {plan.run_dir}",
        flush=True,
    )
    raise SystemExit(130)
