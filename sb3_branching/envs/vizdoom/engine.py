"""
The ViZDoom engine behind the hybrid-action tasks: :class:`DoomHybridEnv` builds a headless ``DoomGame`` from API
calls (no ``.cfg`` files, only the ``.wad`` maps shipped with vizdoom), maps the native action layout
(:mod:`~sb3_branching.envs.action_layout`, MineRL's buttons and camera) to Doom's buttons and renders ``pov`` images.

vizdoom is imported lazily (when a game is made), so importing this module works without it.
"""

from __future__ import annotations

import os
import tempfile
from collections import OrderedDict
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_branching.envs.action_layout import BUTTON_KEYS, CAMERA_KEYS, native_action_space
from sb3_branching.envs.vizdoom.watchdog import EngineWatchdog, find_engine, release_engine

__all__ = ["DOOM_BUTTONS", "DoomHybridEnv", "noop_action"]

#: The ViZDoom button each native button key (:data:`~sb3_branching.envs.action_layout.BUTTON_KEYS`) presses.
DOOM_BUTTONS = {
    "forward": "MOVE_FORWARD",
    "back": "MOVE_BACKWARD",
    "left": "MOVE_LEFT",
    "right": "MOVE_RIGHT",
    "attack": "ATTACK",
    "jump": "JUMP",
    "sneak": "CROUCH",
    "sprint": "SPEED",
}
# ViZDoom's TURN_LEFT_RIGHT_DELTA turns right (clockwise) for positive values, as MineRL's camera yaw does;
# LOOK_UP_DOWN_DELTA looks *up* for positive values, MineRL's camera pitch looks down: hence the sign.
_DELTA_BUTTONS = (("direction", "TURN_LEFT_RIGHT_DELTA", 1.0), ("sightline", "LOOK_UP_DOWN_DELTA", -1.0))

_INSTALL_HINT = "ViZDoom tasks need the vizdoom package: pip install vizdoom (or pip install -e '.[vizdoom]')"


def _import_vizdoom() -> Any:
    try:
        import vizdoom
    except ImportError as exc:
        raise ImportError(_INSTALL_HINT) from exc
    return vizdoom


def _area_matrix(src: int, dst: int) -> np.ndarray:
    """``(dst, src)`` matrix averaging source pixels over each destination pixel's footprint (area resampling)."""
    scale = src / dst
    edges = np.arange(dst + 1) * scale
    lo, hi = edges[:-1, None], edges[1:, None]
    j = np.arange(src)[None, :]
    overlap = np.clip(np.minimum(hi, j + 1) - np.maximum(lo, j), 0.0, None)
    return (overlap / scale).astype(np.float32)


def noop_action() -> OrderedDict[str, Any]:
    """The native action that presses nothing and does not turn."""
    action: OrderedDict[str, Any] = OrderedDict((key, 0) for key in BUTTON_KEYS)
    for key in CAMERA_KEYS:
        action[key] = np.zeros(1, dtype=np.float32)
    return action


