"""
Resumable training runs: checkpoints that hold what a run needs to continue, taken so that a process killed at any
instant leaves a usable one, and the Monitor logs cut back to a checkpoint when the run resumes.

A run folder with checkpoints holds::

    checkpoint.json        the state: the commit point of a checkpoint (written atomically, last)
    checkpoint-<N>/        model.zip, replay_buffer.pkl (off-policy models), VecNormalize statistics (if any)
    *.monitor.csv          SB3 Monitor logs, one row per finished episode (flushed after each row)
    progress.csv           the SB3 logger's records, one row per dump (when the run writes them: ProgressLog)

``checkpoint.json`` holds ``zip`` (the model, relative to the folder), ``num_timesteps``, ``monitor_bytes`` (the size
of every ``*.monitor.csv`` of the folder at the checkpoint), ``wall_s`` (training wall seconds up to it) and whatever
the caller adds (``extra_state``). :class:`TrainingCheckpoints` writes a checkpoint every ``every`` env steps,
between two rollouts (after the update of the previous one, so the weights, the optimizer, the replay buffer and
``num_timesteps`` agree): first the files into a new ``checkpoint-<N>/``, then the state, then it removes the older
checkpoints. A process killed before the state is written leaves the previous checkpoint in charge. A finished run
removes the state first, then the checkpoints (:func:`remove_checkpoints`): killed in between, it is a finished run.

Before a checkpoint is resumed, every key of its state is checked (:func:`check_state`), and the files it names
(:func:`check_checkpoint_files`; both in :mod:`~sb3_branching.common.checkpoint_state`, with the state's reading
and writing): paths inside the run folder only, the model zip's own ``num_timesteps`` the state's.

Resuming a run (:func:`cut_monitor_logs`) cuts every Monitor log back to its size at the checkpoint and removes the
logs created after it: the episodes that finished after the checkpoint are trained again and logged once, not twice.
Episodes in progress at a checkpoint are lost with the process (the resumed envs start new ones), so the env steps
counted from finished episodes run slightly behind ``num_timesteps`` after a resume.

The run's SB3 logger records (``progress.csv``, :mod:`sb3_branching.common.progress_log`) are cut back to the
checkpoint's ``num_timesteps`` (:func:`cut_progress_log`): the rows logged after it are removed, and the resumed run
appends its own.

A finished run's logs are compressed for committing with :func:`compress_monitor_logs` (``*.monitor.csv.gz``, which
:func:`sb3_branching.report.load_episodes` reads as they are), or with :func:`compress_run_logs`, which also
compresses its progress log (``progress.csv.gz``, read by :func:`sb3_branching.report.read_progress_log`).
"""

from __future__ import annotations

import csv
import glob
import gzip
import os
import shutil
import time
from collections.abc import Callable
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from sb3_branching.common.checkpoint_state import (
    MONITOR_SUFFIX,
    STATE_FILE,
    CheckpointError,
    check_checkpoint_files,
    check_count,
    check_state,
    read_checkpoint,
    remove_stale_temporaries,
    write_checkpoint,
    zip_num_timesteps,
)
from sb3_branching.common.progress_log import PROGRESS_FILE, TIMESTEPS_KEY
from sb3_branching.common.run_folder import RunFileError, confined_path
from sb3_branching.common.save_util import atomic_path, atomic_write

__all__ = [
    "MONITOR_SUFFIX",
    "STATE_FILE",
    "CheckpointError",
    "TrainingCheckpoints",
    "check_checkpoint_files",
    "check_count",
    "check_monitor_logs",
    "check_state",
    "compress_monitor_logs",
    "compress_run_logs",
    "cut_monitor_logs",
    "cut_progress_log",
    "monitor_sizes",
    "read_checkpoint",
    "remove_checkpoints",
    "remove_stale_temporaries",
    "write_checkpoint",
    "zip_num_timesteps",
]

_CHECKPOINT_PREFIX = "checkpoint-"


def monitor_sizes(folder: str, sync: bool = True) -> dict[str, int]:
    """
    :param folder: a folder (not searched recursively)
    :param sync: ``fsync`` each log first, so that the sizes survive a power loss
    :return: file name -> size in bytes of each ``*.monitor.csv`` in it
    """
    sizes = {}
    for path in sorted(glob.glob(os.path.join(folder, "*" + MONITOR_SUFFIX))):
        if sync:
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        sizes[os.path.basename(path)] = os.path.getsize(path)
    return sizes


def check_monitor_logs(folder: str, sizes: dict[str, int]) -> None:
    """
    :param folder: the run folder
    :param sizes: file name -> size in bytes at the checkpoint
    :raises CheckpointError: for a listed log that is missing or shorter than its size
    """
    for name, size in sizes.items():
        try:
            path = confined_path(folder, name, f"{os.path.join(folder, STATE_FILE)}: key 'monitor_bytes'")
        except RunFileError as exc:  # a log that is a link to a file elsewhere: it would be cut
            raise CheckpointError(str(exc)) from None
        if not os.path.isfile(path):
            raise CheckpointError(f"{path}: Monitor log of the checkpoint is missing; the run cannot be resumed")
        if os.path.getsize(path) < size:
            raise CheckpointError(
                f"{path}: Monitor log is shorter ({os.path.getsize(path)} bytes) than at the checkpoint ({size} bytes)"
            )


