"""
Demonstrations: a container of transitions ``(obs, action, reward, next_obs, done)``, the data that BC pretraining
and DQfD sample (no file format in it beyond :meth:`Demonstrations.save` / :meth:`Demonstrations.load`).

Demonstrations come from datasets and recordings: MineRL's dataset format is read and written by
``sb3_branching.envs.minerl.dataset`` (``load_demonstrations``, ``write_minerl_dataset``), episodes of any env are
recorded by ``sb3_branching.envs.minerl.recording.record_demonstrations``.

Bad data never passes silently: a :class:`Demonstrations` refuses NaN / infinite values (:func:`check_finite`),
:meth:`Demonstrations.load` turns every damaged file into a :class:`DatasetError` (:func:`read_npz`), and the
algorithms check that the actions are elements of their action space before training on them
(:func:`check_actions_fit`, shared by ``BDQ`` and behaviour cloning).
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Mapping, Sequence
from typing import Any, Union

import numpy as np
from gymnasium import spaces

from sb3_branching.common.demonstration_encoding import (
    check_encoding,
    convert_actions,
    encoding_arrays,
    encoding_from_arrays,
)
from sb3_branching.common.spaces import HybridBox

__all__ = [
    "DatasetError",
    "Demonstrations",
    "check_actions_fit",
    "check_finite",
    "complete_episodes",
    "discounted_returns",
    "read_npz",
]

Observations = Union[np.ndarray, dict[str, np.ndarray]]

#: the arrays every file written by :meth:`Demonstrations.save` holds (besides the observations)
_SAVED_ARRAYS = ("actions", "rewards", "dones", "episode_starts")
#: how far from an integer a discrete action coordinate may be (float32 indices are exact)
_INTEGRAL_TOL = 1e-6


class DatasetError(ValueError):
    """A demonstration dataset (or one of its streams, or a saved :class:`Demonstrations` file) is missing,
    incomplete or malformed, or holds values that cannot be trained on (NaN, infinite)."""


def check_finite(array: Any, what: str) -> None:
    """
    Refuse NaN and infinite values in a floating-point array (integer, bool and string arrays cannot hold them and
    are not checked).

    :param array: the array, its first axis the row (transition, state or step)
    :param what: what the array is, the start of the message (e.g. ``"stream v4_x: 'action$camera'"``)
    :raises DatasetError: ``"<what> has <k> NaN/infinite value(s) (first at row <i>[, column <j>])"``
    """
    arr = np.asarray(array)
    if arr.dtype.kind not in "fc":
        return
    bad = ~np.isfinite(arr)
    if not bad.any():
        return
    first = np.argwhere(bad)[0] if arr.ndim else np.zeros(1, dtype=np.int64)
    where = f"row {int(first[0])}"
    if arr.ndim == 2:
        where += f", column {int(first[1])}"
    elif arr.ndim > 2:
        where += f", index {tuple(int(i) for i in first[1:])}"
    count = int(bad.sum())
    raise DatasetError(f"{what} has {count} NaN/infinite value{'s' if count > 1 else ''} (first at {where})")


def check_actions_fit(
    demonstrations: Demonstrations,
    space: spaces.Space,
    low: np.ndarray,
    high: np.ndarray,
    n_discrete: int,
    hint: str,
) -> None:
    """
    Check that demonstration actions are elements of a model's action space, in its flat encoding: rows of
    ``len(low)`` coordinates, every value finite and within ``[low, high]``, and the first ``n_discrete``
    coordinates integers (within ``1e-6``). Shared by ``BDQ`` (``MultiDiscrete`` indices) and behaviour cloning
    (``HybridBox`` vectors), so that demonstrations in another encoding (e.g. ``DiscretizeActions`` bin indices
    given to a continuous branch, or raw units given to a normalised one) are refused instead of trained on.

    :param demonstrations: the demonstrations
    :param space: the model's action space (for the message)
    :param low: lowest value of each coordinate
    :param high: highest value of each coordinate
    :param n_discrete: number of leading coordinates that are action indices
    :param hint: how to get actions in the right encoding (ends the message)
    :raises ValueError: naming the transition, the branch and the value
    """
    low, high = np.asarray(low, dtype=np.float64).reshape(-1), np.asarray(high, dtype=np.float64).reshape(-1)
    actions = np.asarray(demonstrations.actions, dtype=np.float64)
    n = len(low)
    if actions.ndim != 2 or actions.shape[1] != n:
        raise ValueError(
            f"Demonstration actions have shape {actions.shape}, the model has {n} action branches ({space}): {hint}"
        )
    discrete = np.arange(n) < n_discrete
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(actions) | (actions < low) | (actions > high)
        bad |= discrete & (np.abs(actions - np.rint(actions)) > _INTEGRAL_TOL)
    if bad.any():
        i, d = np.argwhere(bad)[0]
        kind = "an action index" if discrete[d] else "a value"
        raise ValueError(
            f"Demonstration action {i} has {float(actions[i, d])} in branch {d}, which is not {kind} in "
            f"[{_number(low[d], discrete[d])}, {_number(high[d], discrete[d])}] of {space}: {hint}"
        )


def _number(value: float, integral: bool) -> str:
    return str(int(value)) if integral and float(value).is_integer() and abs(value) < 2**53 else str(float(value))


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """
    Every array of an ``.npz`` file (no pickle), each member read to its end so that its CRC-32 is verified
    (``np.load`` stops reading a member after its last array byte, so a flipped bit in compressed data can go
    unnoticed).

    :param path: the file
    :return: the arrays by name (``"x.npy"`` members as ``"x"``)
    :raises DatasetError: naming the file when it does not exist, is not a zip file, or is truncated or corrupt
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise DatasetError(f"{path} does not exist")
    out: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                key = info.filename[: -len(".npy")] if info.filename.endswith(".npy") else info.filename
                with archive.open(info) as member:
                    out[key] = np.lib.format.read_array(member, allow_pickle=False)
                    if member.read():
                        raise ValueError(f"'{key}' has bytes after its array data")
    # (decoding arbitrary bytes: zipfile, zlib and numpy's header parser raise BadZipFile, zlib.error, EOFError,
    # ValueError, SyntaxError, tokenize.TokenError, NotImplementedError, MemoryError...)
    except Exception as exc:
        raise DatasetError(f"{path} is truncated or corrupt ({type(exc).__name__}: {exc})") from exc
    return out


