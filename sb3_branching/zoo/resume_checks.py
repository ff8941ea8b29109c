"""
What ``train --resume RUN_DIR`` checks before it changes anything in the run folder (:mod:`sb3_branching.zoo.resume`):
the folder is this process' (:func:`claim_run_folder`: the lock of :mod:`sb3_branching.common.run_folder`) and
writable, its checkpoint state and the files it names are sound (:func:`resume_state`), and its ``args.yml`` reads
safely (:func:`load_run_args`). Each refusal is a one-line :class:`~sb3_branching.zoo.registry.CLIError` naming the file and
the key; nothing is changed then.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from sb3_branching.common.checkpoints import (
    STATE_FILE,
    CheckpointError,
    check_checkpoint_files,
    check_count,
    read_checkpoint,
)
from sb3_branching.common.model_zip import package_version
from sb3_branching.common.run_folder import (
    RunFileError,
    RunFolderBusyError,
    load_zoo_yaml,
    lock_run_folder,
    unlock_run_folder,
)
from sb3_branching.zoo.registry import CLIError

__all__ = ["VERSION_KEY", "claim_run_folder", "load_run_args", "package_version", "resume_state"]

#: the key of the package version that wrote a checkpoint state
VERSION_KEY = "sb3_branching_version"


def claim_run_folder(run_dir: str, flag: str) -> None:
    """
    Lock ``run_dir`` for this process (:func:`~sb3_branching.common.run_folder.lock_run_folder`: released when the
    process ends) and check that it can be written, before anything in it is changed.

    :param run_dir: the run folder
    :param flag: the flag or command, for the messages
    :raises CLIError: for a folder that is not there, is trained by another process (naming its pid) or cannot be
        written (a read-only file system or folder); nothing is changed then
    """
    if not os.path.isdir(run_dir):
        raise CLIError(f"{flag} {run_dir}: no such folder")
    try:
        lock_run_folder(run_dir)
    except RunFolderBusyError as exc:
        raise CLIError(f"{flag} {run_dir}: {exc}") from None
    except OSError as exc:
        raise CLIError(f"{flag} {run_dir}: the run folder cannot be written ({exc.strerror or exc})") from None
    if not os.access(run_dir, os.W_OK | os.X_OK):
        unlock_run_folder(run_dir)
        raise CLIError(f"{flag} {run_dir}: the run folder cannot be written (no write permission)")


def load_run_args(run_dir: str) -> tuple[argparse.Namespace, str]:
    """
    :param run_dir: the run folder
    :return: the rl-zoo3 arguments of the run's start (``<run>/<env>/args.yml``, read safely) and the env folder
    :raises CLIError: for none or several ``args.yml``, or one that does not read safely (naming it)
    """
    found = [
        os.path.join(run_dir, d) for d in sorted(os.listdir(run_dir)) if os.path.isfile(os.path.join(run_dir, d, "args.yml"))
    ]
    if len(found) != 1:
        raise CLIError(f"--resume {run_dir}: expected one <env>/args.yml of rl-zoo3 in the run folder, found {len(found)}")
    try:
        saved = load_zoo_yaml(os.path.join(found[0], "args.yml"))  # rl-zoo3's OrderedDict of the parsed flags
    except RunFileError as exc:
        raise CLIError(f"--resume {run_dir}: {exc}") from None
    return argparse.Namespace(**saved), found[0]


def resume_state(run_dir: str) -> dict[str, Any]:
    """
    :param run_dir: the run folder to resume
    :return: its checkpoint state (nothing is changed)
    :raises CLIError: for a folder that is not there, has no checkpoint (naming why: finished, or never checkpointed),
        a state key that is missing or of the wrong type (naming the file and the key), a path in it that leads out of
        the folder, or a model that is missing or was saved at other env steps than the state's
    """
    if not os.path.isdir(run_dir):
        raise CLIError(f"--resume {run_dir}: no such folder")
    try:
        state = read_checkpoint(run_dir)
    except CheckpointError as exc:
        raise CLIError(f"--resume {run_dir}: {exc}") from None
    if state is None:
        finished = [f for f in os.listdir(run_dir) if f.endswith(".zip") and not f.startswith(("best_model", "rl_model"))]
        why = (
            f"it finished (final model {finished[0]}; checkpoints are removed at the end)"
            if finished
            else "it was started without --checkpoint-every, or stopped before its first checkpoint"
        )
        raise CLIError(f"--resume {run_dir}: no checkpoint ({STATE_FILE}) in the run folder: {why}")
    path = os.path.join(run_dir, STATE_FILE)
    argv, version = state.get("argv"), state.get(VERSION_KEY, "")
    if not (isinstance(argv, list) and all(isinstance(arg, str) for arg in argv)):
        got = f"got {argv!r}" if "argv" in state else "missing (not written by python -m sb3_branching train?)"
        raise CLIError(f"--resume {run_dir}: {path}: key 'argv': expected the start's arguments (strings), {got}")
    if not isinstance(version, str):
        raise CLIError(f"--resume {run_dir}: {path}: key {VERSION_KEY!r}: expected a version string, got {version!r}")
    try:
        check_count(path, state, "every", least=1)
        check_count(path, state, "segment", required=False)
        check_checkpoint_files(run_dir, state)
    except CheckpointError as exc:
        raise CLIError(f"--resume {run_dir}: {exc}") from None
    load_run_args(run_dir)  # read (safely) before anything is changed
    written, running = state.get(VERSION_KEY), package_version()
    if written is not None and written != running:
        print(
            f"warning: --resume {run_dir}: its checkpoint was written by sb3_branching {written}, this is sb3_branching "
            f"{running}",
            file=sys.stderr,
            flush=True,
        )
    return state
