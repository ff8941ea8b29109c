"""
MineRL's dataset format (data versions 3 and 4, see ``MINERL.md``): :func:`load_demonstrations` reads it into
:class:`~sb3_branching.common.demonstrations.Demonstrations`
(:func:`~sb3_branching.envs.minerl.writer.write_minerl_dataset` writes it)::

    <data_dir>/VERSION                              e.g. "4"
    <data_dir>/<env_name>/<stream>/recording.mp4    the ``pov`` frames (H.264, 20 fps)
                                  /rendered.npz     ``observation$...``, ``action$...`` and ``reward`` arrays
                                  /metadata.json    success, duration_steps, true_video_frame_count, ...

Two kinds of streams go through the same loader:

* **MineRL streams** (``rendered.npz`` has ``action$camera``: human MineRL data, or anything written with MineRL's
  keys): observations are converted as :class:`~sb3_branching.envs.minerl.MineRLAdapter` converts them
  (``{"pov", "vector": [compass / 180, dirt / 64]}`` for Navigate, ``{"pov"}`` for Treechop; ``compassAngle``
  (v3) and ``compass$angle`` (v4) both), actions with
  :func:`~sb3_branching.envs.minerl.minerl_to_native_action` (``place`` strings, ``camera = [pitch, yaw]``).
* **Generic streams** (written by :func:`~sb3_branching.envs.minerl.recording.record_demonstrations` on any env,
  e.g. the scripted ViZDoom expert): ``observation$<key>`` holds every observation key but ``pov`` and
  ``action$<key>`` every leaf of the base env's native action (nested keys joined with ``$``). Reading them needs
  the ``env``.

Actions are then encoded through the env's action wrappers (:mod:`sb3_branching.envs.minerl.encoding`), so that they
are in the flat encoding the agent acts in. The frame alignment is minerl's own: with ``N`` states
(``len(reward) + 1``) the first ``true_video_frame_count - N`` video frames are skipped, the remaining ``N`` are the
``pov`` of states ``0..N-1``, the last ``pov`` is replaced by the one before it, and transition ``i`` is
``(obs[i], act[i], reward[i], obs[i + 1], done = i == N - 2)``.

Nothing bad loads silently. A stream is refused (a :class:`~sb3_branching.common.demonstrations.DatasetError`
naming it; skipped with a warning under ``on_error="skip"``) when a file is missing, truncated or corrupt
(``rendered.npz`` is CRC-checked), when an array holds NaN / infinite values (naming the key and the row), when
arrays have the wrong number of rows, when ``metadata.json`` is malformed or its ``duration_steps`` differs from
``len(reward)`` (arrays that lost rows would shift every frame against its action; see
:mod:`~sb3_branching.envs.minerl.layout`), or when the video has too few frames.
"""

from __future__ import annotations

import os
import warnings
from collections import OrderedDict
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_branching.common.binding import neutral_action
from sb3_branching.common.demonstrations import DatasetError, Demonstrations, check_finite, read_npz
from sb3_branching.common.spaces import HybridBox
from sb3_branching.envs.action_layout import native_action_space
from sb3_branching.envs.minerl.actions import minerl_action_keys, minerl_to_native_action
from sb3_branching.envs.minerl.adapter import MineRLAdapter, navigate_vector
from sb3_branching.envs.minerl.encoding import ActionEncoder, unwrap_vec_env, wrapper_chain
from sb3_branching.envs.minerl.layout import (
    POV_KEY,
    SUPPORTED_VERSIONS,
    check_step_count,
    find_streams,
    leading_frames,
    progress,
    read_metadata,
    read_version,
)
from sb3_branching.envs.minerl.video import read_video

__all__ = ["load_demonstrations", "native_from_leaves", "native_leaves"]


