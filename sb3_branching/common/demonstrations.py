"""
Demonstrations: a container of transitions, the MineRL dataset reader and writer, and recording from any env.

The on-disk format is MineRL's (data versions 3 and 4, see ``MINERL.md``)::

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
* **Generic streams** (written by :func:`record_demonstrations` on any env, e.g. the scripted ViZDoom expert):
  ``observation$<key>`` holds every observation key but ``pov`` and ``action$<key>`` every leaf of the base
  env's native action (nested keys joined with ``$``). Reading them needs the ``env``.

Actions are then encoded through the env's action wrappers, innermost first (:class:`HybridActionWrapper` and
:class:`DiscretizeActions` by their ``encode``, others such as :class:`ReduceActionDims` by ``reverse_action``), so
that they are in the flat encoding the agent acts in. The frame alignment is minerl's own: with ``N`` states
(``len(reward) + 1``) the first ``true_video_frame_count - N`` video frames are skipped, the remaining ``N`` are the
``pov`` of states ``0..N-1``, the last ``pov`` is replaced by the one before it, and transition ``i`` is
``(obs[i], act[i], reward[i], obs[i + 1], done = i == N - 2)``.
"""

from __future__ import annotations

import json
import os
import re
import warnings
import zipfile
import zlib
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Union

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_branching.common.wrappers import ActionCodec
from sb3_branching.envs.minerl import (
    COMPASS_SCALE,
    DIRT_SCALE,
    MAX_DIRT,
    MineRLAdapter,
    minerl_to_native_action,
)

__all__ = [
    "DatasetError",
    "Demonstrations",
    "load_demonstrations",
    "record_demonstrations",
    "write_minerl_dataset",
]

Observations = Union[np.ndarray, dict[str, np.ndarray]]

#: minerl's stream directory pattern
STREAM_PATTERN = re.compile(r"v([0-9]+?)_")
SUPPORTED_VERSIONS = (3, 4)
MINERL_ACTION_KEYS = ("forward", "back", "left", "right", "jump", "sneak", "sprint", "attack", "camera")
POV_KEY = "pov"


class DatasetError(ValueError):
    """A demonstration dataset (or one of its streams) is missing, incomplete or malformed."""


# --- the container --------------------------------------------------------------------------------------------------
def _index_obs(obs: Observations, index: Any) -> Observations:
    if isinstance(obs, dict):
        return {k: v[index] for k, v in obs.items()}
    return obs[index]


def _obs_len(obs: Observations) -> int:
    if isinstance(obs, dict):
        lengths = {len(v) for v in obs.values()}
        if len(lengths) != 1:
            raise ValueError(f"Observation arrays have different lengths: { {k: len(v) for k, v in obs.items()} }")
        return lengths.pop()
    return len(obs)


