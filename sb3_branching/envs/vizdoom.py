"""
ViZDoom tasks with MineRL's hybrid action structure: real 3D first-person environments that run headless on any
machine (``pip install vizdoom``, or the ``.[vizdoom]`` extra), so that everything built for MineRL can be trained
and measured without Minecraft.

* :class:`DoomNavigateEnv` (``sb3_branching/DoomNavigateDense-v0``, ``sb3_branching/DoomNavigate-v0``): the
  MineRL Navigate analog on vizdoom's ``my_way_home.wad`` maze.
* :class:`DoomAttackEnv` (``sb3_branching/DoomAttack-v0``): the Treechop analog (reward for attacking) on
  ``defend_the_center.wad``.
* :class:`DoomNavigateExpert`, :class:`DoomAttackExpert`: scripted experts for the two tasks (for demonstrations).

Every task builds its scenario with ``DoomGame`` API calls (no ``.cfg`` files): only the ``.wad`` maps shipped with
vizdoom are used. vizdoom is imported lazily, so importing this module works without it.
"""

from __future__ import annotations

import heapq
import math
import os
import shutil
import tempfile
from collections import OrderedDict
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "ACTION_KEYS",
    "DoomAttackEnv",
    "DoomAttackExpert",
    "DoomHybridEnv",
    "DoomNavigateEnv",
    "DoomNavigateExpert",
    "NavigationGrid",
    "noop_action",
]

#: Native action keys, in order. Shared with the MineRL adapter (which adds ``place`` after ``attack``).
ACTION_KEYS = ("forward", "back", "left", "right", "attack", "jump", "sneak", "sprint", "direction", "sightline")
_BINARY_BUTTONS = (
    ("forward", "MOVE_FORWARD"),
    ("back", "MOVE_BACKWARD"),
    ("left", "MOVE_LEFT"),
    ("right", "MOVE_RIGHT"),
    ("attack", "ATTACK"),
    ("jump", "JUMP"),
    ("sneak", "CROUCH"),
    ("sprint", "SPEED"),
)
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


def _wrap_degrees(angle: float | np.ndarray) -> Any:
    """Angle(s) in degrees wrapped to [-180, 180)."""
    return (np.asarray(angle) + 180.0) % 360.0 - 180.0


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
    action: OrderedDict[str, Any] = OrderedDict((key, 0) for key, _ in _BINARY_BUTTONS)
    action["direction"] = np.zeros(1, dtype=np.float32)
    action["sightline"] = np.zeros(1, dtype=np.float32)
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
        action_spaces: OrderedDict[str, spaces.Space] = OrderedDict((key, spaces.Discrete(2)) for key, _ in _BINARY_BUTTONS)
        action_spaces["direction"] = spaces.Box(-self.turn_limit, self.turn_limit, (1,), dtype=np.float32)
        action_spaces["sightline"] = spaces.Box(-self.look_limit, self.look_limit, (1,), dtype=np.float32)
        self.action_space = spaces.Dict(action_spaces)
        self.pov_space = spaces.Box(0, 255, (self.image_size, self.image_size, 3), dtype=np.uint8)
        self.game: Any = None
        self._vzd: Any = None
        self._tmpdir: str | None = None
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
        self._vzd = vzd
        game = vzd.DoomGame()
        self._tmpdir = tempfile.mkdtemp(prefix="sb3_branching_doom_")
        game.set_doom_config_path(os.path.join(self._tmpdir, "_vizdoom.ini"))
        game.set_doom_scenario_path(self._wad_path(vzd))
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
        buttons = [getattr(vzd.Button, name) for _, name in _BINARY_BUTTONS]
        buttons += [getattr(vzd.Button, name) for _, name, _ in _DELTA_BUTTONS]
        game.set_available_buttons(buttons)
        game.set_available_game_variables([getattr(vzd.GameVariable, name) for name in self._game_variables()])
        if self.game_args:
            game.add_game_args(self.game_args)
        self._configure(game, vzd)
        game.init()
        return game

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
        values = [float(int(np.asarray(action[key]).reshape(-1)[0]) != 0) for key, _ in _BINARY_BUTTONS]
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
        if self.game is not None:
            self.game.close()
            self.game = None
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None


