"""
MineRL environments behind the gymnasium API, with the thesis' observations and hybrid actions (thesis 4.1, 4.2.1).

MineRL (0.2 - 0.4) is built on old ``gym`` (``<0.20``): ``obs = env.reset()``, ``obs, r, done, info =
env.step(a)``, ``env.seed(s)`` before ``reset()``, and Dict spaces with alphabetically sorted keys.
:class:`MineRLAdapter` wraps such an env object (it never imports ``gym`` or ``minerl`` itself: it only reads the
spaces' keys and shapes) and :func:`make_minerl` builds one by id when ``minerl`` is importable. The gymnasium ids
``sb3_branching/MineRLNavigateDense-v0``, ``sb3_branching/MineRLNavigate-v0`` and ``sb3_branching/MineRLTreechop-v0``
call :func:`make_minerl`; ``minerl`` is imported only then.

**Observations** (thesis 4.2.1): ``Dict(pov=Box(0, 255, (64, 64, 3), uint8), vector=Box([-1, 0], [1, 36], (2,),
float32))`` for Navigate / NavigateDense, with ``vector = [compass angle / 180, dirt / 64]`` (:func:`navigate_vector`);
Treechop has no non-pixel observation and gives ``Dict(pov=...)`` (a Dict with ``pov`` only, so that every MineRL
task has the same observation structure: ``obs["pov"]`` works everywhere and the demonstration and frame-stacking
code needs no special case; ``BranchingPolicy`` then uses the CNN trunk alone, 3136 features, as in the thesis).

**Actions**: a ``Dict`` in the thesis order (section 4.1.1, :mod:`sb3_branching.envs.action_layout`)::

    forward, back, left, right, attack, [place,] jump, sneak, sprint : Discrete(2)   (1 = press)
    direction : Box(-camera_limit, camera_limit, (1,), float32)   camera yaw, degrees this step (> 0 turns right)
    sightline : Box(-camera_limit, camera_limit, (1,), float32)   camera pitch, degrees this step (> 0 looks down)

so that :class:`~sb3_branching.HybridActionWrapper` gives 11 branches (9 categorical + 2 Gaussian) for Navigate and
10 for Treechop. ``place`` (Navigate only) is ``0 = "none"``, ``1 = "dirt"``
(:data:`~sb3_branching.envs.minerl.actions.PLACE_VALUES`). MineRL's ``camera`` is ``[pitch, yaw]``: the adapter sends
``[sightline, direction]``. The signs are MineRL's own (the thesis text describes the pitch the other way round; the
sign is a convention the learning does not depend on, and keeping MineRL's makes demonstrations convert without
flips). The conversions are in :mod:`sb3_branching.envs.minerl.actions`.
"""

from __future__ import annotations

import importlib
import logging
import numbers
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_branching.common.vec_env.restart import RestartOnCrash
from sb3_branching.envs.action_layout import BUTTON_KEYS, native_action_space
from sb3_branching.envs.minerl.actions import (
    PLACE_VALUES,
    minerl_action_keys,
    minerl_to_native_action,
    native_to_minerl_action,
)

__all__ = [
    "MINERL_ENV_IDS",
    "MineRLAdapter",
    "MineRLEnvError",
    "MineRLNotInstalledError",
    "make_minerl",
    "navigate_vector",
]

#: The MineRL ids that have a ``sb3_branching/`` gymnasium registration.
MINERL_ENV_IDS = ("MineRLNavigateDense-v0", "MineRLNavigate-v0", "MineRLTreechop-v0")

COMPASS_SCALE = 180.0
DIRT_SCALE = 64.0
MAX_DIRT = 2304
#: Bounds of the Navigate ``vector`` observation ``[compass / 180, dirt / 64]``.
VECTOR_LOW = np.array([-1.0, 0.0], dtype=np.float32)
VECTOR_HIGH = np.array([1.0, MAX_DIRT / DIRT_SCALE], dtype=np.float32)
NAVIGATE_MAX_STEPS = 6000
TREECHOP_MAX_STEPS = 8000
#: Navigate gives +100 on touching the diamond; NavigateDense adds at most a few units of distance reward per tick.
NAVIGATE_SUCCESS_REWARD = 50.0
TREECHOP_SUCCESS_LOGS = 64.0

logger = logging.getLogger(__name__)