# --- action leaves ----------------------------------------------------------------------------------------------------
def native_from_leaves(space: spaces.Space, leaves: Mapping[str, np.ndarray], prefix: str, stream: str) -> Any:
    """
    A nested native action (batched leaves) from a generic stream's ``action$a$b`` arrays, following ``space``.

    :param space: the base env's native action space
    :param leaves: the stream's ``action$...`` arrays
    :param prefix: the key prefix of ``space`` (``"action"`` at the top)
    :param stream: the stream name, for error messages
    :return: the action, with ``space``'s nesting
    :raises DatasetError: when a leaf of ``space`` has no array
    """
    if isinstance(space, spaces.Dict):
        return OrderedDict((k, native_from_leaves(sub, leaves, f"{prefix}${k}", stream)) for k, sub in space.spaces.items())
    if isinstance(space, spaces.Tuple):
        return tuple(native_from_leaves(sub, leaves, f"{prefix}${i}", stream) for i, sub in enumerate(space.spaces))
    if isinstance(space, spaces.OneOf):  # the dense batch form: (indices, every option's values)
        options = tuple(native_from_leaves(sub, leaves, f"{prefix}${i}", stream) for i, sub in enumerate(space.spaces))
        return native_from_leaves(spaces.Discrete(len(space.spaces)), leaves, f"{prefix}$option", stream), options
    key = prefix if prefix != "action" else "action$action"
    if key not in leaves:
        raise DatasetError(f"stream {stream}: rendered.npz has no '{key}' (missing action key)")
    return leaves[key]


def native_leaves(space: spaces.Space, action: Any, prefix: str, out: dict[str, list[Any]]) -> None:
    """
    Inverse of :func:`native_from_leaves` for one action: append every leaf to ``out`` under its ``action$...`` key.

    :param space: the base env's native action space
    :param action: one native action
    :param prefix: the key prefix of ``space`` (``"action"`` at the top)
    :param out: the per-key lists of leaves, extended in place
    """
    if isinstance(space, spaces.Dict):
        for k, sub in space.spaces.items():
            native_leaves(sub, action[k], f"{prefix}${k}", out)
    elif isinstance(space, spaces.Tuple):
        for i, sub in enumerate(space.spaces):
            native_leaves(sub, action[i], f"{prefix}${i}", out)
    elif isinstance(space, spaces.OneOf):  # the option, and every option's leaves (neutral where not taken)
        index, value = action
        out.setdefault(f"{prefix}$option", []).append(np.asarray(index, dtype=np.int64))
        for i, sub in enumerate(space.spaces):
            native_leaves(sub, value if i == int(index) else neutral_action(sub), f"{prefix}${i}", out)
    else:
        key = prefix if prefix != "action" else "action$action"
        out.setdefault(key, []).append(np.asarray(action))


# --- reading ----------------------------------------------------------------------------------------------------------
def _load_npz(path: str, stream: str) -> dict[str, np.ndarray]:
    """``rendered.npz``'s arrays, every member CRC-checked, every float array checked for NaN / infinite values."""
    if not os.path.exists(path):
        raise DatasetError(f"stream {stream}: rendered.npz is missing")
    try:
        data = read_npz(path)
    except DatasetError as exc:
        raise DatasetError(f"stream {stream}: {exc}") from exc
    for key, array in data.items():
        check_finite(array, f"stream {stream}: '{key}'")
    return data


def _rows(arr: np.ndarray, n: int, key: str, stream: str) -> np.ndarray:
    if arr.ndim == 0 or len(arr) != n:
        raise DatasetError(f"stream {stream}: '{key}' has {0 if arr.ndim == 0 else len(arr)} rows, expected {n}")
    return arr


def _scalar_rows(arr: np.ndarray, n: int, key: str, stream: str) -> np.ndarray:
    arr = np.asarray(arr, dtype=np.float64)
    arr = arr.reshape(len(arr), -1)[:, 0] if arr.ndim else arr
    return _rows(arr, n, key, stream)