def cut_monitor_logs(folder: str, sizes: dict[str, int]) -> list[str]:
    """
    Cut the Monitor logs of ``folder`` back to ``sizes`` (a checkpoint's ``monitor_bytes``): each listed log is
    truncated to its size, each ``*.monitor.csv`` not listed (created after the checkpoint) is removed.

    :param folder: the run folder
    :param sizes: file name -> size in bytes
    :return: the paths removed
    :raises CheckpointError: for a listed log that is missing or shorter than its size (nothing is changed then)
    """
    check_monitor_logs(folder, sizes)
    removed = []
    for path in sorted(glob.glob(os.path.join(folder, "*" + MONITOR_SUFFIX))):
        name = os.path.basename(path)
        if name not in sizes:
            os.unlink(path)
            removed.append(path)
        elif os.path.getsize(path) > sizes[name]:
            with open(path, "r+b") as fh:
                fh.truncate(sizes[name])
    return removed


def cut_progress_log(path: str, num_timesteps: int) -> int:
    """
    Cut a progress log (``progress.csv``) back to a checkpoint at ``num_timesteps`` env steps: the rows from the
    first whose ``time/total_timesteps`` is larger on are removed (with any incomplete last line: a row being written
    when the process died); the rows before it stay, those without ``time/total_timesteps`` (pretraining) included.
    The file is checked before it is changed, and replaced atomically; a missing file is left missing.

    :param path: the progress log
    :param num_timesteps: the checkpoint's env steps
    :return: the number of lines removed
    :raises CheckpointError: for a file whose header or rows do not make a CSV table (a row with another number of
        fields than the header, a ``time/total_timesteps`` that is not a number); nothing is changed then
    """
    if not os.path.isfile(path):
        return 0
    with open(path, newline="") as fh:
        text = fh.read()
    # split on "\n" only, as SB3's writer ends its rows (str.splitlines would also split inside a field)
    *lines, tail = text.split("\n")  # tail: "" after a final newline, else an incomplete line
    if not lines:
        kept: list[str] = []
    else:
        header = next(csv.reader([lines[0]]), [])
        column = header.index(TIMESTEPS_KEY) if TIMESTEPS_KEY in header else None
        kept = lines[:1]
        for number, line in enumerate(lines[1:], start=2):
            fields = next(csv.reader([line]), [])
            if len(fields) != len(header):
                raise CheckpointError(
                    f"{path}: line {number} has {len(fields)} fields, the header {len(header)}; remove the file to "
                    "resume without the earlier progress rows"
                )
            value = fields[column] if column is not None else ""
            try:
                after = value != "" and float(value) > num_timesteps
            except ValueError:
                raise CheckpointError(f"{path}: line {number}: {TIMESTEPS_KEY} {value!r} is not a number") from None
            if after:
                break
            kept.append(line)
    removed = len(lines) - len(kept) + (tail != "")
    if removed:
        with atomic_write(path) as fh:
            fh.write("".join(line + "\n" for line in kept).encode())
    return removed


def _compress(paths: list[str]) -> list[str]:
    """Replace each file by its gzip-compressed ``<path>.gz`` (written atomically before the original is removed)."""
    written = []
    for path in paths:
        with atomic_path(path + ".gz") as tmp, open(path, "rb") as src, gzip.open(tmp, "wb") as dst:
            shutil.copyfileobj(src, dst)
        os.unlink(path)
        written.append(path + ".gz")
    return written


def compress_monitor_logs(folder: str, recursive: bool = True) -> list[str]:
    """
    Replace each ``*.monitor.csv`` by ``*.monitor.csv.gz`` (gzip, written atomically before the original is
    removed; an existing ``.gz`` of the same name is replaced).

    :param folder: the folder
    :param recursive: also compress the logs of sub-folders (e.g. ``<run>/tests/<name>/``)
    :return: the compressed files written
    """
    pattern = os.path.join(folder, "**" if recursive else "", "*" + MONITOR_SUFFIX)
    return _compress(sorted(glob.glob(pattern, recursive=recursive)))


def compress_run_logs(folder: str, recursive: bool = True) -> list[str]:
    """
    The logs of finished runs, compressed for committing: :func:`compress_monitor_logs`, then each ``progress.csv``
    (the SB3 logger's records, :mod:`sb3_branching.common.progress_log`) replaced by ``progress.csv.gz`` alike.

    :param folder: the folder (e.g. a campaign job's, holding its rl-zoo3 run folder)
    :param recursive: also compress the logs of sub-folders
    :return: the compressed files written (the Monitor logs first)
    """
    pattern = os.path.join(folder, "**" if recursive else "", PROGRESS_FILE)
    return compress_monitor_logs(folder, recursive) + _compress(sorted(glob.glob(pattern, recursive=recursive)))