class Demonstrations:
    """
    Demonstration transitions ``(obs, action, reward, next_obs, done)``: the data BC pretraining and DQfD sample.

    :param observations: observations, an array ``(n, ...)`` or a dict of such arrays (Dict observation spaces)
    :param actions: actions in the env's flat encoding, ``(n, action_dim)`` (stored as float32)
    :param rewards: rewards ``(n,)``
    :param next_observations: next observations, same structure as ``observations``
    :param dones: whether the transition ends its episode, ``(n,)``
    :param episode_starts: whether the transition starts an episode, ``(n,)``; ``None``: the first transition and
        every one after a done
    """

    def __init__(
        self,
        observations: Observations,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_observations: Observations,
        dones: np.ndarray,
        episode_starts: np.ndarray | None = None,
    ):
        self.observations = (
            {k: np.asarray(v) for k, v in observations.items()}
            if isinstance(observations, Mapping)
            else np.asarray(observations)
        )
        self.next_observations = (
            {k: np.asarray(v) for k, v in next_observations.items()}
            if isinstance(next_observations, Mapping)
            else np.asarray(next_observations)
        )
        actions = np.asarray(actions, dtype=np.float32)
        n = len(actions)
        self.actions = actions.reshape(n, -1) if n else actions.reshape(0, actions.shape[-1] if actions.ndim > 1 else 0)
        self.rewards = np.asarray(rewards, dtype=np.float32).reshape(-1)
        self.dones = np.asarray(dones, dtype=bool).reshape(-1)
        if episode_starts is None:
            episode_starts = np.ones(len(self.dones), dtype=bool)
            episode_starts[1:] = self.dones[:-1]
        self.episode_starts = np.asarray(episode_starts, dtype=bool).reshape(-1)
        if isinstance(self.observations, dict) != isinstance(self.next_observations, dict) or (
            isinstance(self.observations, dict) and set(self.observations) != set(self.next_observations)  # type: ignore[arg-type]
        ):
            raise ValueError("observations and next_observations must have the same structure")
        lengths = {
            "observations": _obs_len(self.observations),
            "actions": n,
            "rewards": len(self.rewards),
            "next_observations": _obs_len(self.next_observations),
            "dones": len(self.dones),
            "episode_starts": len(self.episode_starts),
        }
        if len(set(lengths.values())) != 1:
            raise ValueError(f"Demonstration arrays must have the same length, got {lengths}")

    def __len__(self) -> int:
        return len(self.actions)

    def __repr__(self) -> str:
        if isinstance(self.observations, dict):
            obs = "{" + ", ".join(f"{k}: {v.shape[1:]} {v.dtype}" for k, v in self.observations.items()) + "}"
        else:
            obs = f"{self.observations.shape[1:]} {self.observations.dtype}"
        return (
            f"Demonstrations({len(self)} transitions, {self.n_episodes} episodes, observations {obs}, "
            f"action_dim {self.action_dim})"
        )

    @property
    def action_dim(self) -> int:
        """Size of the flat action vector."""
        return int(self.actions.shape[1]) if self.actions.ndim == 2 else 0

    @property
    def n_episodes(self) -> int:
        """Number of episodes (episode starts)."""
        return int(self.episode_starts.sum())

    def __getitem__(self, index: int | slice | np.ndarray | Sequence[int]) -> Demonstrations:
        """A subset (an int gives one transition, still as a :class:`Demonstrations` of length 1)."""
        if isinstance(index, (int, np.integer)):
            i = int(index) + (len(self) if index < 0 else 0)
            if not 0 <= i < len(self):
                raise IndexError(f"index {index} out of range for {len(self)} transitions")
            index = slice(i, i + 1)
        return Demonstrations(
            _index_obs(self.observations, index),
            self.actions[index],
            self.rewards[index],
            _index_obs(self.next_observations, index),
            self.dones[index],
            self.episode_starts[index],
        )

    def sample(self, batch_size: int, rng: np.random.Generator | int | None = None) -> Demonstrations:
        """
        Transitions drawn uniformly with replacement.

        :param batch_size: number of transitions
        :param rng: a numpy ``Generator`` or a seed
        """
        if len(self) == 0:
            raise ValueError("Cannot sample from empty Demonstrations")
        rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        return self[rng.integers(0, len(self), size=int(batch_size))]

    @classmethod
    def concatenate(cls, demonstrations: Sequence[Demonstrations]) -> Demonstrations:
        """
        One :class:`Demonstrations` from several (same observation structure and action size).

        :param demonstrations: the parts, in order
        """
        parts = list(demonstrations)
        if not parts:
            raise ValueError("concatenate needs at least one Demonstrations")
        first = parts[0]
        for p in parts[1:]:
            if isinstance(p.observations, dict) != isinstance(first.observations, dict) or (
                isinstance(p.observations, dict) and set(p.observations) != set(first.observations)  # type: ignore[arg-type]
            ):
                raise ValueError("Cannot concatenate Demonstrations with different observation structures")
            if p.action_dim != first.action_dim and len(p) and len(first):
                raise ValueError(f"Cannot concatenate Demonstrations with action sizes {first.action_dim} and {p.action_dim}")

        def cat_obs(attr: str) -> Observations:
            values = [getattr(p, attr) for p in parts]
            if isinstance(values[0], dict):
                return {k: np.concatenate([v[k] for v in values]) for k in values[0]}
            return np.concatenate(values)

        return cls(
            cat_obs("observations"),
            np.concatenate([p.actions for p in parts]),
            np.concatenate([p.rewards for p in parts]),
            cat_obs("next_observations"),
            np.concatenate([p.dones for p in parts]),
            np.concatenate([p.episode_starts for p in parts]),
        )

    def __add__(self, other: Demonstrations) -> Demonstrations:
        return Demonstrations.concatenate([self, other])

    def save(self, path: str | os.PathLike) -> None:
        """
        Save as a compressed ``.npz`` (no pickle): ``observations`` / ``next_observations`` arrays, or
        ``observations/<key>`` entries for dict observations.

        :param path: file path (numpy appends ``.npz`` when missing)
        """
        arrays: dict[str, np.ndarray] = {}
        for attr in ("observations", "next_observations"):
            value = getattr(self, attr)
            if isinstance(value, dict):
                for k, v in value.items():
                    if "/" in k:
                        raise ValueError(f"Observation key {k!r} contains '/'")
                    arrays[f"{attr}/{k}"] = v
            else:
                arrays[attr] = value
        np.savez_compressed(
            path,
            actions=self.actions,
            rewards=self.rewards,
            dones=self.dones,
            episode_starts=self.episode_starts,
            **arrays,
        )

    @classmethod
    def load(cls, path: str | os.PathLike) -> Demonstrations:
        """
        Load what :meth:`save` wrote.

        :param path: the ``.npz`` file
        """
        with np.load(path, allow_pickle=False) as data:
            keys = list(data.keys())
            obs: dict[str, Observations] = {}
            for attr in ("observations", "next_observations"):
                if attr in keys:
                    obs[attr] = data[attr]
                else:
                    obs[attr] = {k.split("/", 1)[1]: data[k] for k in keys if k.startswith(attr + "/")}
            return cls(
                obs["observations"],
                data["actions"],
                data["rewards"],
                obs["next_observations"],
                data["dones"],
                data["episode_starts"],
            )