class _StreamReader:
    """Reads one stream into per-state observations and per-transition actions, rewards."""

    def __init__(self, env: gym.Env | None, env_name: str):
        self.env = None if env is None else unwrap_vec_env(env)
        self.env_name = env_name
        self._encoders: dict[str, ActionEncoder] = {}
        self.base = None if self.env is None else wrapper_chain(self.env)[0]

    def encoder(self, minerl: bool, has_place: bool) -> ActionEncoder:
        key = f"{minerl}-{has_place}"
        if key not in self._encoders:
            default = native_action_space(has_place, 180.0, 180.0) if minerl else None
            self._encoders[key] = ActionEncoder(self.env, default)
        return self._encoders[key]

    def encoding(self) -> HybridBox | None:
        """The ``HybridBox`` every stream's actions were encoded in; ``None`` for another space (e.g.
        ``DiscretizeActions`` indices) or several."""
        found = [encoder.space for encoder in self._encoders.values()]
        if found and isinstance(found[0], HybridBox) and all(space == found[0] for space in found):
            return found[0]
        return None

    def read(self, path: str, version: int | None) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, dict[str, Any]]:
        stream = os.path.basename(path)
        if not os.listdir(path):
            raise DatasetError(f"stream {stream}: the directory is empty")
        meta = read_metadata(path, stream)
        data = _load_npz(os.path.join(path, "rendered.npz"), stream)
        if "reward" not in data:
            raise DatasetError(f"stream {stream}: rendered.npz has no 'reward'")
        rewards = np.asarray(data["reward"], dtype=np.float64).reshape(-1)
        check_step_count(meta, len(rewards), stream)
        n_states = len(rewards) + 1

        obs = self._observations(data, n_states, stream)
        actions = self._actions(data, n_states, stream)
        obs[POV_KEY] = self._pov(path, meta, n_states, stream)
        if self.env is not None:
            obs = self._check_obs(obs, stream)
        return obs, actions, rewards.astype(np.float32), meta

    # observations ---------------------------------------------------------------------------------------------
    def _observations(self, data: Mapping[str, np.ndarray], n: int, stream: str) -> dict[str, np.ndarray]:
        keys = [k for k in data if k.startswith("observation$")]
        minerl = "action$camera" in data
        out: dict[str, np.ndarray] = {}
        if minerl:
            compass_key = next((k for k in ("observation$compass$angle", "observation$compassAngle") if k in data), None)
            if compass_key is not None:
                if "observation$inventory$dirt" not in data:
                    raise DatasetError(f"stream {stream}: rendered.npz has {compass_key} but no 'observation$inventory$dirt'")
                angle = _scalar_rows(data[compass_key], n, compass_key, stream)
                dirt = _scalar_rows(data["observation$inventory$dirt"], n, "observation$inventory$dirt", stream)
                out["vector"] = navigate_vector(angle, dirt)
            return out
        for k in keys:
            out[k[len("observation$") :].replace("$", ".")] = _rows(np.asarray(data[k]), n, k, stream)
        return out

    def _check_obs(self, obs: dict[str, np.ndarray], stream: str) -> dict[str, np.ndarray]:
        space = self.env.observation_space  # type: ignore[union-attr]
        if isinstance(space, spaces.Dict):
            missing = [k for k in space.spaces if k not in obs]
            if missing:
                raise DatasetError(f"stream {stream}: no observation for {missing} of the env's {space}")
            out = {}
            for k, sub in space.spaces.items():
                v = obs[k]
                if sub.shape is not None and tuple(v.shape[1:]) != tuple(sub.shape):
                    raise DatasetError(f"stream {stream}: observation '{k}' has shape {v.shape[1:]}, the env's is {sub.shape}")
                out[k] = v.astype(sub.dtype, copy=False) if sub.dtype is not None else v
            return out
        return obs

    def _pov(self, path: str, meta: Mapping[str, Any], n: int, stream: str) -> np.ndarray:
        video = os.path.join(path, "recording.mp4")
        if not os.path.exists(video):
            raise DatasetError(f"stream {stream}: recording.mp4 is missing")
        skip = leading_frames(meta, n, stream)
        try:
            frames = read_video(video, None if skip is None else skip + n)
        except Exception as exc:  # PyAV raises its own FFmpegError subclasses, OSError, ValueError...
            raise DatasetError(f"stream {stream}: recording.mp4 cannot be decoded ({type(exc).__name__}: {exc})") from exc
        if skip is None:
            skip = max(len(frames) - n, 0)
        if len(frames) < skip + n:
            raise DatasetError(
                f"stream {stream}: recording.mp4 has fewer video frames ({len(frames)}) than needed for {n} states "
                f"(true_video_frame_count {meta.get('true_video_frame_count')})"
            )
        pov = frames[skip : skip + n].copy()
        if n >= 2:
            pov[-1] = pov[-2]  # minerl's reader: the final next-observation repeats the previous frame
        return pov

    # actions ---------------------------------------------------------------------------------------------------
    def _actions(self, data: Mapping[str, np.ndarray], n_states: int, stream: str) -> np.ndarray:
        n = n_states - 1
        leaves = {k: v for k, v in data.items() if k.startswith("action$")}
        if "action$camera" in leaves:
            has_place = "action$place" in leaves
            if self.base is not None and isinstance(self.base, MineRLAdapter):
                has_place = self.base.has_place
            required = [f"action${k}" for k in minerl_action_keys(has_place)]
            missing = [k for k in required if k not in leaves]
            if missing:
                raise DatasetError(f"stream {stream}: rendered.npz has no {missing} (missing action key)")
            raw = {k[len("action$") :]: _rows(np.asarray(leaves[k]), n, k, stream) for k in required}
            try:
                native = (
                    self.base.from_minerl_action(raw)
                    if isinstance(self.base, MineRLAdapter)
                    else minerl_to_native_action(raw, has_place=has_place)
                )
            except ValueError as exc:
                raise DatasetError(f"stream {stream}: {exc}") from exc
            encoder = self.encoder(True, has_place)
        else:
            encoder = self.encoder(False, False)
            native = native_from_leaves(encoder.native_space, leaves, "action", stream)
            for k, v in leaves.items():
                _rows(np.asarray(v), n, k, stream)
        try:
            return encoder(native)
        except ValueError as exc:
            raise DatasetError(f"stream {stream}: actions do not fit the env's action space ({exc})") from exc


