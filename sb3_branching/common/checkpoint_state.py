"""
The state of a run folder's latest checkpoint (``checkpoint.json``, :mod:`sb3_branching.common.checkpoints`): read,
checked and written.

Before a checkpoint is resumed, every key of its state is checked (:func:`check_state`: a missing key, a wrong type,
a negative counter is a :class:`CheckpointError` naming the file and the key), and the files it names
(:func:`check_checkpoint_files`): paths inside the run folder only (relative, no ``..``, no symbolic link leading
out, :func:`~sb3_branching.common.run_folder.confined_path`), and the model zip's own ``num_timesteps`` (read from its
``data`` JSON; nothing is unpickled) the state's. :func:`remove_stale_temporaries` removes what a writer killed
before its rename left.
"""

from __future__ import annotations

import json
import os
import re
import zipfile
import zlib
from typing import Any

from sb3_branching.common.progress_log import PROGRESS_FILE
from sb3_branching.common.run_folder import RunFileError, confined_path
from sb3_branching.common.save_util import atomic_write

__all__ = [
    "MONITOR_SUFFIX",
    "STATE_FILE",
    "CheckpointError",
    "check_checkpoint_files",
    "check_count",
    "check_state",
    "read_checkpoint",
    "remove_stale_temporaries",
    "write_checkpoint",
    "zip_num_timesteps",
]

#: the state file of a run folder's latest checkpoint
STATE_FILE = "checkpoint.json"
#: what SB3's Monitor log files end with (``stable_baselines3.common.monitor.Monitor.EXT``)
MONITOR_SUFFIX = "monitor.csv"
#: what :func:`~sb3_branching.common.save_util.atomic_path` names its temporary file beside the state or progress log
_STALE_TEMPORARY = re.compile(rf"\.({re.escape(STATE_FILE)}|{re.escape(PROGRESS_FILE)})\.[0-9a-f]+\.tmp")


class CheckpointError(RuntimeError):
    """A run folder that cannot be resumed as its checkpoint says (the message names the folder or file)."""


def read_checkpoint(folder: str) -> dict[str, Any] | None:
    """
    :param folder: the run folder
    :return: the state of its latest checkpoint, or ``None`` when it has none
    :raises CheckpointError: for a state file that is not a JSON object, or one of whose keys is missing or of the
        wrong type (:func:`check_state`; the message names the file and the key)
    """
    path = os.path.join(folder, STATE_FILE)
    if not os.path.isfile(path):
        return None
    try:
        with open(path) as fh:
            state = json.load(fh)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: not a checkpoint state ({exc})") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: not a checkpoint state (expected a JSON object, got {type(state).__name__})")
    check_state(path, state)
    return state


def _is_count(value: Any, least: int = 0) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= least


def check_count(path: str, state: dict[str, Any], key: str, least: int = 0, required: bool = True) -> None:
    """
    :param path: the state file, for the message
    :param state: its content
    :param key: a key of an integer count
    :param least: its smallest value
    :param required: whether a state must have it
    :raises CheckpointError: naming the file and the key, when it is missing (and ``required``), not an integer or
        smaller than ``least``
    """
    if key not in state and not required:
        return
    if not _is_count(state.get(key), least):
        got = f"got {state[key]!r}" if key in state else "missing"
        raise CheckpointError(f"{path}: key {key!r}: expected an integer >= {least}, {got}")


def check_state(path: str, state: dict[str, Any]) -> None:
    """
    Check the keys a :class:`TrainingCheckpoints` state has (its extra keys are its writer's to check).

    :param path: the state file, for the messages
    :param state: its content
    :raises CheckpointError: naming the file and the first key that is missing or of the wrong type: ``zip`` (a
        path), ``num_timesteps`` (an integer >= 0), ``monitor_bytes`` (Monitor log file name -> integer >= 0),
        ``wall_s`` (a number >= 0), ``replay_buffer`` and ``vecnormalize`` (paths; optional)
    """

    def bad(key: str, expected: str) -> CheckpointError:
        got = "missing" if key not in state else f"got {state[key]!r}"
        return CheckpointError(f"{path}: key {key!r}: expected {expected}, {got}")

    for key in ("zip", "replay_buffer", "vecnormalize"):
        if (key == "zip" or key in state) and not (isinstance(state.get(key), str) and state[key]):
            raise bad(key, "a path relative to the run folder")
    check_count(path, state, "num_timesteps")
    sizes = state["monitor_bytes"]
    if not isinstance(sizes, dict):
        raise bad("monitor_bytes", "a mapping of Monitor log names to sizes in bytes")
    for name, size in sizes.items():
        if os.path.basename(name) != name or not name.endswith(MONITOR_SUFFIX) or name.startswith("."):
            raise CheckpointError(f"{path}: key 'monitor_bytes': {name!r} is not the name of a Monitor log of the folder")
        if not _is_count(size):
            raise CheckpointError(f"{path}: key 'monitor_bytes': {name!r}: expected a size in bytes >= 0, got {size!r}")
    wall = state.get("wall_s", 0.0)
    if isinstance(wall, bool) or not isinstance(wall, (int, float)) or not wall >= 0:
        raise bad("wall_s", "a number of seconds >= 0")