def _episode_ends(dones: np.ndarray, episode_starts: np.ndarray | None) -> np.ndarray:
    """Whether each transition is the last of its episode: a done, the transition before an episode start, or the
    last transition of the data."""
    dones = np.asarray(dones, dtype=bool).reshape(-1)
    ends = dones.copy()
    if len(ends):
        ends[-1] = True
    if episode_starts is not None:
        starts = np.asarray(episode_starts, dtype=bool).reshape(-1)
        if len(starts) != len(dones):
            raise ValueError(f"dones and episode_starts have different lengths ({len(dones)}, {len(starts)})")
        ends[:-1] |= starts[1:]
    return ends


def discounted_returns(
    rewards: np.ndarray, dones: np.ndarray, gamma: float, episode_starts: np.ndarray | None = None
) -> np.ndarray:
    """
    The discounted Monte-Carlo return of every transition, within its episode:
    ``G_t = r_t + gamma * G_{t+1}``, with ``G_t = r_t`` at the last transition of an episode.

    An episode ends at a done (``dones[t]``), before an episode start (``episode_starts[t + 1]``) or at the end of
    the data. A done counts as a terminal state: the dataset format does not tell a time-limit truncation from a
    termination (``load_demonstrations`` marks the last transition of every stream done). An episode that ends
    without a done (cut at the end of the data, or by the next episode's start) is bootstrapped with 0, so its
    returns are too low near the cut: :func:`complete_episodes` marks them, for a caller to leave out.

    :param rewards: rewards ``(n,)``, in their order of time
    :param dones: whether each transition ends its episode ``(n,)``
    :param gamma: the discount factor, in ``[0, 1]``
    :param episode_starts: whether each transition starts an episode ``(n,)``; ``None``: only the dones delimit
        episodes
    :return: the returns ``(n,)``, float32 (accumulated in float64)
    :raises ValueError: for ``gamma`` outside ``[0, 1]`` or arrays of different lengths
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
    if len(rewards) != np.size(dones):
        raise ValueError(f"rewards and dones have different lengths ({len(rewards)}, {np.size(dones)})")
    ends = _episode_ends(dones, episode_starts)
    returns = np.empty(len(rewards), dtype=np.float64)
    g = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        g = rewards[t] + (0.0 if ends[t] else gamma * g)
        returns[t] = g
    return returns.astype(np.float32)


def complete_episodes(dones: np.ndarray, episode_starts: np.ndarray | None = None) -> np.ndarray:
    """
    Which transitions belong to an episode that ends with a done (episodes delimited as in
    :func:`discounted_returns`): the transitions whose Monte-Carlo return is exact rather than bootstrapped with 0.

    :param dones: whether each transition ends its episode ``(n,)``
    :param episode_starts: whether each transition starts an episode ``(n,)``; ``None``: only the dones delimit
        episodes
    :return: a boolean mask ``(n,)``
    """
    dones = np.asarray(dones, dtype=bool).reshape(-1)
    ends = _episode_ends(dones, episode_starts)
    complete = np.empty(len(dones), dtype=bool)
    closed = False
    for t in range(len(dones) - 1, -1, -1):
        if ends[t]:
            closed = bool(dones[t])
        complete[t] = closed
    return complete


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
    :param encoding: the action encoding, the :class:`~sb3_branching.HybridBox` the actions are elements of (e.g.
        ``env.action_space`` of the ``HybridActionWrapper`` they were recorded through); saved with them and checked
        where they meet a model (:mod:`~sb3_branching.common.demonstration_encoding`). ``None``: unknown (not checked;
        e.g. ``DiscretizeActions`` bin indices)
    :param source: the file they come from (set by :meth:`load`), for messages
    :raises ValueError: for arrays of different lengths or observation structures
    :raises TypeError: for an ``encoding`` that is not a ``HybridBox``
    :raises DatasetError: for a NaN or infinite value in the observations, next observations, actions or rewards,
        naming the array (and the key of a dict observation), the row and the column
    """

    def __init__(
        self,
        observations: Observations,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_observations: Observations,
        dones: np.ndarray,
        episode_starts: np.ndarray | None = None,
        encoding: HybridBox | None = None,
        source: str | None = None,
    ):
        self.encoding = encoding
        self.source = source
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
            isinstance(self.observations, dict) and set(self.observations) != set(self.next_observations)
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
        for attr in ("observations", "next_observations"):
            value = getattr(self, attr)
            for key, array in value.items() if isinstance(value, dict) else [(None, value)]:
                check_finite(array, f"Demonstrations: {attr}" + ("" if key is None else f"[{key!r}]"))
        check_finite(self.actions, "Demonstrations: actions")
        check_finite(self.rewards, "Demonstrations: rewards")

    @property
    def encoding(self) -> HybridBox | None:
        """The :class:`~sb3_branching.HybridBox` the actions are elements of (``None``: unknown)."""
        return self._encoding

    @encoding.setter
    def encoding(self, value: HybridBox | None) -> None:
        if value is not None and not isinstance(value, HybridBox):
            raise TypeError(
                f"Demonstrations: encoding must be the HybridBox the actions are elements of (or None), got {value!r}"
            )
        self._encoding = value

    def check_encoding(self, action_space: spaces.Space) -> None:
        """
        Refuse these demonstrations for a model acting in another encoding (see
        :func:`~sb3_branching.common.demonstration_encoding.check_encoding`; an unknown encoding passes, with a
        warning once per file).

        :param action_space: the model's action space
        :raises ValueError: naming the file and both encodings
        """
        check_encoding(self.encoding, self.source, action_space)

    def to_encoding(self, action_space: HybridBox) -> Demonstrations:
        """
        These demonstrations in the encoding ``action_space``, another encoding of the same native actions (the
        other ``normalize``): continuous coordinates mapped through native units (float64, rounded once to
        float32), discrete ones unchanged.

        :param action_space: the target encoding (a model's ``HybridBox`` action space)
        :return: new demonstrations (observations shared, not copied)
        :raises ValueError: when the encoding is unknown or of other native actions
        """
        if self.encoding is None:
            raise ValueError(f"{self._named()} record no action encoding: there is nothing to convert from")
        if not isinstance(action_space, HybridBox):
            raise ValueError(f"{self._named()} convert only to a HybridBox encoding, got {action_space}")
        return Demonstrations(
            self.observations,
            convert_actions(self.actions, self.encoding, action_space, self.source),
            self.rewards,
            self.next_observations,
            self.dones,
            self.episode_starts,
            encoding=action_space,
            source=self.source,
        )

    def _named(self) -> str:
        return "The demonstrations" if self.source is None else f"The demonstrations from {self.source}"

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
            encoding=self.encoding,
            source=self.source,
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
                isinstance(p.observations, dict) and set(p.observations) != set(first.observations)
            ):
                raise ValueError("Cannot concatenate Demonstrations with different observation structures")
            if p.action_dim != first.action_dim and len(p) and len(first):
                raise ValueError(f"Cannot concatenate Demonstrations with action sizes {first.action_dim} and {p.action_dim}")
            if p.encoding is not None and first.encoding is not None and p.encoding != first.encoding:
                raise ValueError(
                    f"Cannot concatenate Demonstrations in the action encodings {first.encoding} and {p.encoding}"
                )
        # one known encoding is kept only when every part has it (a part of unknown encoding makes the whole unknown)
        encoding = first.encoding if all(p.encoding is not None for p in parts) else None
        sources = list(dict.fromkeys(p.source for p in parts if p.source is not None))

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
            encoding=encoding,
            source=" + ".join(sources) if sources else None,
        )

    def __add__(self, other: Demonstrations) -> Demonstrations:
        return Demonstrations.concatenate([self, other])

    def save(self, path: str | os.PathLike) -> None:
        """
        Save as a compressed ``.npz`` (no pickle): ``observations`` / ``next_observations`` arrays, or
        ``observations/<key>`` entries for dict observations, and the action encoding, when known, as
        ``encoding/<field>`` arrays (:func:`~sb3_branching.common.demonstration_encoding.encoding_arrays`).

        :param path: file path (numpy appends ``.npz`` when missing)
        """
        # (dict[str, Any]: numpy's stubs would match **arrays against savez_compressed's bool option)
        arrays: dict[str, Any] = {
            "actions": self.actions,
            "rewards": self.rewards,
            "dones": self.dones,
            "episode_starts": self.episode_starts,
        }
        for attr in ("observations", "next_observations"):
            value = getattr(self, attr)
            if isinstance(value, dict):
                for k, v in value.items():
                    if "/" in k:
                        raise ValueError(f"Observation key {k!r} contains '/'")
                    arrays[f"{attr}/{k}"] = v
            else:
                arrays[attr] = value
        if self.encoding is not None:
            arrays.update(encoding_arrays(self.encoding))
        np.savez_compressed(path, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Demonstrations:
        """
        Load what :meth:`save` wrote, with its action encoding (``None`` for files saved before encodings were
        recorded: a model then warns once and trusts them) and :attr:`source` set to ``path``.

        :param path: the ``.npz`` file
        :raises DatasetError: naming the file, for every way it can be bad: missing, not an ``.npz``, truncated or
            corrupt (checked against each member's CRC-32), missing an array, arrays of different lengths, NaN /
            infinite values (see the constructor), or an incomplete or invalid encoding
        """
        path = os.fspath(path)
        data = read_npz(path)
        obs: dict[str, Observations] = {}
        missing = [k for k in _SAVED_ARRAYS if k not in data]
        for attr in ("observations", "next_observations"):
            if attr in data:
                obs[attr] = data[attr]
            else:
                obs[attr] = {k.split("/", 1)[1]: v for k, v in data.items() if k.startswith(attr + "/")}
                if not obs[attr]:
                    missing.append(attr)
        if missing:
            raise DatasetError(
                f"{path} has no {', '.join(repr(k) for k in missing)} array (not written by Demonstrations.save, or damaged)"
            )
        try:
            return cls(
                obs["observations"],
                data["actions"],
                data["rewards"],
                obs["next_observations"],
                data["dones"],
                data["episode_starts"],
                encoding=encoding_from_arrays(data, path),
                source=path,
            )
        except ValueError as exc:  # DatasetError included
            raise DatasetError(f"{path}: {exc}") from exc