def _transitions(
    obs: dict[str, np.ndarray], actions: np.ndarray, rewards: np.ndarray, frame_skip: int, subsample: int, flat_obs: bool
) -> Demonstrations:
    n = len(rewards)
    starts = np.arange(0, n, frame_skip)
    ends = np.minimum(starts + frame_skip, n)
    if frame_skip > 1:
        summed = np.add.reduceat(rewards.astype(np.float64), starts).astype(np.float32)
    else:
        summed = rewards
    keep = np.arange(0, len(starts), subsample)
    s, e = starts[keep], ends[keep]
    dones = e == n
    o = {k: v[s] for k, v in obs.items()}
    no = {k: v[e] for k, v in obs.items()}
    episode_starts = np.zeros(len(s), dtype=bool)
    if len(s):
        episode_starts[0] = True
    if flat_obs:
        return Demonstrations(o[POV_KEY], actions[s], summed[keep], no[POV_KEY], dones, episode_starts)
    return Demonstrations(o, actions[s], summed[keep], no, dones, episode_starts)


def _select_streams(env_dir: str, streams: Sequence[str] | Callable[[str], bool] | None, max_streams: int | None) -> list[str]:
    paths = find_streams(env_dir)
    if not paths:
        raise DatasetError(f"{env_dir} is empty: no stream directories (named like 'v4_<name>')")
    if streams is not None:
        if callable(streams):
            paths = [p for p in paths if streams(os.path.basename(p))]
        else:
            wanted = set(streams)
            unknown = sorted(wanted - {os.path.basename(p) for p in paths})
            if unknown:
                raise DatasetError(f"{env_dir}: no streams named {unknown}")
            paths = [p for p in paths if os.path.basename(p) in wanted]
    return paths if max_streams is None else paths[: int(max_streams)]