# --- video ----------------------------------------------------------------------------------------------------------
def _import_av() -> Any:
    try:
        import av
    except ImportError as exc:  # pragma: no cover - av is a dependency of the minerl-data extra
        raise ImportError(
            "Reading and writing MineRL datasets needs PyAV: pip install 'sb3-branching[minerl-data]' (or pip install av)"
        ) from exc
    return av


def _read_video(path: str, max_frames: int | None = None) -> np.ndarray:
    """Decode up to ``max_frames`` RGB frames, ``(T, H, W, 3)`` uint8."""
    av = _import_av()
    frames = []
    with av.open(path) as container:
        if not container.streams.video:
            raise ValueError("no video stream")
        for frame in container.decode(video=0):
            frames.append(frame.to_ndarray(format="rgb24"))
            if max_frames is not None and len(frames) >= max_frames:
                break
    if not frames:
        return np.zeros((0, 0, 0, 3), dtype=np.uint8)
    return np.stack(frames)


def _write_video(path: str, frames: np.ndarray, fps: int, crf: int, pix_fmt: str) -> None:
    av = _import_av()
    frames = np.asarray(frames, dtype=np.uint8)
    _, height, width, _ = frames.shape
    with av.open(path, "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height = width, height
        stream.pix_fmt = pix_fmt
        stream.options = {"crf": str(crf)}
        for image in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


# --- action encoding through the env's wrappers ---------------------------------------------------------------------
def _unvec(env: Any) -> gym.Env:
    envs = getattr(env, "envs", None)  # DummyVecEnv
    if envs is not None:
        env = envs[0]
    if not isinstance(env, gym.Env):
        raise TypeError(f"Expected a gymnasium env (or a DummyVecEnv), got {type(env).__name__}")
    return env


def _wrapper_chain(env: gym.Env) -> tuple[gym.Env, list[gym.Wrapper]]:
    """The base env (the innermost ``gym.Env`` that is not a ``gym.Wrapper``) and the wrappers, outermost first."""
    chain = []
    while isinstance(env, gym.Wrapper):
        chain.append(env)
        env = env.env
    return env, chain


def _action_wrappers(chain: list[gym.Wrapper]) -> list[gym.Wrapper]:
    return [w for w in chain if isinstance(w, gym.ActionWrapper) or hasattr(w, "encode") or hasattr(w, "reverse_action")]


class _ActionEncoder:
    """Base-env native actions (batched leaves) to the action of the outermost env (the agent's encoding)."""

    def __init__(self, env: gym.Env | None, default_space: spaces.Space | None = None):
        if env is None:
            if default_space is None:
                raise DatasetError(
                    "These demonstrations are not in MineRL's layout (no 'action$camera'): pass the env they were "
                    "recorded on (env=...), whose action space tells how to read the actions"
                )
            self.base = None
            self.native_space = default_space
            codec = ActionCodec(default_space)
            self.wrappers: list[Any] = [codec]
            self.space = codec.space
            return
        env = _unvec(env)
        self.base, chain = _wrapper_chain(env)
        self.native_space = self.base.action_space
        self.wrappers = list(reversed(_action_wrappers(chain)))  # innermost first
        for w in self.wrappers:
            if not (hasattr(w, "encode") or hasattr(w, "reverse_action")):
                raise TypeError(
                    f"Cannot encode demonstration actions through {type(w).__name__}: it has neither encode() nor "
                    "reverse_action()"
                )
        self.space = env.action_space

    def __call__(self, native: Any) -> np.ndarray:
        action = native
        for w in self.wrappers:
            action = w.encode(action) if hasattr(w, "encode") else w.reverse_action(action)  # type: ignore[attr-defined]
        flat = np.asarray(action, dtype=np.float32)
        if isinstance(self.space, spaces.Box):
            flat = np.clip(flat, self.space.low.reshape(-1), self.space.high.reshape(-1))
        return flat.reshape(len(flat), -1)


def _native_from_leaves(space: spaces.Space, leaves: Mapping[str, np.ndarray], prefix: str, stream: str) -> Any:
    """Nested native action (batched leaves) from ``action$a$b`` arrays, following ``space``."""
    if isinstance(space, spaces.Dict):
        return OrderedDict((k, _native_from_leaves(sub, leaves, f"{prefix}${k}", stream)) for k, sub in space.spaces.items())
    if isinstance(space, spaces.Tuple):
        return tuple(_native_from_leaves(sub, leaves, f"{prefix}${i}", stream) for i, sub in enumerate(space.spaces))
    key = prefix if prefix != "action" else "action$action"
    if key not in leaves:
        raise DatasetError(f"stream {stream}: rendered.npz has no '{key}' (missing action key)")
    return leaves[key]


def _native_leaves(space: spaces.Space, action: Any, prefix: str, out: dict[str, list[Any]]) -> None:
    """Inverse of :func:`_native_from_leaves` for one action: append every leaf under its ``action$...`` key."""
    if isinstance(space, spaces.Dict):
        for k, sub in space.spaces.items():
            _native_leaves(sub, action[k], f"{prefix}${k}", out)
    elif isinstance(space, spaces.Tuple):
        for i, sub in enumerate(space.spaces):
            _native_leaves(sub, action[i], f"{prefix}${i}", out)
    else:
        key = prefix if prefix != "action" else "action$action"
        out.setdefault(key, []).append(np.asarray(action))


def _minerl_default_action_space(has_place: bool) -> spaces.Dict:
    from sb3_branching.envs.minerl import ACTION_KEYS

    out: OrderedDict[str, spaces.Space] = OrderedDict()
    for key in ACTION_KEYS:
        if key in ("direction", "sightline"):
            out[key] = spaces.Box(-180.0, 180.0, (1,), dtype=np.float32)
        elif key != "place" or has_place:
            out[key] = spaces.Discrete(2)
    return spaces.Dict(out)


# --- reading ----------------------------------------------------------------------------------------------------------
def _find_streams(env_dir: str) -> list[str]:
    """Stream directories (names matching minerl's ``v<version>_`` pattern) under ``env_dir``, sorted."""
    found = []
    for root, dirs, _ in os.walk(env_dir):
        found += [os.path.join(root, d) for d in dirs if STREAM_PATTERN.search(d)]
        dirs[:] = sorted(d for d in dirs if not STREAM_PATTERN.search(d))
    return sorted(found)


def _read_version(data_dir: str) -> int | None:
    path = os.path.join(data_dir, "VERSION")
    if not os.path.exists(path):
        return None
    text = open(path).read().strip()
    try:
        return int(text)
    except ValueError as exc:
        raise DatasetError(f"{path}: expected a data version number, got {text!r}") from exc


def _load_npz(path: str, stream: str) -> dict[str, np.ndarray]:
    if not os.path.exists(path):
        raise DatasetError(f"stream {stream}: rendered.npz is missing")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.keys()}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError) as exc:
        raise DatasetError(f"stream {stream}: rendered.npz is truncated or corrupt ({type(exc).__name__}: {exc})") from exc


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
        self.env = None if env is None else _unvec(env)
        self.env_name = env_name
        self._encoders: dict[str, _ActionEncoder] = {}
        self.base = None if self.env is None else _wrapper_chain(self.env)[0]

    def encoder(self, minerl: bool, has_place: bool) -> _ActionEncoder:
        key = f"{minerl}-{has_place}"
        if key not in self._encoders:
            default = _minerl_default_action_space(has_place) if minerl else None
            self._encoders[key] = _ActionEncoder(self.env, default)
        return self._encoders[key]

    def read(self, path: str, version: int | None) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, dict[str, Any]]:
        stream = os.path.basename(path)
        if not os.listdir(path):
            raise DatasetError(f"stream {stream}: the directory is empty")
        meta_path = os.path.join(path, "metadata.json")
        if not os.path.exists(meta_path):
            raise DatasetError(f"stream {stream}: metadata.json is missing")
        try:
            with open(meta_path) as f:
                meta = json.load(f)
        except (OSError, ValueError) as exc:
            raise DatasetError(f"stream {stream}: metadata.json is not valid JSON ({exc})") from exc
        data = _load_npz(os.path.join(path, "rendered.npz"), stream)
        if "reward" not in data:
            raise DatasetError(f"stream {stream}: rendered.npz has no 'reward'")
        rewards = np.asarray(data["reward"], dtype=np.float64).reshape(-1)
        n_states = len(rewards) + 1
        bad = np.flatnonzero(~np.isfinite(rewards))
        if bad.size:
            raise DatasetError(f"stream {stream}: {bad.size} NaN/infinite rewards (first at row {int(bad[0])})")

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
                vector = np.stack([angle / COMPASS_SCALE, dirt / DIRT_SCALE], axis=1).astype(np.float32)
                out["vector"] = np.clip(np.nan_to_num(vector), [-1.0, 0.0], [1.0, MAX_DIRT / DIRT_SCALE]).astype(np.float32)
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
                if getattr(sub, "shape", None) is not None and tuple(v.shape[1:]) != tuple(sub.shape):
                    raise DatasetError(f"stream {stream}: observation '{k}' has shape {v.shape[1:]}, the env's is {sub.shape}")
                out[k] = v.astype(sub.dtype, copy=False) if sub.dtype is not None else v
            return out
        return obs

    def _pov(self, path: str, meta: Mapping[str, Any], n: int, stream: str) -> np.ndarray:
        video = os.path.join(path, "recording.mp4")
        if not os.path.exists(video):
            raise DatasetError(f"stream {stream}: recording.mp4 is missing")
        true_count = meta.get("true_video_frame_count")
        skip = max(int(true_count) - n, 0) if true_count is not None else None
        try:
            frames = _read_video(video, None if skip is None else skip + n)
        except Exception as exc:  # PyAV raises its own FFmpegError subclasses, OSError, ValueError...
            raise DatasetError(f"stream {stream}: recording.mp4 cannot be decoded ({type(exc).__name__}: {exc})") from exc
        if skip is None:
            skip = max(len(frames) - n, 0)
        if len(frames) < skip + n:
            raise DatasetError(
                f"stream {stream}: recording.mp4 has fewer video frames ({len(frames)}) than needed for {n} states "
                f"(true_video_frame_count {true_count})"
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
            required = [f"action${k}" for k in (*MINERL_ACTION_KEYS, *(("place",) if has_place else ()))]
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
            native = _native_from_leaves(encoder.native_space, leaves, "action", stream)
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


def _progress(iterable: Iterable[Any], total: int, desc: str, enabled: bool) -> Iterable[Any]:
    if not enabled:
        return iterable
    try:
        from tqdm.rich import tqdm
    except ImportError:  # pragma: no cover
        return iterable
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return tqdm(iterable, total=total, desc=desc)


def _select_streams(env_dir: str, streams: Sequence[str] | Callable[[str], bool] | None, max_streams: int | None) -> list[str]:
    paths = _find_streams(env_dir)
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
        ``HybridActionWrapper`` (camera bounds +-180); generic streams need the env.
    :param on_error: ``"raise"`` a :class:`DatasetError` for a bad stream, or ``"skip"`` it with a warning
    :param streams: stream names to load (or a predicate on the name); ``None``: all
    :param max_streams: load at most this many streams (after the selection)
    :param only_successful: keep only streams whose ``metadata.json`` says ``success``
    :param frame_skip: merge every ``k`` consecutive transitions into one: the first state and action, the rewards
        summed, the state ``k`` steps later (to match an env that repeats each action ``k`` times)
    :param subsample: keep every ``k``-th transition (after ``frame_skip``)
    :param progress_bar: show a progress bar over streams
    :return: the transitions of all loaded streams, one episode per stream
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
    version = _read_version(data_dir)
    if version is not None and version not in SUPPORTED_VERSIONS:
        raise DatasetError(f"{data_dir}/VERSION says data version {version}; supported versions are {SUPPORTED_VERSIONS}")
    paths = _select_streams(env_dir, streams, max_streams)

    reader = _StreamReader(env, env_name)
    flat_obs = env is not None and not isinstance(_unvec(env).observation_space, spaces.Dict)
    parts: list[Demonstrations] = []
    problems: list[str] = []
    for path in _progress(paths, len(paths), f"Loading {env_name}", progress_bar):
        stream = os.path.basename(path)
        try:
            obs, actions, rewards, meta = reader.read(path, version)
        except DatasetError as exc:
            if on_error == "raise":
                raise
            warnings.warn(f"Skipping {exc}", stacklevel=2)
            problems.append(str(exc))
            continue
        if only_successful and not bool(meta.get("success", False)):
            continue
        if len(rewards) == 0:
            warnings.warn(f"Skipping stream {stream}: it has no transitions", stacklevel=2)
            continue
        parts.append(_transitions(obs, actions, rewards, frame_skip, subsample, flat_obs))
    if not parts:
        detail = f" ({len(problems)} skipped: {problems[0]}...)" if problems else ""
        raise DatasetError(f"{env_dir}: no stream could be loaded{detail}")
    return Demonstrations.concatenate(parts)


# --- writing ----------------------------------------------------------------------------------------------------------
def _flatten_keys(tree: Mapping[str, Any], prefix: str, out: dict[str, np.ndarray]) -> None:
    for k, v in tree.items():
        key = f"{prefix}${k}"
        if isinstance(v, Mapping):
            _flatten_keys(v, key, out)
        else:
            out[key] = np.asarray(v)


def write_minerl_dataset(
    out_dir: str | os.PathLike,
    env_name: str,
    episodes: Iterable[Mapping[str, Any]],
    version: int = 4,
    fps: int = 20,
    crf: int = 18,
    pix_fmt: str = "yuv420p",
    progress_bar: bool = False,
) -> list[str]:
    """
    Write episodes in the MineRL dataset format (``VERSION``, and per stream ``recording.mp4``, ``rendered.npz``,
    ``metadata.json``), readable by :func:`load_demonstrations` and, with MineRL's keys, by minerl's own reader.

    Each episode is a mapping with

    * ``"pov"``: ``(N, H, W, 3)`` uint8, the frames of the ``N`` states (the last one is the final observation);
    * ``"observations"``: (optional) a nested mapping of ``(N, ...)`` arrays, written as ``observation$a$b``
      (MineRL: ``{"compass": {"angle": ...}, "inventory": {"dirt": ...}}``);
    * ``"actions"``: a nested mapping of ``(N - 1, ...)`` arrays, written as ``action$a$b`` (strings allowed, e.g.
      MineRL's ``place``);
    * ``"rewards"``: ``(N - 1,)``;
    * optional ``"success"`` (default ``False``), ``"stream_name"``, ``"leading_frames"`` (frames written before
      the first state, as real MineRL recordings have; ``true_video_frame_count`` counts them).

    :param out_dir: the dataset root (a ``VERSION`` file is written or checked)
    :param env_name: the env folder name
    :param episodes: the episodes
    :param version: the data version (3 or 4)
    :param fps: video frame rate
    :param crf: libx264 quality (0 = lossless in YUV, 18 = visually lossless, 23 = ffmpeg's default)
    :param pix_fmt: ``"yuv420p"`` (every decoder) or ``"yuv444p"`` (no chroma subsampling)
    :param progress_bar: show a progress bar
    :return: the stream directories written
    """
    if version not in SUPPORTED_VERSIONS:
        raise ValueError(f"version must be one of {SUPPORTED_VERSIONS}, got {version}")
    out_dir = os.fspath(out_dir)
    env_name = env_name.split("/")[-1]
    os.makedirs(os.path.join(out_dir, env_name), exist_ok=True)
    existing = _read_version(out_dir)
    if existing is not None and existing != version:
        raise DatasetError(f"{out_dir}/VERSION says data version {existing}, cannot add version {version} streams")
    with open(os.path.join(out_dir, "VERSION"), "w") as f:
        f.write(f"{version}\n")
    written = []
    episodes = list(episodes)
    index = len(_find_streams(os.path.join(out_dir, env_name)))
    slug = re.sub(r"[^a-z0-9]+", "", env_name.lower())
    for episode in _progress(episodes, len(episodes), f"Writing {env_name}", progress_bar):
        pov = np.asarray(episode["pov"])
        if pov.ndim != 4 or pov.shape[-1] != 3 or pov.dtype != np.uint8:
            raise ValueError(f"episode 'pov' must be uint8 (N, H, W, 3), got {pov.dtype} {pov.shape}")
        n = len(pov)
        rewards = np.asarray(episode["rewards"], dtype=np.float32).reshape(-1)
        if len(rewards) != n - 1:
            raise ValueError(f"an episode with {n} states needs {n - 1} rewards, got {len(rewards)}")
        arrays: dict[str, np.ndarray] = {"reward": rewards}
        _flatten_keys(episode.get("observations", {}), "observation", arrays)
        _flatten_keys(episode["actions"], "action", arrays)
        for k, v in arrays.items():
            want = n if k.startswith("observation$") else n - 1
            if len(v) != want:
                raise ValueError(f"'{k}' has {len(v)} rows, expected {want}")
        name = episode.get("stream_name")
        while name is None or os.path.exists(os.path.join(out_dir, env_name, name)):
            name = f"v{version}_sb3_branching_{slug}-{index:05d}_0-{n - 1}"
            index += 1
        if not STREAM_PATTERN.search(name):
            raise ValueError(f"stream_name {name!r} must contain minerl's 'v<version>_' pattern")
        path = os.path.join(out_dir, env_name, name)
        os.makedirs(path)
        leading = int(episode.get("leading_frames", 0))
        frames = np.concatenate([np.repeat(pov[:1], leading, axis=0), pov]) if leading else pov
        _write_video(os.path.join(path, "recording.mp4"), frames, fps, crf, pix_fmt)
        np.savez_compressed(os.path.join(path, "rendered.npz"), **arrays)
        meta = {
            "success": bool(episode.get("success", False)),
            "duration_ms": round(1000 * (n - 1) / fps),
            "duration_steps": n - 1,
            "total_reward": float(rewards.sum()),
            "stream_name": name,
            "true_video_frame_count": len(frames),
        }
        with open(os.path.join(path, "metadata.json"), "w") as f:
            json.dump(meta, f)
        written.append(path)
    return written


# --- recording ----------------------------------------------------------------------------------------------------------
def _to_base_action(chain: list[gym.Wrapper], action: Any) -> Any:
    for w in chain:  # outermost first
        action = w.action(action)  # type: ignore[attr-defined]
    return action


def _from_base_action(chain: list[gym.Wrapper], action: Any) -> Any:
    for w in reversed(chain):
        action = w.encode(action) if hasattr(w, "encode") else w.reverse_action(action)  # type: ignore[attr-defined]
    return action


def record_demonstrations(
    env: gym.Env,
    policy: Any,
    n_episodes: int,
    out_dir: str | os.PathLike,
    env_name: str,
    seed: int | None = None,
    deterministic: bool = True,
    only_successful: bool = False,
    max_attempts: int | None = None,
    progress_bar: bool = False,
    **writer_kwargs: Any,
) -> list[str]:
    """
    Roll out ``policy`` on ``env`` and write the episodes with :func:`write_minerl_dataset` (generic keys: the
    ``pov`` to the video, the other observation keys to ``observation$<key>``, the base env's native action to
    ``action$<key>``), so that :func:`load_demonstrations` reads them like human MineRL data.

    :param env: the env (possibly wrapped, e.g. in ``HybridActionWrapper``); its observations must be a Dict with a
        ``"pov"`` image (or an image Box)
    :param policy: an SB3 model or policy (``predict(obs, deterministic)`` gives the outer env's action), or a
        callable ``policy(env)`` returning a native action of the base env (the scripted-expert convention, e.g.
        :class:`~sb3_branching.envs.vizdoom.DoomNavigateExpert`) or of the outer env
    :param n_episodes: episodes to write
    :param out_dir: the dataset root
    :param env_name: the env folder name (e.g. ``"DoomNavigateDense-v0"``)
    :param seed: seed of the first ``reset``
    :param deterministic: passed to ``predict``
    :param only_successful: keep only episodes that end with ``info["is_success"]``
    :param max_attempts: with ``only_successful``, give up after this many episodes (default ``10 * n_episodes``)
    :param progress_bar: show a progress bar over episodes
    :param writer_kwargs: passed to :func:`write_minerl_dataset` (``crf``, ``fps``, ``version``, ...)
    :return: the stream directories written
    """
    env = _unvec(env)
    base, chain = _wrapper_chain(env)
    action_chain = _action_wrappers(chain)
    episodes: list[dict[str, Any]] = []
    attempts = 0
    max_attempts = max_attempts if max_attempts is not None else 10 * n_episodes
    bar = _bar(n_episodes, f"Recording {env_name}", progress_bar)
    obs, _ = env.reset(seed=seed)
    while len(episodes) < n_episodes:
        if attempts >= max_attempts:
            raise RuntimeError(f"Recorded only {len(episodes)} successful episodes in {attempts} attempts")
        if attempts > 0:
            obs, _ = env.reset()
        attempts += 1
        episode = _record_episode(env, base.action_space, action_chain, policy, obs, deterministic)
        if only_successful and not episode["success"]:
            continue
        episodes.append(episode)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return write_minerl_dataset(out_dir, env_name, episodes, progress_bar=False, **writer_kwargs)


def _bar(total: int, desc: str, enabled: bool) -> Any:
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc=desc)