class DoomHybridEnv(gym.Env):
    """
    Base class of the ViZDoom hybrid-action tasks: builds a headless ``DoomGame`` from API calls, exposes MineRL's
    action structure and renders ``pov`` images.

    **Actions** (a ``spaces.Dict`` in this order, keys shared with the MineRL adapter): ``forward``, ``back``,
    ``left``, ``right`` (strafe), ``attack``, ``jump``, ``sneak`` (crouch), ``sprint`` (run): ``Discrete(2)``,
    mapped to MOVE_FORWARD, MOVE_BACKWARD, MOVE_LEFT, MOVE_RIGHT, ATTACK, JUMP, CROUCH, SPEED; ``direction``
    (yaw, positive turns right) and ``sightline`` (pitch, positive looks down), ``Box(-limit, limit, (1,))`` in
    degrees per agent step (MineRL's camera conventions), mapped to TURN_LEFT_RIGHT_DELTA and LOOK_UP_DOWN_DELTA
    spread evenly over the ``frame_skip`` tics of a step. Doom clamps the pitch to about [-32, 56] degrees.

    The game is started on the first ``reset`` and released by ``close``. ``reset(seed=s)`` makes the following
    episodes deterministic (each episode's game seed is drawn from the env's ``np_random``).

    **Processes and clean-up.** A game is a separate engine process (:attr:`engine_pid`, a child of the process that
    called ``reset``) with three ``/dev/shm/ViZDoom*<id>`` segments and a temporary folder
    (``sb3_branching_doom_*``). The engine never outlives the env's process: a watchdog process
    (:mod:`~sb3_branching.envs.vizdoom.watchdog`, asleep until then, nothing on the ``step`` path) SIGKILLs it and
    removes its segments and folder within milliseconds of that process' death, whether it exits, raises, or is
    killed (SIGTERM, SIGKILL). ``close`` releases all of it synchronously, also when the engine has already died
    (a ``step`` then raised vizdoom's error) or ``DoomGame.init`` failed; it never raises for a dead engine and can
    be called again.

    :param wad: file name of a map in vizdoom's ``scenarios`` folder, or a path to a ``.wad``
    :param doom_map: map lump to play
    :param frame_skip: game tics per agent step (the action is repeated)
    :param resolution: game render resolution: a ``vizdoom.ScreenResolution`` name like ``"RES_160X120"`` or a
        ``(width, height)`` pair naming one
    :param image_size: side of the square ``pov`` observation (area-resampled from the render)
    :param turn_limit: bound of ``direction`` in degrees per step
    :param look_limit: bound of ``sightline`` in degrees per step
    :param episode_timeout: time limit in game tics (35 per second); the episode is truncated at the first step
        that reaches it. With ``frame_skip=4`` the default 2100 tics are 525 agent steps (as vizdoom's own cfgs)
    :param doom_skill: Doom skill level 1-5
    :param render_mode: ``"rgb_array"`` (the full-resolution frame) or ``None``
    :param game_args: extra engine arguments (``DoomGame.add_game_args``)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 35}

    def __init__(
        self,
        wad: str,
        doom_map: str = "map01",
        frame_skip: int = 4,
        resolution: str | tuple[int, int] = "RES_160X120",
        image_size: int = 64,
        turn_limit: float = 10.0,
        look_limit: float = 10.0,
        episode_timeout: int = 2100,
        doom_skill: int = 3,
        render_mode: str | None = None,
        game_args: str = "",
    ):
        _import_vizdoom()  # fail early, with the install hint, when vizdoom is missing
        if frame_skip < 1:
            raise ValueError(f"frame_skip must be >= 1, got {frame_skip}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if isinstance(resolution, str):
            self.resolution_name = resolution.upper()
        else:
            self.resolution_name = f"RES_{int(resolution[0])}X{int(resolution[1])}"
        width, height = (int(v) for v in self.resolution_name[4:].split("X"))
        self.wad = wad
        self.doom_map = doom_map
        self.frame_skip = int(frame_skip)
        self.image_size = int(image_size)
        self.turn_limit = float(turn_limit)
        self.look_limit = float(look_limit)
        self.episode_timeout = int(episode_timeout)
        self.doom_skill = int(doom_skill)
        self.render_mode = render_mode
        self.game_args = game_args
        self.metadata = {**self.metadata, "render_fps": 35.0 / self.frame_skip}
        self._resize_rows = _area_matrix(height, self.image_size)
        self._resize_cols = np.ascontiguousarray(_area_matrix(width, self.image_size).T)
        self.action_space = native_action_space(False, self.turn_limit, self.look_limit)
        self.pov_space = spaces.Box(0, 255, (self.image_size, self.image_size, 3), dtype=np.uint8)
        self.game: Any = None
        self._vzd: Any = None
        self._tmpdir: str | None = None
        self._watchdog: EngineWatchdog | None = None
        self._engine: tuple[int, str | None] | None = None
        self._frame: np.ndarray | None = None
        self._variables: dict[str, float] = {}
        self._elapsed_steps = 0

    # --- game set-up --------------------------------------------------------------------------------------------
    def _game_variables(self) -> list[str]:
        """Names of the ``vizdoom.GameVariable`` values every state reports (read with :meth:`variable`)."""
        return ["POSITION_X", "POSITION_Y", "POSITION_Z", "ANGLE", "PITCH", "HEALTH"]

    def _configure(self, game: Any, vzd: Any) -> None:
        """Task-specific ``DoomGame`` settings, called before ``init``."""

    def _wad_path(self, vzd: Any) -> str:
        if os.path.isfile(self.wad):
            return self.wad
        path = os.path.join(vzd.scenarios_path, self.wad)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"No map {self.wad!r}: not a file, nor in vizdoom's scenarios folder {vzd.scenarios_path}")
        return path

    def _make_game(self) -> Any:
        vzd = _import_vizdoom()
        try:
            resolution = getattr(vzd.ScreenResolution, self.resolution_name)
        except AttributeError:
            names = sorted(n for n in dir(vzd.ScreenResolution) if n.startswith("RES_"))
            raise ValueError(f"Unknown resolution {self.resolution_name!r}; vizdoom offers {names}") from None
        wad_path = self._wad_path(vzd)
        self._vzd = vzd
        game = vzd.DoomGame()
        self._tmpdir = tempfile.mkdtemp(prefix="sb3_branching_doom_")
        self._watchdog = EngineWatchdog(self._tmpdir)  # before init: an owner killed during init is covered too
        try:
            self._configure_game(game, vzd, resolution, wad_path, os.path.join(self._tmpdir, "_vizdoom.ini"))
            # The engine creates ./_vizdoom/ (in the working directory) at start unless it is there, and dies when
            # another process created it in between (two runs started together: "Failed to create ./_vizdoom/
            # directory: File exists"). Creating it first, race-free, takes that step away.
            os.makedirs("_vizdoom", exist_ok=True)
            game.init()
        except BaseException:
            try:
                game.close()
            finally:
                self._release_game()
            raise
        self._engine = find_engine(self._tmpdir)
        if self._engine is not None:
            self._watchdog.arm(*self._engine)
        return game

    def _configure_game(self, game: Any, vzd: Any, resolution: Any, wad_path: str, config_path: str) -> None:
        """All ``DoomGame`` settings (the env's, then the task's :meth:`_configure`), before ``init``."""
        game.set_doom_config_path(config_path)
        game.set_doom_scenario_path(wad_path)
        game.set_doom_map(self.doom_map)
        game.set_doom_skill(self.doom_skill)
        game.set_mode(vzd.Mode.PLAYER)
        game.set_window_visible(False)
        game.set_sound_enabled(False)
        game.set_screen_resolution(resolution)
        game.set_screen_format(vzd.ScreenFormat.RGB24)
        game.set_render_hud(False)
        game.set_render_crosshair(False)
        game.set_render_weapon(True)
        game.set_render_decals(False)
        game.set_render_particles(False)
        game.set_render_messages(False)
        game.set_render_corpses(True)
        game.set_render_screen_flashes(True)
        game.set_episode_start_time(10)
        game.set_episode_timeout(0)  # the env truncates episodes itself, so that timeouts and successes differ
        game.set_living_reward(0.0)
        game.set_death_penalty(0.0)
        buttons = [getattr(vzd.Button, DOOM_BUTTONS[key]) for key in BUTTON_KEYS]
        buttons += [getattr(vzd.Button, name) for _, name, _ in _DELTA_BUTTONS]
        game.set_available_buttons(buttons)
        game.set_available_game_variables([getattr(vzd.GameVariable, name) for name in self._game_variables()])
        if self.game_args:
            game.add_game_args(self.game_args)
        self._configure(game, vzd)

    def _release_game(self) -> None:
        """
        Release what the game left (:func:`~sb3_branching.envs.vizdoom.watchdog.release_engine`), stop the watchdog.
        A copy of the env in a process forked from its owner releases nothing (the game is the owner's).
        """
        owner = self._watchdog is None or self._watchdog.owner_pid == os.getpid()
        if self._tmpdir is not None and owner:
            engine_pid, instance_id = self._engine if self._engine is not None else (None, None)
            release_engine(self._tmpdir, engine_pid, instance_id)
        if self._watchdog is not None:
            self._watchdog.close()
        self._tmpdir, self._watchdog, self._engine = None, None, None

    # --- helpers ------------------------------------------------------------------------------------------------
    def variable(self, name: str) -> float:
        """Last reported value of a game variable (one of :meth:`_game_variables`)."""
        return self._variables[name]

    def _read_state(self) -> Any:
        """Read the current state (frame, variables); returns it, or ``None`` once the episode has finished."""
        state = self.game.get_state()
        if state is None:
            return None
        self._frame = state.screen_buffer
        self._variables = dict(zip(self._game_variables(), (float(v) for v in state.game_variables), strict=True))
        return state

    def _pov(self) -> np.ndarray:
        assert self._frame is not None
        height, width, _ = self._frame.shape
        rows = self._resize_rows @ self._frame.reshape(height, width * 3).astype(np.float32)  # (size, W * 3)
        img = rows.reshape(-1, width, 3).transpose(0, 2, 1) @ self._resize_cols  # (size, 3, size)
        return np.clip(img.transpose(0, 2, 1) + 0.5, 0, 255).astype(np.uint8)

    def _buttons(self, action: Any) -> list[float]:
        values = [float(int(np.asarray(action[key]).reshape(-1)[0]) != 0) for key in BUTTON_KEYS]
        for (key, _, sign), limit in zip(_DELTA_BUTTONS, (self.turn_limit, self.look_limit), strict=True):
            degrees = float(np.clip(np.asarray(action[key], dtype=np.float64).reshape(-1)[0], -limit, limit))
            values.append(sign * degrees / self.frame_skip)
        return values

    @property
    def player_position(self) -> np.ndarray:
        """Player ``(x, y, z)`` in map units (after the last step)."""
        return np.array([self._variables["POSITION_X"], self._variables["POSITION_Y"], self._variables["POSITION_Z"]])

    @property
    def player_angle(self) -> float:
        """Player yaw in degrees, Doom convention (0 = east, counter-clockwise)."""
        return self._variables["ANGLE"]

    @property
    def player_pitch(self) -> float:
        """Player pitch in degrees (positive = looking down)."""
        return self._variables["PITCH"]

    @property
    def engine_pid(self) -> int | None:
        """Pid of the running engine process (``None`` before the first ``reset`` and after ``close``)."""
        return None if self._engine is None else self._engine[0]

    @property
    def elapsed_steps(self) -> int:
        """Agent steps taken in the current episode."""
        return self._elapsed_steps

    # --- gymnasium API ------------------------------------------------------------------------------------------
    def _new_episode(self, seed: int | None, options: dict[str, Any] | None) -> None:
        super().reset(seed=seed)
        if self.game is None:
            self.game = self._make_game()
        self.game.set_seed(int(self.np_random.integers(0, 2**31 - 1)))
        self.game.new_episode()
        self._elapsed_steps = 0
        if self._read_state() is None:
            raise RuntimeError(f"ViZDoom episode on {self.wad} finished immediately after new_episode()")

    def _advance(self, action: Any) -> tuple[float, bool, bool]:
        """Apply ``action`` for ``frame_skip`` tics; returns (game reward, episode finished, time limit reached)."""
        if self.game is None:
            raise RuntimeError("Call reset() before step()")
        reward = float(self.game.make_action(self._buttons(action), self.frame_skip))
        self._elapsed_steps += 1
        finished = bool(self.game.is_episode_finished())
        if not finished:
            self._read_state()
        timeout = self.episode_timeout > 0 and self._elapsed_steps * self.frame_skip >= self.episode_timeout
        return reward, finished, timeout

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array" and self._frame is not None:
            return self._frame.copy()
        return None

    def close(self) -> None:
        """Close the game and release its engine, segments, folder and watchdog (see the class docstring)."""
        game, self.game = self.game, None
        try:
            if game is not None:
                game.close()  # returns at once when the engine has died
        finally:
            self._release_game()