def remove_checkpoints(
    folder: str, keep: str | None = None, state: bool = False, on_removed: Callable[[str], None] | None = None
) -> None:
    """
    Remove the checkpoints of ``folder``: every ``checkpoint-*`` file or folder except ``keep``. With ``state``, the
    state file goes first (the run is finished from then on, whatever is left), then the checkpoints: a process
    killed in between leaves a run that ``--resume`` reports as finished, never a state naming a removed model.

    :param folder: the run folder
    :param keep: the name of one to keep (the current checkpoint's)
    :param state: also remove the state file (``checkpoint.json``), first
    :param on_removed: called with each path once it is removed
    """
    state_path = os.path.join(folder, STATE_FILE)
    if state and os.path.exists(state_path):
        os.unlink(state_path)
        _fsync_folder(folder)
        if on_removed is not None:
            on_removed(state_path)
    for path in sorted(glob.glob(os.path.join(folder, _CHECKPOINT_PREFIX + "*"))):
        if os.path.basename(path) == keep:
            continue
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        else:
            os.unlink(path)
        if on_removed is not None:
            on_removed(path)


def _fsync_folder(folder: str) -> None:
    """Flush a folder's entries (an unlink) to the disk."""
    fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class TrainingCheckpoints(BaseCallback):
    """
    Every ``every`` env steps, at the start of a rollout (after the previous update): the model into
    ``<folder>/checkpoint-<num_timesteps>/model.zip``, an off-policy model's replay buffer (``replay_buffer.pkl``,
    with ``save_replay_buffer``), the ``VecNormalize`` statistics (``vecnormalize_path``, if the training env has
    them), then the state in ``<folder>/checkpoint.json``; older checkpoints are then removed (module docstring).

    :param folder: the run folder (its ``*.monitor.csv`` are the Monitor logs measured)
    :param every: env steps between checkpoints (the first one ``every`` steps after training starts)
    :param wall_before: training wall seconds of the run's earlier segments (``wall_s`` adds them)
    :param save_replay_buffer: save an off-policy model's replay buffer (needed to resume it as it was)
    :param vecnormalize_path: where the ``VecNormalize`` statistics go, relative to the checkpoint's folder
    :param extra_state: more JSON-serialisable keys of every state written
    :param verbose: 1: one line per checkpoint
    """

    def __init__(
        self,
        folder: str,
        every: int,
        wall_before: float = 0.0,
        save_replay_buffer: bool = True,
        vecnormalize_path: str = "vecnormalize.pkl",
        extra_state: dict[str, Any] | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if int(every) < 1:
            raise ValueError(f"TrainingCheckpoints: every must be >= 1 env step, got {every}")
        self.folder = folder
        self.every = int(every)
        self.wall_before = float(wall_before)
        self.save_replay_buffer = save_replay_buffer
        self.vecnormalize_path = vecnormalize_path
        self.extra_state = dict(extra_state or {})
        self.start = time.perf_counter()
        self.last = -1
        #: the state of the latest checkpoint written by this callback
        self.state: dict[str, Any] | None = None

    def _on_training_start(self) -> None:
        self.start = time.perf_counter()
        self.last = self.model.num_timesteps

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        if self.last < 0:
            self.last = self.model.num_timesteps
        if self.model.num_timesteps - self.last >= self.every:
            self.save()

    def wall_s(self) -> float:
        """:return: training wall seconds of the run so far (earlier segments included)"""
        return self.wall_before + time.perf_counter() - self.start

    def save(self) -> dict[str, Any]:
        """
        Write a checkpoint now (between rollouts).

        :return: the state written
        """
        steps = int(self.model.num_timesteps)
        self.last = steps
        name = f"{_CHECKPOINT_PREFIX}{steps}"
        where = os.path.join(self.folder, name)
        if os.path.isdir(where):
            shutil.rmtree(where)  # a checkpoint of the same step count whose state was never written
        os.makedirs(where)
        self.model.save(os.path.join(where, "model.zip"))
        files = {"zip": f"{name}/model.zip"}
        save_buffer = getattr(self.model, "save_replay_buffer", None)
        if self.save_replay_buffer and callable(save_buffer) and getattr(self.model, "replay_buffer", None) is not None:
            save_buffer(os.path.join(where, "replay_buffer.pkl"))
            files["replay_buffer"] = f"{name}/replay_buffer.pkl"
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            path = os.path.join(where, self.vecnormalize_path)
            os.makedirs(os.path.dirname(path), exist_ok=True)
            vec_normalize.save(path)
            files["vecnormalize"] = f"{name}/{self.vecnormalize_path}"
        state = {
            **self.extra_state,
            **files,
            "num_timesteps": steps,
            "monitor_bytes": monitor_sizes(self.folder),
            "wall_s": round(self.wall_s(), 3),
        }
        write_checkpoint(self.folder, state)
        remove_checkpoints(self.folder, keep=name)
        self.state = state
        if self.verbose:
            print(f"Checkpoint at {steps} env steps: {where}")
        return state