def load_demonstrations(
    data_dir: str | os.PathLike,
    env_name: str,
    env: gym.Env | None = None,
    on_error: str = "raise",
    streams: Sequence[str] | Callable[[str], bool] | None = None,
    max_streams: int | None = None,
    only_successful: bool = False,
    frame_skip: int = 1,
    subsample: int = 1,
    progress_bar: bool = False,
) -> Demonstrations:
    """
    Read a MineRL-format dataset into :class:`Demonstrations`.

    :param data_dir: the dataset root (``MINERL_DATA_ROOT``: the folder with ``VERSION`` and ``<env_name>/``)
    :param env_name: the env folder, e.g. ``"MineRLNavigateDense-v0"`` (the ``sb3_branching/`` prefix is dropped)
    :param env: the env the agent acts in: its observation space is checked and actions are encoded through its
        action wrappers (e.g. ``HybridActionWrapper`` -> the flat hybrid vector, ``DiscretizeActions`` -> BDQ
        indices). ``None``: MineRL streams get the :class:`~sb3_branching.envs.minerl.MineRLAdapter` layout through
        ``HybridActionWrapper`` (camera bounds +-180, in its default ``[-1, 1]`` encoding); generic streams need the env.
    :param on_error: ``"raise"`` a :class:`DatasetError` for a bad stream (see the module docstring for what makes
        a stream bad), or ``"skip"`` it with a warning
    :param streams: stream names to load (or a predicate on the name); ``None``: all
    :param max_streams: load at most this many streams (after the selection)
    :param only_successful: keep only streams whose ``metadata.json`` says ``success`` (``true``, or minerl's older
        ``"True"``)
    :param frame_skip: merge every ``k`` consecutive transitions into one: the first state and action, the rewards
        summed, the state ``k`` steps later (to match an env that repeats each action ``k`` times)
    :param subsample: keep every ``k``-th transition (after ``frame_skip``)
    :param progress_bar: show a progress bar over streams
    :return: the transitions of all loaded streams, one episode per stream, with their action encoding (the env's
        ``HybridBox``; ``None`` when the env's action space is another, e.g. ``DiscretizeActions`` indices)
    :raises DatasetError: for a missing dataset, an empty directory, and (``on_error="raise"``) any bad stream;
        also when no stream could be loaded
    """
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
    if frame_skip < 1 or subsample < 1:
        raise ValueError(f"frame_skip and subsample must be >= 1, got {frame_skip} and {subsample}")
    data_dir = os.fspath(data_dir)
    env_name = env_name.split("/")[-1]
    env_dir = os.path.join(data_dir, env_name)
    if not os.path.isdir(env_dir):
        raise DatasetError(f"{env_dir} does not exist (expected <data_dir>/{env_name}/<stream>/)")
    version = read_version(data_dir)
    if version is not None and version not in SUPPORTED_VERSIONS:
        raise DatasetError(f"{data_dir}/VERSION says data version {version}; supported versions are {SUPPORTED_VERSIONS}")
    paths = _select_streams(env_dir, streams, max_streams)

    reader = _StreamReader(env, env_name)
    flat_obs = env is not None and not isinstance(unwrap_vec_env(env).observation_space, spaces.Dict)
    parts: list[Demonstrations] = []
    problems: list[str] = []
    for path in progress(paths, len(paths), f"Loading {env_name}", progress_bar):
        stream = os.path.basename(path)
        try:
            obs, actions, rewards, meta = reader.read(path, version)
        except DatasetError as exc:
            if on_error == "raise":
                raise
            warnings.warn(f"Skipping {exc}", stacklevel=2)
            problems.append(str(exc))
            continue
        if only_successful and not meta["success"]:
            continue
        if len(rewards) == 0:
            warnings.warn(f"Skipping stream {stream}: it has no transitions", stacklevel=2)
            continue
        parts.append(_transitions(obs, actions, rewards, frame_skip, subsample, flat_obs))
    if not parts:
        detail = f" ({len(problems)} skipped: {problems[0]}...)" if problems else ""
        raise DatasetError(f"{env_dir}: no stream could be loaded{detail}")
    demonstrations = Demonstrations.concatenate(parts)
    demonstrations.encoding = reader.encoding()
    return demonstrations