INSTALL_HINT = """\
MineRL needs old gym (<0.20), so install it in a separate virtualenv, away from the gymnasium-only one:
    python3 -m venv .venv-minerl
    .venv-minerl/bin/pip install "setuptools==57.5.0" "wheel<0.40" "packaging<22"
    .venv-minerl/bin/pip install --no-build-isolation gym==0.19.0
    .venv-minerl/bin/pip install --no-build-isolation minerl==0.4.4
    .venv-minerl/bin/pip install torch==2.13.0 -e /path/to/sb3-branching
The real game also needs Java 8 (a JDK) for the Minecraft build minerl runs at install time; see
https://minerl.readthedocs.io/en/v0.4.4/tutorials/index.html. Without the game (tests, CI), set READTHEDOCS=1 for the
minerl install and use MineRL's fake env: make_minerl("MineRLNavigateDense-v0", fake=True). `make test-minerl`
builds such a .venv-minerl and runs tests/minerl there."""


class MineRLNotInstalledError(ImportError):
    """The ``minerl`` package is needed (to build a MineRL env by id) but cannot be imported."""


class MineRLEnvError(RuntimeError):
    """MineRL reported a failure in ``info["error"]`` (it lost its connection to Minecraft)."""


# --- the adapter --------------------------------------------------------------------------------------------------
def _subspaces(space: Any) -> Mapping[str, Any]:
    sub = getattr(space, "spaces", None)
    if not isinstance(sub, Mapping):
        raise TypeError(f"Expected a MineRL Dict space (with a .spaces mapping), got {space!r}")
    return sub


def _normalise_version(version: str | float | tuple[int, ...] | None) -> str | None:
    if version is None:
        return None
    if isinstance(version, tuple):
        parts = [str(v) for v in version[:2]]
    else:
        parts = str(version).split(".")[:2]
    try:
        major, minor = int(parts[0]), int(parts[1])
    except (ValueError, IndexError) as exc:
        raise ValueError(f"version must look like '0.3' or '0.4.4', got {version!r}") from exc
    if (major, minor) not in ((0, 2), (0, 3), (0, 4)):
        raise ValueError(f"MineRLAdapter supports MineRL 0.2, 0.3 and 0.4, got version {version!r}")
    return f"{major}.{minor}"


def navigate_vector(angle: Any, dirt: Any) -> np.ndarray:
    """
    The Navigate ``vector`` observation (thesis 4.2.1): ``[compass angle / 180, dirt / 64]``, NaN as 0, clipped to
    the observation space's bounds.

    :param angle: compass angle(s) in degrees (a number or ``(n,)``)
    :param dirt: dirt count(s) in the inventory, same shape
    :return: ``float32`` of shape ``(..., 2)``
    """
    vector = np.stack(
        [np.asarray(angle, dtype=np.float64) / COMPASS_SCALE, np.asarray(dirt, dtype=np.float64) / DIRT_SCALE], -1
    )
    return np.clip(np.nan_to_num(vector), VECTOR_LOW, VECTOR_HIGH).astype(np.float32)


def _first(value: Any, what: str) -> float:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.size != 1:
        raise ValueError(f"MineRL observation {what} should be a scalar, got shape {np.shape(value)}")
    return float(arr[0])


