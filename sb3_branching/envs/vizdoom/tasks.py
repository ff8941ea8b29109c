"""
The ViZDoom tasks with MineRL's hybrid action structure (real 3D first-person environments that run headless on
any machine, ``pip install vizdoom`` or the ``.[vizdoom]`` extra):

* :class:`DoomNavigateEnv` (``sb3_branching/DoomNavigateDense-v0``, ``sb3_branching/DoomNavigate-v0``): the
  MineRL Navigate analog on vizdoom's ``my_way_home.wad`` maze.
* :class:`DoomAttackEnv` (``sb3_branching/DoomAttack-v0``): the Treechop analog (reward for attacking) on
  ``defend_the_center.wad``.
* :class:`DoomChopEnv` (``sb3_branching/DoomChop-v0``): the sparse Treechop analog: reach the tree (a solid
  one in place of the goal of the ``my_way_home.wad`` maze) and keep hitting it for several consecutive steps
  before a log (+1) arrives.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_branching.envs.vizdoom.engine import DoomHybridEnv
from sb3_branching.envs.vizdoom.grid import NavigationGrid, wrap_degrees
from sb3_branching.envs.vizdoom.wad import read_wad, replace_udmf_things, write_wad

__all__ = ["DoomAttackEnv", "DoomChopEnv", "DoomNavigateEnv"]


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
        return float(wrap_degrees(self.player_angle - math.degrees(math.atan2(dy, dx))))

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


class DoomChopEnv(DoomNavigateEnv):
    """
    MineRL Treechop with its sparse reward, on the ViZDoom maze of :class:`DoomNavigateEnv`: a log (+1) only comes
    after reaching the tree and hitting it for ``chop_steps`` consecutive steps, so random play gets (almost)
    nothing, as on Treechop (thesis 4.4.2), while :class:`DoomAttackEnv` rewards random shots. The player spawns at
    a random place and heading in the maze.

    **The tree** stands where ``my_way_home.wad`` has its goal (the green armor in a dead-end room): the game plays
    a copy of the map, written to the game's temporary folder when the game starts, in which that thing is Doom's
    large brown tree (ZDoom's ``BigTree``, doomednum 54: a solid decoration, radius 32, height 108; the room is 96
    units wide, so the tree can only be reached from the room's entrance). As a Minecraft trunk, it is an obstacle:
    walking into it stops the player against it, which is the best place to chop from, and nothing in the map ends
    the episode there any more (the copy's tree also has no tag, so the map's scripts, which ended the map when the
    armor was picked up, do not act on it). A map given as ``wad`` without a green armor is played as it is, and
    then needs its own ``goal_object``.

    **Chopping.** A step *hits* the tree when ``attack`` is pressed and, after the step, the tree is within ``reach``
    map units (default 128: MineRL's reach of about 4 blocks at the 32 map units per block of the navigation reward),
    in line of sight, under the crosshair (the yaw error to its centre within its angular half-width,
    :meth:`tree_half_width`, up to 42 degrees when touching the trunk) and in view vertically (the pitch error to the
    middle of its height within ``pitch_tolerance`` degrees). The reach covers every place where the player touches
    the trunk (Doom's collision boxes are squares: between :attr:`touch_distance` face-on and about 1.4 times that
    at a corner). ``chop_steps`` consecutive hits fell a log: reward ``+1``; any step that is not a hit starts the
    count again (as Minecraft restarts breaking a block when the player stops hitting or looks away). The episode
    terminates with ``info["is_success"]`` after ``logs`` logs, and is truncated after ``episode_timeout`` tics.

    **Observation**: ``Dict({"pov": Box(0, 255, (image_size, image_size, 3), uint8)})``, pixels only, as Treechop's
    (no compass). ``info``: ``is_success``, ``logs`` (felled this episode), ``chop_progress`` (consecutive hits).
    :meth:`aim`, :meth:`in_sight` and :meth:`hits` give the geometry to scripted experts
    (:class:`~sb3_branching.envs.vizdoom.experts.DoomChopExpert`), as :attr:`goal_position` (the tree) and
    :attr:`navigation` do.

    :param logs: logs to fell for success (the episode's largest return)
    :param chop_steps: consecutive hits per log
    :param reach: largest distance (map units) from which the tree can be hit; at least ``sqrt(2) *
        (player_radius + tree_radius)``, so that the tree can be hit from wherever the player touches it
    :param tree_radius: the tree's radius (map units) for its angular width (default: the ``BigTree``'s, 32)
    :param pitch_tolerance: largest pitch error (degrees) to the tree's centre of a hit
    :param kwargs: passed to :class:`DoomNavigateEnv` (``wad``, ``episode_timeout``, ...; ``goal_object`` is the
        tree's object name, ``"BigTree"``; its reward arguments do not apply)
    """

    #: the doomednum of the map thing the tree replaces (``my_way_home.wad``'s goal, a GreenArmor), and the tree's:
    #: ZDoom's ``BigTree`` (solid, radius 32, height 108 map units)
    goal_thing = 2018
    tree_thing = 54
    tree_height = 108.0
    #: Doom's player radius (half the side of its collision square) and view height above the floor (map units)
    player_radius = 16.0
    eye_height = 41.0
    #: the height above the tree's base of the point the pitch error is measured to (the middle of the tree)
    tree_center_height = tree_height / 2
    #: walls a line of sight must keep away from (map units): more than the navigation grid's cell diagonal, so that
    #: no wall line between the player and the tree goes unnoticed
    sight_wall_distance = 8.0

    def __init__(
        self,
        logs: int = 3,
        chop_steps: int = 8,
        reach: float = 128.0,
        tree_radius: float = 32.0,
        pitch_tolerance: float = 30.0,
        **kwargs: Any,
    ):
        for name in ("dense", "goal_reward", "distance_scale", "distance"):
            if name in kwargs:
                raise TypeError(f"DoomChopEnv has no {name!r}: its reward is the logs felled (see the docstring)")
        if int(logs) < 1 or int(chop_steps) < 1:
            raise ValueError(f"logs and chop_steps must be >= 1, got {logs} and {chop_steps}")
        if not (reach > 0 and tree_radius > 0 and 0 < pitch_tolerance <= 90):
            raise ValueError(
                f"reach and tree_radius must be > 0 and pitch_tolerance in (0, 90], got {reach}, {tree_radius}, "
                f"{pitch_tolerance}"
            )
        corner = math.sqrt(2.0) * (self.player_radius + tree_radius)
        if reach < corner:
            raise ValueError(
                f"reach must be at least {corner:.1f} (sqrt(2) * (player_radius + tree_radius)) so that the tree can "
                f"be hit from wherever the player touches it, got {reach}"
            )
        kwargs.setdefault("goal_object", "BigTree")
        super().__init__(dense=False, goal_reward=0.0, **kwargs)
        self.logs = int(logs)
        self.chop_steps = int(chop_steps)
        self.reach = float(reach)
        self.tree_radius = float(tree_radius)
        self.pitch_tolerance = float(pitch_tolerance)
        self.observation_space = spaces.Dict({"pov": self.pov_space})
        self._felled = 0
        self._progress = 0

    @property
    def touch_distance(self) -> float:
        """Distance (map units) between the player's and the tree's centres when the player touches it face-on."""
        return self.player_radius + self.tree_radius

    def _configure(self, game: Any, vzd: Any) -> None:
        super()._configure(game, vzd)
        assert self._tmpdir is not None
        game.set_doom_scenario_path(self._tree_wad(self._wad_path(vzd), self._tmpdir))

    def _tree_wad(self, wad_path: str, folder: str) -> str:
        """
        Write the map with its :attr:`goal_thing` things turned into :attr:`tree_thing` things to ``folder``.

        :param wad_path: the map
        :param folder: where to write the edited copy
        :return: the copy's path, or ``wad_path`` when the map has no such thing (or no UDMF ``TEXTMAP``)
        """
        kind, lumps = read_wad(wad_path)
        changed = 0
        for k, (name, data) in enumerate(lumps):
            if name == "TEXTMAP":
                text, n = replace_udmf_things(data.decode("latin-1"), self.goal_thing, self.tree_thing)
                lumps[k], changed = (name, text.encode("latin-1")), changed + n
        if not changed:
            return wad_path
        path = os.path.join(folder, f"tree_{os.path.basename(wad_path)}")
        write_wad(path, kind, lumps)
        return path

    def aim(self) -> tuple[float, float, float]:
        """
        Where the tree is from the player's view, after the last step.

        :return: ``(distance, yaw_error, pitch_error)``: the straight distance in map units, and the degrees to turn
            right (``direction``) and to look down (``sightline``) to face the tree's centre
        """
        assert self.goal_position is not None
        dx, dy = self.goal_position[:2] - self.player_position[:2]
        distance = float(math.hypot(dx, dy))
        drop = self.player_position[2] + self.eye_height - (self.goal_position[2] + self.tree_center_height)
        pitch = math.degrees(math.atan2(drop, max(distance, 1.0)))
        return distance, self.compass(), float(pitch - self.player_pitch)

    def tree_half_width(self, distance: float) -> float:
        """
        Angular half-width of the tree's trunk (a circle of ``tree_radius``) seen from its centre's distance.

        :param distance: distance in map units from the tree's centre
        :return: the angle in degrees from the tree's centre to its edge, ``asin(tree_radius / distance)`` (90 from
            within the trunk)
        """
        return math.degrees(math.asin(min(self.tree_radius / max(distance, 1e-6), 1.0)))

    def in_sight(self) -> bool:
        """Whether the straight line from the player to the tree keeps clear of walls."""
        assert self.navigation is not None and self.goal_position is not None
        ends = self.goal_position[None, :2]
        return bool(self.navigation.line_of_sight(self.player_position[:2], ends, self.sight_wall_distance)[0])

    def hits(self) -> bool:
        """Whether ``attack`` pressed now would hit the tree: in reach, in sight, under the crosshair, in view."""
        distance, yaw, pitch = self.aim()
        if distance > self.reach or abs(yaw) > self.tree_half_width(distance) or abs(pitch) > self.pitch_tolerance:
            return False
        return self.in_sight()

    def _info(self, success: bool) -> dict[str, Any]:
        return {"is_success": success, "logs": self._felled, "chop_progress": self._progress}

    def _obs(self) -> dict[str, np.ndarray]:
        return {"pov": self._pov()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, _ = super().reset(seed=seed, options=options)
        self._felled = 0
        self._progress = 0
        return obs, self._info(False)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        _, finished, timeout = self._advance(action)
        reward, success = 0.0, False
        if finished:  # the map ended (my_way_home.wad's scripts do not end it once its armor is a tree): no state
            self._progress = 0
            terminated = True
        else:
            pressed = int(np.asarray(action["attack"]).reshape(-1)[0]) != 0
            self._progress = self._progress + 1 if pressed and self.hits() else 0
            if self._progress >= self.chop_steps:
                reward, self._progress = 1.0, 0
                self._felled += 1
            success = terminated = self._felled >= self.logs
        truncated = timeout and not terminated
        return self._obs(), reward, terminated, truncated, self._info(success)