def zip_num_timesteps(path: str) -> int:
    """
    The env steps a model zip was saved at, read from its ``data`` member (SB3's JSON; nothing is unpickled).

    :param path: the model zip
    :return: its ``num_timesteps``
    :raises CheckpointError: for a file that is no SB3 model zip, or whose ``num_timesteps`` is not an integer
    """
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, zlib.error, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: not a model zip of SB3 ({exc})") from None
    steps = data.get("num_timesteps") if isinstance(data, dict) else None
    if not isinstance(steps, int) or not _is_count(steps):
        raise CheckpointError(f"{path}: the model's num_timesteps is {steps!r}, not an integer >= 0")
    return steps


def check_checkpoint_files(folder: str, state: dict[str, Any]) -> str:
    """
    Check the files a state names before anything of them is loaded: each path (``zip``, ``replay_buffer``,
    ``vecnormalize``) inside ``folder`` (relative, no ``..``, no symbolic link leading out), the model there, and the
    model's ``num_timesteps`` that of the state.

    :param folder: the run folder
    :param state: its checkpoint state (:func:`read_checkpoint`)
    :return: the model zip's path
    :raises CheckpointError: naming the file and the key (or the zip and both counts)
    """
    path = os.path.join(folder, STATE_FILE)
    for key in ("zip", "replay_buffer", "vecnormalize"):
        if key in state:
            try:
                confined_path(folder, state[key], f"{path}: key {key!r}")
            except RunFileError as exc:
                raise CheckpointError(str(exc)) from None
    zip_path = os.path.join(folder, state["zip"])
    if not os.path.isfile(zip_path):
        raise CheckpointError(f"the checkpoint's model {zip_path} is missing")
    beside = os.path.dirname(zip_path)  # rl-zoo3 loads the replay buffer and VecNormalize statistics found there
    for root, folders, files in os.walk(beside):  # (links to folders are not walked: checked themselves)
        for name in folders + files:
            try:
                confined_path(folder, os.path.relpath(os.path.join(root, name), folder), f"{beside}: {name}")
            except RunFileError as exc:
                raise CheckpointError(str(exc)) from None
    steps = zip_num_timesteps(zip_path)
    if steps != state["num_timesteps"]:
        raise CheckpointError(
            f"{zip_path}: the model was saved at {steps} env steps, {path} says {state['num_timesteps']}; the "
            "checkpoint's files do not belong together"
        )
    return zip_path


def remove_stale_temporaries(folder: str) -> list[str]:
    """
    Remove the temporary files a killed writer of the state or the progress log left in ``folder``
    (``.checkpoint.json.<hex>.tmp``, ``.progress.csv.<hex>.tmp``: :func:`~sb3_branching.common.save_util.atomic_path`'s
    names); nothing else, and nothing in sub-folders. Call it only while no process writes there (under the lock).

    :param folder: the run folder
    :return: the paths removed
    """
    removed = []
    for name in sorted(os.listdir(folder)):
        path = os.path.join(folder, name)
        if _STALE_TEMPORARY.fullmatch(name) and os.path.isfile(path) and not os.path.islink(path):
            os.unlink(path)
            removed.append(path)
    return removed


def write_checkpoint(folder: str, state: dict[str, Any]) -> None:
    """
    Write ``state`` as the folder's checkpoint state, atomically (a reader sees the previous state or this one).

    :param folder: the run folder
    :param state: JSON-serialisable state (``zip``, ``num_timesteps``, ``monitor_bytes``, ``wall_s``, ...)
    """
    with atomic_write(os.path.join(folder, STATE_FILE)) as fh:
        fh.write(json.dumps(state, indent=1).encode())