class MineRLAdapter(gym.Env):
    """
    A gymnasium env around an old-gym MineRL Navigate / NavigateDense / Treechop env object (MineRL 0.2 - 0.4).

    Observations and actions are described in the module docstring (:mod:`sb3_branching.envs.minerl`).

    * ``reset(seed=s)`` calls ``env.seed(s)`` and then ``env.reset()`` (MineRL forgets the seed at each reset, so
      ``reset()`` without a seed gives a new random world).
    * ``step`` returns gymnasium's 5-tuple. ``truncated`` is true when the episode ends by the time limit without
      success: at ``max_episode_steps`` (the adapter enforces it too) or when old gym's ``TimeLimit`` says so.
      (MineRL's own server also quits at its time limit and then reports ``done`` with
      ``TimeLimit.truncated = False``, which is why the adapter counts the steps itself.) Any other end
      (the goal, death) is ``terminated``. At the end of an episode ``info["is_success"]`` says whether the goal was
      reached (Navigate: a reward of at least 50, i.e. the +100 diamond bonus; Treechop: 64 logs).
    * MineRL answers a lost connection to Minecraft with ``done`` and a random observation, flagged
      ``info["error"]``: the adapter raises :class:`MineRLEnvError` instead (``raise_on_error``), so that
      :class:`~sb3_branching.RestartOnCrash` can restart the game.

    :param env: the old-gym MineRL env (e.g. ``gym.make("MineRLNavigateDense-v0")`` or
        ``minerl.herobraine.envs.MINERL_NAVIGATE_DENSE_V0.make(fake=True)``)
    :param version: MineRL version (``"0.3"``, ``"0.4.4"``, ...); ``None`` detects it from the observation space
        (``compassAngle``: 0.2/0.3, ``compass.angle``: 0.4). Given explicitly, it must agree with the space.
    :param camera_limit: bound of ``direction`` and ``sightline`` in degrees per step (MineRL's own: 180; e.g. 10 to
        cap the turning speed). Camera actions are clipped to it.
    :param max_episode_steps: time limit; ``None``: the inner env's ``spec.max_episode_steps`` or MineRL's (6000 for
        Navigate, 8000 for Treechop)
    :param render_mode: ``"human"`` (MineRL's own window) or ``"rgb_array"`` (the current ``pov``)
    :param raise_on_error: raise :class:`MineRLEnvError` when MineRL reports ``info["error"]``
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(
        self,
        env: Any,
        version: str | float | tuple[int, ...] | None = None,
        camera_limit: float = 180.0,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        raise_on_error: bool = True,
    ):
        if not (0.0 < float(camera_limit) <= 180.0):
            raise ValueError(f"camera_limit must be in (0, 180] degrees, got {camera_limit}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.env = env
        self.camera_limit = float(camera_limit)
        self.render_mode = render_mode
        self.raise_on_error = raise_on_error
        act = _subspaces(env.action_space)
        obs = _subspaces(env.observation_space)
        self._check_action_space(act)
        self.has_place = "place" in act
        if "pov" not in obs:
            raise ValueError(f"MineRL observation space has no 'pov': {env.observation_space}")
        self._compass_path = self._detect_compass(obs)
        detected = None if self._compass_path is None else ("0.4" if self._compass_path == ("compass", "angle") else "0.3")
        requested = _normalise_version(version)
        if requested is not None and detected is not None and (requested == "0.4") != (detected == "0.4"):
            layout = "0.4" if detected == "0.4" else "0.2/0.3"
            raise ValueError(
                f"version={version!r}, but the observation space has '{'.'.join(self._compass_path or ())}' "
                f"(MineRL {layout}): {env.observation_space}"
            )
        self.version = requested or detected
        self.has_vector = self._compass_path is not None
        if self.has_vector and ("inventory" not in obs or "dirt" not in _subspaces(obs["inventory"])):
            raise ValueError(f"MineRL Navigate observation space needs inventory.dirt: {env.observation_space}")
        self.task = "navigate" if self.has_vector else "treechop"
        if max_episode_steps is None:
            spec_steps = getattr(getattr(env, "spec", None), "max_episode_steps", None)
            default = NAVIGATE_MAX_STEPS if self.task == "navigate" else TREECHOP_MAX_STEPS
            spec_steps = int(spec_steps) if isinstance(spec_steps, numbers.Integral) else 0
            max_episode_steps = spec_steps if spec_steps > 0 else default
        if max_episode_steps <= 0:
            raise ValueError(f"max_episode_steps must be positive, got {max_episode_steps}")
        self.max_episode_steps = int(max_episode_steps)

        pov_shape = tuple(int(s) for s in getattr(obs["pov"], "shape", (64, 64, 3)))
        if len(pov_shape) != 3 or pov_shape[-1] != 3:
            raise ValueError(f"MineRL 'pov' must be (H, W, 3), got shape {pov_shape}")
        self._pov_shape = pov_shape
        obs_spaces: OrderedDict[str, spaces.Space] = OrderedDict(pov=spaces.Box(0, 255, pov_shape, dtype=np.uint8))
        if self.has_vector:
            obs_spaces["vector"] = spaces.Box(VECTOR_LOW, VECTOR_HIGH, dtype=np.float32)
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = native_action_space(self.has_place, self.camera_limit, self.camera_limit)

        self._elapsed = 0
        self._episode_return = 0.0
        self._last_pov: np.ndarray | None = None
        self._closed = False

    # --- space inspection -----------------------------------------------------------------------------------
    @staticmethod
    def _check_action_space(act: Mapping[str, Any]) -> None:
        expected = set(minerl_action_keys(has_place=False))
        missing = sorted(expected - set(act))
        extra = sorted(set(act) - expected - {"place"})
        if missing or extra:
            raise ValueError(
                "MineRLAdapter supports the Navigate / NavigateDense / Treechop action space "
                f"({sorted(expected | {'place'})}); missing {missing}, unsupported {extra}"
            )
        for key in BUTTON_KEYS:
            n = getattr(act[key], "n", None)
            if n is not None and int(n) != 2:
                raise ValueError(f"MineRL action '{key}' should be Discrete(2), got {act[key]!r}")
        shape = getattr(act["camera"], "shape", (2,))
        if tuple(shape) != (2,):
            raise ValueError(f"MineRL action 'camera' should have shape (2,), got {shape}")
        if "place" in act:
            values = getattr(act["place"], "values", None)
            if values is not None and set(np.asarray(values).astype(str).tolist()) != set(PLACE_VALUES):
                raise ValueError(f"MineRL action 'place' should be Enum('dirt', 'none'), got {act['place']!r}")

    @staticmethod
    def _detect_compass(obs: Mapping[str, Any]) -> tuple[str, ...] | None:
        if "compass" in obs:
            if "angle" not in _subspaces(obs["compass"]):
                raise ValueError("MineRL observation 'compass' has no 'angle'")
            return ("compass", "angle")
        if "compassAngle" in obs:
            return ("compassAngle",)
        return None

    # --- conversions ----------------------------------------------------------------------------------------
    def observation(self, obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """
        A MineRL observation to this env's observation (casts 0-d float64/int64 leaves).

        :param obs: the MineRL observation dict
        :return: ``{"pov": uint8 (H, W, 3)[, "vector": float32 [compass / 180, dirt / 64]]}``
        """
        pov = np.asarray(obs["pov"])
        if pov.shape != self._pov_shape:
            raise ValueError(f"MineRL 'pov' has shape {pov.shape}, expected {self._pov_shape}")
        out = {"pov": pov.astype(np.uint8, copy=False)}
        if self.has_vector:
            node: Any = obs
            path = self._compass_path or ()
            for part in path:
                if not isinstance(node, Mapping) or part not in node:
                    raise KeyError(
                        f"MineRL observation has no '{'.'.join(path)}' (MineRL {self.version} layout); keys: {list(obs)}"
                    )
                node = node[part]
            angle = _first(node, "compass angle")
            dirt = _first(obs["inventory"]["dirt"], "inventory.dirt")
            out["vector"] = navigate_vector(angle, dirt)
        return out

    def to_minerl_action(self, action: Mapping[str, Any]) -> OrderedDict[str, Any]:
        """
        This env's native action to the dict MineRL's ``step`` takes (see :func:`native_to_minerl_action`).

        :param action: the native action
        :return: the MineRL action
        """
        if not isinstance(action, Mapping):
            raise TypeError(
                f"MineRLAdapter takes a Dict action with keys {list(self.action_space.spaces)}, got {type(action).__name__} "
                "(wrap the env in HybridActionWrapper to act with flat hybrid vectors)"
            )
        if self.has_place and "place" not in action:
            raise ValueError("MineRL action is missing key 'place'")
        if not self.has_place and "place" in action:
            raise ValueError("This MineRL task has no 'place' action")
        return native_to_minerl_action(action, camera_limit=self.camera_limit)

    def from_minerl_action(self, action: Mapping[str, Any]) -> OrderedDict[str, Any]:
        """
        A MineRL action (e.g. from a dataset) to this env's native action (see :func:`minerl_to_native_action`).

        :param action: the MineRL action
        :return: the native action, camera clipped to ``camera_limit``
        """
        out = minerl_to_native_action(action, has_place=self.has_place)
        for key in ("direction", "sightline"):
            out[key] = np.clip(out[key], -self.camera_limit, self.camera_limit)
        return out

    # --- gymnasium API --------------------------------------------------------------------------------------
    @property
    def minerl_env(self) -> Any:
        """The wrapped old-gym MineRL env."""
        return self.env

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        if seed is not None:
            seed = int(seed)  # MineRL asserts a Python int
        super().reset(seed=seed)
        if seed is not None:
            self.env.seed(seed)
        obs = self.env.reset()
        self._elapsed = 0
        self._episode_return = 0.0
        out = self.observation(obs)
        self._last_pov = out["pov"]
        return out, {}

    def _is_success(self, reward: float) -> bool:
        if self.task == "navigate":
            return reward >= NAVIGATE_SUCCESS_REWARD
        return self._episode_return >= TREECHOP_SUCCESS_LOGS - 1e-6

    def step(self, action: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        obs, reward, done, info = self.env.step(self.to_minerl_action(action))
        info = dict(info) if isinstance(info, Mapping) else {}
        if self.raise_on_error and "error" in info:
            raise MineRLEnvError(
                f"MineRL failed to take a step: {info['error']} (wrap the env in RestartOnCrash to restart it)"
            )
        reward = float(reward)
        self._elapsed += 1
        self._episode_return += reward
        out = self.observation(obs)
        self._last_pov = out["pov"]
        success = self._is_success(reward)
        at_limit = self._elapsed >= self.max_episode_steps
        truncated = (at_limit or (bool(done) and bool(info.get("TimeLimit.truncated", False)))) and not success
        terminated = bool(done) and not truncated
        if terminated or truncated:
            info["is_success"] = success
        return out, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode == "human":
            self.env.render(mode="human")
            return None
        if self.render_mode == "rgb_array":
            return None if self._last_pov is None else self._last_pov.copy()
        return None

    def close(self) -> None:
        """Close the MineRL env (its Minecraft instance). Errors are logged, not raised: a crashed game (or MineRL's
        fake env, whose ``close`` fails) has nothing left to release."""
        if not self._closed:
            self._closed = True
            try:
                self.env.close()
            except Exception as exc:
                logger.warning("MineRLAdapter: closing the MineRL env failed: %r", exc)


# --- construction by id -------------------------------------------------------------------------------------------
def _import_minerl(env_id: str) -> Any:
    try:
        module = importlib.import_module("minerl")
    except ImportError as exc:
        raise MineRLNotInstalledError(
            f"{env_id} needs the `minerl` package (MineRL 0.3 or 0.4), which cannot be imported here ({exc}).\n" + INSTALL_HINT
        ) from exc
    if getattr(module, "__file__", None) is None:  # a namespace package: some directory named "minerl" on sys.path
        locations = list(getattr(module, "__path__", []))
        raise MineRLNotInstalledError(
            f"{env_id} needs the `minerl` package (MineRL 0.3 or 0.4), but `import minerl` found only the directory "
            f"{locations} (not the package).\n" + INSTALL_HINT
        )
    return module


def _make_minerl_env(env_id: str, fake: bool) -> Any:
    _import_minerl(env_id)
    if fake:
        if not env_id.startswith("MineRLNavigate"):
            raise ValueError(f"MineRL's fake envs only have canned data for Navigate tasks, not {env_id}")
        envs = importlib.import_module("minerl.herobraine.envs")
        for name in dir(envs):
            spec = getattr(envs, name)
            if getattr(spec, "name", None) == env_id and callable(getattr(spec, "make", None)):
                return spec.make(fake=True)
        raise ValueError(f"minerl.herobraine.envs has no spec named {env_id}")
    gym_old = importlib.import_module("gym")
    return gym_old.make(env_id)


def make_minerl(
    env_id: str = "MineRLNavigateDense-v0",
    fake: bool = False,
    max_restarts: int = 0,
    step_timeout: float | None = None,
    reset_timeout: float | None = None,
    **kwargs: Any,
) -> gym.Env:
    """
    Build a MineRL env by id (``minerl`` must be importable) behind :class:`MineRLAdapter`.

    :param env_id: ``"MineRLNavigateDense-v0"``, ``"MineRLNavigate-v0"``, ``"MineRLTreechop-v0"`` (also with the
        ``sb3_branching/`` prefix), or another MineRL id with the same spaces (e.g. ``MineRLNavigateExtreme-v0``)
    :param fake: use MineRL's fake env (real spaces, canned observations, no Minecraft; Navigate only)
    :param max_restarts: when positive (or with a timeout), wrap in :class:`~sb3_branching.RestartOnCrash`, which
        re-creates the game after a crash, this many times in a row at most
    :param step_timeout: passed to :class:`~sb3_branching.RestartOnCrash`: seconds after which a hung step counts
        as a crash
    :param reset_timeout: the same for ``reset`` (MineRL resets can take minutes: be generous)
    :param kwargs: passed to :class:`MineRLAdapter` (``version``, ``camera_limit``, ``max_episode_steps``,
        ``render_mode``, ``raise_on_error``)
    :return: the gymnasium env
    :raises MineRLNotInstalledError: when ``minerl`` cannot be imported (the message says how to install it)
    """
    _import_minerl(env_id)
    env_id = env_id.split("/")[-1]

    def factory() -> MineRLAdapter:
        return MineRLAdapter(_make_minerl_env(env_id, fake), **kwargs)

    if max_restarts > 0 or step_timeout is not None or reset_timeout is not None:
        return RestartOnCrash(factory, max_restarts=max_restarts, step_timeout=step_timeout, reset_timeout=reset_timeout)
    return factory()