def _record_episode(
    env: gym.Env, native_space: spaces.Space, action_chain: list[gym.Wrapper], policy: Any, obs: Any, deterministic: bool
) -> dict[str, Any]:
    """One episode from the current state of ``env``, in :func:`write_minerl_dataset`'s episode format."""
    observations = [obs]
    actions: dict[str, list[Any]] = {}
    rewards = []
    while True:
        if hasattr(policy, "predict"):
            outer, _ = policy.predict(obs, deterministic=deterministic)
            native = _to_base_action(action_chain, outer)
        else:
            action = policy(env)
            if isinstance(action, Mapping) and not isinstance(env.action_space, spaces.Dict):
                native, outer = action, _from_base_action(action_chain, action)
            else:
                outer, native = action, _to_base_action(action_chain, action)
        _native_leaves(native_space, native, "action", actions)
        obs, reward, terminated, truncated, info = env.step(outer)
        observations.append(obs)
        rewards.append(float(reward))
        if terminated or truncated:
            break
    if isinstance(observations[0], Mapping):
        if POV_KEY not in observations[0]:
            raise ValueError(f"record_demonstrations needs a '{POV_KEY}' observation, got keys {list(observations[0])}")
        pov = np.stack([o[POV_KEY] for o in observations])
        others = {k: np.stack([np.asarray(o[k]) for o in observations]) for k in observations[0] if k != POV_KEY}
    else:
        pov, others = np.stack(observations), {}
    if pov.ndim == 4 and pov.shape[1] == 3 and pov.shape[-1] != 3:
        pov = pov.transpose(0, 2, 3, 1)
    nested: dict[str, Any] = {}
    for key, values in actions.items():  # "action$a$b" -> {"a": {"b": ...}}
        node = nested
        parts = key.split("$")[1:]
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = np.stack(values)
    return {
        "pov": pov.astype(np.uint8),
        "observations": others,
        "actions": nested,
        "rewards": np.asarray(rewards, dtype=np.float32),
        "success": bool(info.get("is_success", False)),
    }