# --- navigation ---------------------------------------------------------------------------------------------------
def _segment_distances(px: np.ndarray, py: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance from every point to the nearest of ``segments`` (rows ``x1, y1, x2, y2``)."""
    best = np.full(px.shape, np.inf)
    for x1, y1, x2, y2 in segments:
        dx, dy = x2 - x1, y2 - y1
        length2 = dx * dx + dy * dy
        t = np.zeros_like(px) if length2 == 0 else np.clip(((px - x1) * dx + (py - y1) * dy) / length2, 0.0, 1.0)
        best = np.minimum(best, np.hypot(px - (x1 + t * dx), py - (y1 + t * dy)))
    return best


def _inside_polygon(px: np.ndarray, py: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Even-odd rule over a sector's edges (rows ``x1, y1, x2, y2``, any order)."""
    inside = np.zeros(px.shape, dtype=bool)
    for x1, y1, x2, y2 in edges:
        if y1 == y2:
            continue
        crosses = (y1 > py) != (y2 > py)
        x_at = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (px < x_at)
    return inside


class NavigationGrid:
    """
    A walkable-cell grid of a Doom map with distance-to-goal fields, computed from the sectors and lines ViZDoom
    reports (``set_sectors_info_enabled``).

    Cells are ``cell`` map units wide. A cell is walkable when its centre lies inside a sector and at least
    ``clearance`` units from every blocking line. Two distance fields are computed by Dijkstra over 8-connected
    walkable cells from the goal: :attr:`distance` (path length, for rewards and measurements) and
    :attr:`cost` (path length weighted up near walls, so that following it keeps to the middle of corridors).

    :param sectors: ``state.sectors`` of a ViZDoom state
    :param goal: goal ``(x, y)``
    :param cell: cell size in map units
    :param clearance: smallest distance from a blocking line for a walkable cell (player radius is 16)
    :param comfort: distance from walls below which :attr:`cost` grows
    """

    _NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))

    def __init__(
        self,
        sectors: Sequence[Any],
        goal: Sequence[float],
        cell: float = 8.0,
        clearance: float = 17.0,
        comfort: float = 40.0,
    ):
        lines = [(ln.x1, ln.y1, ln.x2, ln.y2, bool(ln.is_blocking)) for sector in sectors for ln in sector.lines]
        if not lines:
            raise ValueError("The map reports no sector lines (was set_sectors_info_enabled(True) called?)")
        all_lines = np.array(lines, dtype=np.float64)
        blocking = all_lines[all_lines[:, 4] > 0, :4]
        self.cell = float(cell)
        self.x0 = float(min(all_lines[:, 0].min(), all_lines[:, 2].min())) - cell
        self.y0 = float(min(all_lines[:, 1].min(), all_lines[:, 3].min())) - cell
        x1 = float(max(all_lines[:, 0].max(), all_lines[:, 2].max())) + cell
        y1 = float(max(all_lines[:, 1].max(), all_lines[:, 3].max())) + cell
        self.nx = math.ceil((x1 - self.x0) / cell)
        self.ny = math.ceil((y1 - self.y0) / cell)
        cx, cy = self.cell_centers()
        inside = np.zeros(cx.shape, dtype=bool)
        for sector in sectors:
            edges = np.array([(ln.x1, ln.y1, ln.x2, ln.y2) for ln in sector.lines], dtype=np.float64)
            if len(edges):
                inside |= _inside_polygon(cx, cy, edges)
        self.wall_distance = _segment_distances(cx, cy, blocking) if len(blocking) else np.full(cx.shape, np.inf)
        self.walkable = inside & (self.wall_distance >= clearance)
        self.goal = np.asarray(goal[:2], dtype=np.float64)
        goal_cell = self.nearest_walkable(self.goal)
        if goal_cell is None:
            raise ValueError(f"The goal {tuple(self.goal)} is not near any walkable cell")
        penalty = 1.0 + 3.0 * np.clip((comfort - self.wall_distance) / comfort, 0.0, 1.0)
        self.distance = self._dijkstra(goal_cell, np.ones(cx.shape))
        self.cost = self._dijkstra(goal_cell, penalty)
        # Direction of descent of the cost field: for each cell, the neighbour with the lowest cost.
        self.next_cell = self._descent(self.cost)

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)`` of every cell centre, arrays of shape ``(nx, ny)``."""
        xs = self.x0 + (np.arange(self.nx) + 0.5) * self.cell
        ys = self.y0 + (np.arange(self.ny) + 0.5) * self.cell
        return np.meshgrid(xs, ys, indexing="ij")

    def cell_of(self, point: Sequence[float]) -> tuple[int, int]:
        """Grid index of the cell holding ``point`` (clipped to the grid)."""
        i = int(np.clip((point[0] - self.x0) // self.cell, 0, self.nx - 1))
        j = int(np.clip((point[1] - self.y0) // self.cell, 0, self.ny - 1))
        return i, j

    def center(self, cell: tuple[int, int]) -> np.ndarray:
        return np.array([self.x0 + (cell[0] + 0.5) * self.cell, self.y0 + (cell[1] + 0.5) * self.cell])

    def nearest_walkable(self, point: Sequence[float], max_radius: int = 8) -> tuple[int, int] | None:
        """The walkable cell nearest to ``point`` within ``max_radius`` cells, or ``None``."""
        i, j = self.cell_of(point)
        if self.walkable[i, j]:
            return i, j
        lo_i, hi_i = max(i - max_radius, 0), min(i + max_radius + 1, self.nx)
        lo_j, hi_j = max(j - max_radius, 0), min(j + max_radius + 1, self.ny)
        window = self.walkable[lo_i:hi_i, lo_j:hi_j]
        if not window.any():
            return None
        ii, jj = np.nonzero(window)
        ii, jj = ii + lo_i, jj + lo_j
        centers = np.stack([self.x0 + (ii + 0.5) * self.cell, self.y0 + (jj + 0.5) * self.cell], axis=1)
        k = int(np.argmin(np.hypot(centers[:, 0] - point[0], centers[:, 1] - point[1])))
        return int(ii[k]), int(jj[k])

    def _dijkstra(self, source: tuple[int, int], weight: np.ndarray) -> np.ndarray:
        dist = np.full((self.nx, self.ny), np.inf)
        dist[source] = 0.0
        walkable = self.walkable
        heap = [(0.0, source[0], source[1])]
        steps = [(di, dj, math.hypot(di, dj) * self.cell) for di, dj in self._NEIGHBOURS]
        while heap:
            d, i, j = heapq.heappop(heap)
            if d > dist[i, j]:
                continue
            for di, dj, length in steps:
                a, b = i + di, j + dj
                if not (0 <= a < self.nx and 0 <= b < self.ny) or not walkable[a, b]:
                    continue
                if di and dj and not (walkable[a, j] and walkable[i, b]):
                    continue  # no corner cutting
                nd = d + length * 0.5 * (weight[i, j] + weight[a, b])
                if nd < dist[a, b]:
                    dist[a, b] = nd
                    heapq.heappush(heap, (nd, a, b))
        return dist

    def _descent(self, field: np.ndarray) -> np.ndarray:
        padded = np.pad(field, 1, constant_values=np.inf)
        candidates = np.stack([padded[1 + di : 1 + di + self.nx, 1 + dj : 1 + dj + self.ny] for di, dj in self._NEIGHBOURS])
        best = np.argmin(candidates, axis=0)
        offsets = np.array(self._NEIGHBOURS)
        nxt = np.stack(np.meshgrid(np.arange(self.nx), np.arange(self.ny), indexing="ij"), axis=-1) + offsets[best]
        stay = ~(np.take_along_axis(candidates, best[None], 0)[0] < field)
        nxt[stay] = np.stack(np.meshgrid(np.arange(self.nx), np.arange(self.ny), indexing="ij"), axis=-1)[stay]
        return nxt

    def path_distance(self, point: Sequence[float]) -> float:
        """
        Walking distance from ``point`` to the goal: the nearest walkable cell's :attr:`distance` plus the straight
        distance to that cell's centre (``inf`` when no walkable cell is near).
        """
        cell = self.nearest_walkable(point)
        if cell is None or not np.isfinite(self.distance[cell]):
            return math.inf
        return float(self.distance[cell] + np.hypot(*(self.center(cell) - np.asarray(point[:2]))))

    def path(self, point: Sequence[float], max_cells: int = 64) -> np.ndarray:
        """Cell centres of the descent of :attr:`cost` from ``point`` toward the goal, shape ``(n, 2)``."""
        cell = self.nearest_walkable(point)
        if cell is None:
            return np.zeros((0, 2))
        out = [cell]
        for _ in range(max_cells - 1):
            nxt = tuple(int(v) for v in self.next_cell[cell])
            if nxt == cell:
                break
            cell = nxt  # type: ignore[assignment]
            out.append(cell)
        return np.array([self.center(c) for c in out])

    def line_of_sight(self, start: Sequence[float], ends: np.ndarray, min_wall_distance: float) -> np.ndarray:
        """Whether the straight segments ``start -> ends[k]`` stay ``min_wall_distance`` from walls, shape ``(k,)``."""
        start = np.asarray(start[:2], dtype=np.float64)
        ends = np.asarray(ends, dtype=np.float64).reshape(-1, 2)
        length = np.hypot(*(ends - start).T)
        n = max(int(np.ceil(length.max(initial=0.0) / (0.5 * self.cell))), 1)
        t = np.linspace(0.0, 1.0, n + 1)[None, :, None]
        pts = start[None, None, :] + t * (ends - start)[:, None, :]
        i = np.clip(((pts[..., 0] - self.x0) // self.cell).astype(np.int64), 0, self.nx - 1)
        j = np.clip(((pts[..., 1] - self.y0) // self.cell).astype(np.int64), 0, self.ny - 1)
        return np.all(self.wall_distance[i, j] >= min_wall_distance, axis=1)


class DoomNavigateEnv(DoomHybridEnv):
    """
    MineRL Navigate on a ViZDoom maze: find the goal object from a random start (default: vizdoom's
    ``my_way_home.wad``, 18 sectors of rooms and corridors, the player spawns at a random place and heading, the goal
    is a green armor in a dead-end room).

    **Observation**: ``Dict({"pov": Box(0, 255, (image_size, image_size, 3), uint8), "vector": Box([-1, 0], [1, 1],
    (2,), float32)})``; ``vector = [compass / 180, min(distance / 1024, 1)]``: ``compass`` is the angle in degrees
    from the view direction to the goal (positive when the goal is to the right, so turning by ``direction=compass``
    faces it, as MineRL's ``compassAngle``), ``distance`` the straight distance to the goal in map units.

    **Reward**: ``+goal_reward`` (100) when the goal is reached (the episode terminates, ``info["is_success"]``);
    if ``dense``, also ``(d_prev - d) / distance_scale`` every step, the distance to the goal gained this step
    (``distance="euclidean"`` as MineRL's NavigateDense, or ``"path"``: walking distance through the maze), with the
    default scale of 32 map units (about one MineRL block) per point. Episodes are truncated after
    ``episode_timeout`` tics.

    Besides the game variables, :attr:`goal_position` and :attr:`navigation` (a :class:`NavigationGrid` of the map)
    are available after ``reset`` for scripted experts.

    :param dense: add the distance-gained reward
    :param goal_reward: reward for reaching the goal
    :param distance_scale: map units per reward point of the dense reward
    :param distance: distance the dense reward measures: ``"euclidean"`` or ``"path"``
    :param goal_object: name of the goal object in ``state.objects``
    :param wad: the map (default ``my_way_home.wad``)
    :param kwargs: passed to :class:`DoomHybridEnv`
    """

    def __init__(
        self,
        dense: bool = True,
        goal_reward: float = 100.0,
        distance_scale: float = 32.0,
        distance: str = "euclidean",
        goal_object: str = "GreenArmor",
        wad: str = "my_way_home.wad",
        **kwargs: Any,
    ):
        kwargs.setdefault("doom_skill", 5)
        super().__init__(wad=wad, **kwargs)
        if distance not in ("euclidean", "path"):
            raise ValueError(f"distance must be 'euclidean' or 'path', got {distance!r}")
        self.dense = dense
        self.goal_reward = float(goal_reward)
        self.distance_scale = float(distance_scale)
        self.distance_mode = distance
        self.goal_object = goal_object
        self.observation_space = spaces.Dict(
            {
                "pov": self.pov_space,
                "vector": spaces.Box(np.array([-1.0, 0.0], np.float32), np.array([1.0, 1.0], np.float32), dtype=np.float32),
            }
        )
        self.goal_position: np.ndarray | None = None
        self.navigation: NavigationGrid | None = None
        self._sectors: Any = None
        self._goal_distance = 0.0

    def _game_variables(self) -> list[str]:
        return [*super()._game_variables(), "ARMOR"]

    def _configure(self, game: Any, vzd: Any) -> None:
        game.set_objects_info_enabled(True)
        game.set_sectors_info_enabled(True)

    def compass(self) -> float:
        """Angle in degrees from the view direction to the goal, positive when the goal is to the right."""
        assert self.goal_position is not None
        dx, dy = self.goal_position[:2] - self.player_position[:2]
        return float(_wrap_degrees(self.player_angle - math.degrees(math.atan2(dy, dx))))

    def goal_distance(self) -> float:
        """Distance to the goal in map units as the dense reward measures it."""
        assert self.goal_position is not None
        if self.distance_mode == "path":
            assert self.navigation is not None
            return self.navigation.path_distance(self.player_position[:2])
        return float(np.hypot(*(self.goal_position[:2] - self.player_position[:2])))

    def _obs(self) -> dict[str, np.ndarray]:
        assert self.goal_position is not None
        straight = float(np.hypot(*(self.goal_position[:2] - self.player_position[:2])))
        vector = np.array([self.compass() / 180.0, min(straight / 1024.0, 1.0)], dtype=np.float32)
        return {"pov": self._pov(), "vector": np.clip(vector, -1.0, 1.0)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        self._new_episode(seed, options)
        state = self.game.get_state()
        goals = [obj for obj in state.objects if obj.name == self.goal_object]
        if not goals:
            names = sorted({obj.name for obj in state.objects})
            raise RuntimeError(f"No {self.goal_object!r} object on {self.wad}; objects: {names}")
        goal = np.array([goals[0].position_x, goals[0].position_y, goals[0].position_z])
        if self.navigation is None or self.goal_position is None or not np.allclose(goal, self.goal_position):
            self.goal_position = goal
            self.navigation = NavigationGrid(state.sectors, goal[:2])
        self._goal_distance = self.goal_distance()
        return self._obs(), {"is_success": False}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        _, finished, timeout = self._advance(action)
        # my_way_home.wad ends the episode when the armor is picked up; the pick-up also shows as armor > 0.
        success = (finished and not self.game.is_player_dead()) or self.variable("ARMOR") > 0
        reward = self.goal_reward if success else 0.0
        if self.dense and not finished:
            d = self.goal_distance()
            reward += (self._goal_distance - d) / self.distance_scale
            self._goal_distance = d
        elif self.dense and success:
            reward += self._goal_distance / self.distance_scale  # the rest of the way to the goal
            self._goal_distance = 0.0
        terminated = finished or success
        truncated = timeout and not terminated
        return self._obs(), float(reward), terminated, truncated, {"is_success": bool(success)}


class DoomAttackEnv(DoomHybridEnv):
    """
    The MineRL Treechop analog: reward for attacking. Default map: vizdoom's ``defend_the_center.wad`` (the player
    stands in the middle of a circular arena with a pistol and 26 bullets; melee monsters keep coming from the walls).

    **Observation**: ``Dict({"pov": Box(0, 255, (image_size, image_size, 3), uint8)})`` (a Dict with only ``pov``,
    so that ``obs["pov"]`` reads the same as in :class:`DoomNavigateEnv`).

    **Reward**: ``+1`` per monster killed (the change of the KILLCOUNT game variable), ``-death_penalty`` (default 0)
    on dying. The episode terminates on death and is truncated after ``episode_timeout`` tics. ``info["kills"]``
    counts the kills of the episode.

    With ``expert_info=True`` the game also reports its objects (ViZDoom's objects info: every actor's name, id
    and position, monsters behind the player included), kept in :attr:`objects` after every step, and the
    ``ATTACK_READY`` game variable (``variable("ATTACK_READY")``: 1 when the weapon can fire), for scripted experts
    such as :class:`DoomAttackExpert`; the observation and the game stay the same. It costs about 2% of env speed.

    :param death_penalty: subtracted from the reward when the player dies
    :param wad: the map (default ``defend_the_center.wad``)
    :param expert_info: enable ViZDoom's objects info (kept in :attr:`objects`) and the ``ATTACK_READY`` variable
        (needed by :class:`DoomAttackExpert`)
    :param kwargs: passed to :class:`DoomHybridEnv`
    """

    def __init__(
        self, death_penalty: float = 0.0, wad: str = "defend_the_center.wad", expert_info: bool = False, **kwargs: Any
    ):
        super().__init__(wad=wad, **kwargs)
        self.death_penalty = float(death_penalty)
        self.expert_info = bool(expert_info)
        self.observation_space = spaces.Dict({"pov": self.pov_space})
        #: with ``expert_info``: the ``vizdoom.Object`` list of the last state (``name``, ``id``, ``position_x``, ...)
        self.objects: list[Any] = []
        self._kills = 0.0

    def _game_variables(self) -> list[str]:
        names = [*super()._game_variables(), "KILLCOUNT", "AMMO2"]
        return [*names, "ATTACK_READY"] if self.expert_info else names

    def _configure(self, game: Any, vzd: Any) -> None:
        if self.expert_info:
            game.set_objects_info_enabled(True)

    def _read_state(self) -> Any:
        state = super()._read_state()
        if state is not None and self.expert_info:
            self.objects = list(state.objects)
        return state

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        self._new_episode(seed, options)
        self._kills = self.variable("KILLCOUNT")
        return {"pov": self._pov()}, {"kills": 0}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        _, finished, timeout = self._advance(action)
        # Game variables still read after the episode has finished (the state is gone then).
        kills = float(self.game.get_game_variable(self._vzd.GameVariable.KILLCOUNT))
        reward = kills - self._kills
        self._kills = kills
        dead = bool(self.game.is_player_dead())
        if dead:
            reward -= self.death_penalty
        truncated = timeout and not finished
        return {"pov": self._pov()}, float(reward), finished, truncated, {"kills": int(kills)}


class _ScriptedExpert:
    """
    What the scripted experts share: ``expert(env)`` checks the (possibly wrapped) env with :meth:`_check`, forgets
    the episode at its first step, plans an action with ``_plan`` and, with probability ``noise``, replaces it by a
    random one (:meth:`_random_action`).

    :param noise: probability of replacing an action by a random one
    :param seed: seed of the random generator
    """

    #: whether random (noise) actions may press ``attack``
    random_attack = True

    def __init__(self, noise: float = 0.0, seed: int | None = None):
        self.noise = float(noise)
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        """Forget the episode (called automatically when the env starts a new episode)."""

    def _check(self, base: gym.Env) -> None:
        """Raise a clear error when ``base`` (the unwrapped env) is not what the expert can play."""
        raise NotImplementedError

    def _plan(self, env: Any) -> OrderedDict[str, Any]:
        raise NotImplementedError

    def __call__(self, env: gym.Env) -> OrderedDict[str, Any]:
        base = env.unwrapped
        self._check(base)
        if base.elapsed_steps == 0:  # type: ignore[attr-defined]
            self.reset()
        action = self._plan(base)
        if self.noise > 0 and self.rng.random() < self.noise:
            action = self._random_action(base)  # type: ignore[arg-type]
        return action

    def _random_action(self, env: DoomHybridEnv) -> OrderedDict[str, Any]:
        action = noop_action()
        for key, _ in _BINARY_BUTTONS:
            action[key] = int(self.rng.integers(2))
        if not self.random_attack:
            action["attack"] = 0
        action["direction"] = self.rng.uniform(-env.turn_limit, env.turn_limit, (1,)).astype(np.float32)
        action["sightline"] = self.rng.uniform(-env.look_limit, env.look_limit, (1,)).astype(np.float32)
        return action


class DoomNavigateExpert(_ScriptedExpert):
    """
    Scripted expert for :class:`DoomNavigateEnv`: follows the map's :class:`NavigationGrid` toward the goal,
    aiming at the farthest point of the planned path that it can walk to in a straight line, turning at most the
    per-step limit, moving forward (running) when roughly facing it, keeping the view level, and backing off /
    strafing when stuck.

    ``expert(env)`` returns a native Dict action for the env's current state (``env`` may be wrapped).

    :param sprint: run (SPEED) while moving
    :param noise: probability of replacing an action by a random one (for more varied demonstrations)
    :param seed: seed of the noise and unsticking random generator
    """

    #: the expert backs off when ``stuck_window`` forward steps moved it less than ``stuck_distance`` map units
    stuck_window = 8
    stuck_distance = 16.0
    #: wall distance a straight line to a target must keep (the player's radius is 16)
    sight_clearance = 12.0

    def __init__(self, sprint: bool = True, noise: float = 0.0, seed: int | None = None):
        super().__init__(noise, seed)
        self.sprint = sprint
        self._history: list[np.ndarray] = []
        self._unstick = 0
        self._unstick_action: OrderedDict[str, Any] | None = None

    def reset(self) -> None:
        """Forget the episode (called automatically when the env starts a new episode)."""
        self._history = []
        self._unstick = 0

    def _check(self, base: gym.Env) -> None:
        if not isinstance(base, DoomNavigateEnv) or base.navigation is None or base.goal_position is None:
            raise TypeError("DoomNavigateExpert needs a reset DoomNavigateEnv (possibly wrapped)")

    def _plan(self, env: DoomNavigateEnv) -> OrderedDict[str, Any]:
        nav = env.navigation
        assert nav is not None and env.goal_position is not None
        pos = env.player_position[:2]
        level = np.array([np.clip(-env.player_pitch, -env.look_limit, env.look_limit)], np.float32)
        if self._unstick > 0:
            self._unstick -= 1
            assert self._unstick_action is not None
            return OrderedDict(self._unstick_action, sightline=level)
        window = self.stuck_window
        if len(self._history) >= window and np.hypot(*(pos - self._history[-window])) < self.stuck_distance:
            # pressed forward for `window` steps without getting anywhere: back off sideways for a few steps
            self._history = []
            self._unstick = 5
            self._unstick_action = noop_action()
            self._unstick_action["back"] = 1
            self._unstick_action[("left", "right")[int(self.rng.integers(2))]] = 1
            return OrderedDict(self._unstick_action, sightline=level)
        goal = env.goal_position[:2]
        if nav.line_of_sight(pos, goal[None], self.sight_clearance)[0]:
            target = goal
        else:
            path = nav.path(pos)
            if len(path) == 0:
                target = goal
            else:
                visible = nav.line_of_sight(pos, path, self.sight_clearance)
                # the farthest point of the visible prefix of the path, a few cells ahead at least
                k = len(path) - 1 if visible.all() else int(np.argmin(visible)) - 1
                target = path[min(max(k, 2), len(path) - 1)]
        dx, dy = target - pos
        error = float(_wrap_degrees(env.player_angle - math.degrees(math.atan2(dy, dx))))  # positive: turn right
        action = noop_action()
        action["sightline"] = level
        action["direction"] = np.array([np.clip(error, -env.turn_limit, env.turn_limit)], np.float32)
        # Running turns in a circle wider than a room at 10 degrees a step: walk unless facing the target well.
        if abs(error) < 20.0:
            action["forward"] = 1
            action["sprint"] = int(self.sprint and abs(error) < 8.0 and math.hypot(dx, dy) > 96.0)
            self._history.append(pos.copy())
        else:
            self._history = []
        return action


class DoomAttackExpert(_ScriptedExpert):
    """
    Scripted expert for :class:`DoomAttackEnv`, which must be made with ``expert_info=True``
    (``gym.make("sb3_branching/DoomAttack-v0", expert_info=True)``): it reads the monsters' positions from the game's
    objects info and

    * picks the nearest monster in view (within ``view_angle`` degrees of the view direction) and keeps it as its
      target until it is gone or out of view (switching targets between pressing fire and the shot wastes bullets);
    * turns toward it (at most the per-step limit), leading its motion by the pistol's delay, keeping the view level;
    * presses ``attack`` for a single step when the weapon is ready and the aim after this step's turn is well inside
      the target's width: one accurate shot each time (holding the button re-fires with Doom's random spread). On
      ``defend_the_center.wad`` every hit kills (the monsters have 1 health), so the 26 bullets are 26 kills;
    * turns right (scans) when no monster is in view, and stands still throughout; stops firing without ammo.

    Killed monsters are removed by ``defend_the_center.wad``'s script; on maps that leave corpses, a monster that
    has not moved for ``corpse_steps`` steps away from the player is taken for a corpse and skipped.

    ``expert(env)`` returns a native Dict action for the env's current state (``env`` may be wrapped).

    :param targets: object names (``env.objects[k].name``) of the monsters to shoot
    :param view_angle: monsters within this many degrees left or right of the view direction count as in view (the
        game's horizontal field of view is 90 degrees)
    :param noise: probability of replacing an action by a random one (for more varied demonstrations); the random
        actions never fire, bullets are scarce
    :param seed: seed of the noise random generator
    """

    #: game tics from pressing attack to the pistol's shot (its first frame lasts 4 tics): the aim leads the target
    lead_tics = 4.0
    #: fire when the aim error left after this step's turn is below this fraction of the target's angular half-width
    aim_tolerance = 0.5
    #: radius of a monster (map units) by object name, for its angular width (``default_radius`` for others)
    radii = {"Demon": 30.0, "MarineChainsawVzd": 16.0}
    default_radius = 16.0
    #: a target that has stayed within 1 map unit for this many steps farther than ``melee_range`` is a corpse
    corpse_steps = 20
    melee_range = 128.0
    #: scanning turn, as a fraction of the turn limit (positive: right)
    scan_turn = 1.0
    #: random (noise) actions never fire: bullets are scarce
    random_attack = False

    def __init__(
        self,
        targets: Sequence[str] = ("MarineChainsawVzd", "Demon"),
        view_angle: float = 40.0,
        noise: float = 0.0,
        seed: int | None = None,
    ):
        super().__init__(noise, seed)
        self.targets = frozenset(targets)
        self.view_angle = float(view_angle)
        #: object id of the monster being aimed at (``None``: none in view)
        self.target: int | None = None
        self._positions: dict[int, np.ndarray] = {}
        self._still: dict[int, int] = {}

    def reset(self) -> None:
        """Forget the episode (called automatically when the env starts a new episode)."""
        self.target = None
        self._positions = {}
        self._still = {}

    def _check(self, base: gym.Env) -> None:
        if not isinstance(base, DoomAttackEnv):
            raise TypeError(f"DoomAttackExpert needs a DoomAttackEnv (possibly wrapped), got {type(base).__name__}")
        if not base.expert_info:
            raise ValueError(
                "DoomAttackExpert needs the env made with expert_info=True, e.g. "
                "gym.make('sb3_branching/DoomAttack-v0', expert_info=True)"
            )
        if base.game is None:
            raise TypeError("DoomAttackExpert needs a reset DoomAttackEnv: call env.reset() first")

    def _plan(self, env: DoomAttackEnv) -> OrderedDict[str, Any]:
        pos = env.player_position[:2]
        # (distance, aim error in degrees with positive = turn right, angular half-width, id) of the monsters in view
        candidates: list[tuple[float, float, float, int]] = []
        positions: dict[int, np.ndarray] = {}
        for obj in env.objects:
            if obj.name not in self.targets:
                continue
            p = np.array([obj.position_x, obj.position_y])
            positions[obj.id] = p
            prev = self._positions.get(obj.id)
            velocity = (p - prev) / env.frame_skip if prev is not None else np.zeros(2)  # map units per tic
            still = self._still.get(obj.id, 0) + 1 if prev is not None and np.hypot(*(p - prev)) < 1.0 else 0
            self._still[obj.id] = still
            dx, dy = p + velocity * self.lead_tics - pos
            distance = float(math.hypot(dx, dy))
            if still >= self.corpse_steps and distance > self.melee_range:
                continue
            error = float(_wrap_degrees(env.player_angle - math.degrees(math.atan2(dy, dx))))
            if abs(error) > self.view_angle:
                continue
            half_width = math.degrees(math.atan2(self.radii.get(obj.name, self.default_radius), max(distance, 1.0)))
            candidates.append((distance, error, half_width, obj.id))
        self._positions = positions
        self._still = {k: v for k, v in self._still.items() if k in positions}

        action = noop_action()
        action["sightline"] = np.array([np.clip(-env.player_pitch, -env.look_limit, env.look_limit)], np.float32)
        if not candidates:
            self.target = None
            action["direction"] = np.array([self.scan_turn * env.turn_limit], np.float32)
            return action
        kept = [c for c in candidates if c[3] == self.target]
        _, error, half_width, self.target = kept[0] if kept else min(candidates)
        turn = float(np.clip(error, -env.turn_limit, env.turn_limit))
        action["direction"] = np.array([turn], np.float32)
        ready = env.variable("ATTACK_READY") > 0 and env.variable("AMMO2") > 0
        action["attack"] = int(ready and abs(error - turn) < self.aim_tolerance * half_width)
        return action
