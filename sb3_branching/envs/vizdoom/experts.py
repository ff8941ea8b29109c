"""
Scripted experts for the ViZDoom tasks (for demonstrations): :class:`DoomNavigateExpert` follows the map's
:class:`~sb3_branching.envs.vizdoom.grid.NavigationGrid` to the goal, :class:`DoomAttackExpert` aims and fires
at the monsters, :class:`DoomChopExpert` walks to the tree and hits it until the logs are felled. ``expert(env)``
returns a native Dict action for the env's current state.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_branching.envs.action_layout import BUTTON_KEYS
from sb3_branching.envs.vizdoom.engine import DoomHybridEnv, noop_action
from sb3_branching.envs.vizdoom.grid import wrap_degrees
from sb3_branching.envs.vizdoom.tasks import DoomAttackEnv, DoomChopEnv, DoomNavigateEnv

__all__ = ["DoomAttackExpert", "DoomChopExpert", "DoomNavigateExpert"]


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
        for key in BUTTON_KEYS:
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
        error = float(wrap_degrees(env.player_angle - math.degrees(math.atan2(dy, dx))))  # positive: turn right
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
            error = float(wrap_degrees(env.player_angle - math.degrees(math.atan2(dy, dx))))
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


class DoomChopExpert(DoomNavigateExpert):
    """
    Scripted expert for :class:`DoomChopEnv`: navigates to the tree as :class:`DoomNavigateExpert` does; once the
    tree is in sight within ``approach_distance``, it walks (no running) up to the trunk, which is solid: it stops
    the player (within ``stand_margin`` of :attr:`~DoomChopEnv.touch_distance` the expert stops pressing forward),
    turns and looks at the tree's centre, and holds ``attack`` while its aim after this step's turn is well inside
    the tree's width and the tree is within reach, i.e. on the steps that hit (on its way in, and standing against
    the trunk).

    ``expert(env)`` returns a native Dict action for the env's current state (``env`` may be wrapped).

    :param noise: probability of replacing an action by a random one (for more varied demonstrations; a random
        action breaks the run of hits, so the log takes longer)
    :param seed: seed of the noise and unsticking random generator
    """

    #: the approach starts this far from the tree (in sight); the expert walks until it is within ``stand_margin``
    #: of touching the trunk face-on (map units)
    approach_distance = 320.0
    stand_margin = 8.0
    #: fraction of the tree's angular half-width the aim must be within to press attack
    aim_tolerance = 0.5
    #: attack only from this far inside the reach (map units), which a step's motion cannot undo
    reach_margin = 16.0

    def __init__(self, noise: float = 0.0, seed: int | None = None):
        super().__init__(sprint=True, noise=noise, seed=seed)

    def _check(self, base: gym.Env) -> None:
        if not isinstance(base, DoomChopEnv) or base.navigation is None or base.goal_position is None:
            raise TypeError(f"DoomChopExpert needs a reset DoomChopEnv (possibly wrapped), got {type(base).__name__}")

    def _plan(self, env: DoomChopEnv) -> OrderedDict[str, Any]:  # type: ignore[override]
        distance, yaw, pitch = env.aim()
        if distance > self.approach_distance or not env.in_sight():
            return super()._plan(env)
        self._history = []  # the navigation's stuck detection starts again when it takes over
        action = noop_action()
        turn = float(np.clip(yaw, -env.turn_limit, env.turn_limit))
        look = float(np.clip(pitch, -env.look_limit, env.look_limit))
        action["direction"] = np.array([turn], np.float32)
        action["sightline"] = np.array([look], np.float32)
        action["forward"] = int(distance > env.touch_distance + self.stand_margin and abs(yaw) < 30.0)
        aimed = abs(yaw - turn) < self.aim_tolerance * env.tree_half_width(distance)
        aimed = aimed and abs(pitch - look) < 0.5 * env.pitch_tolerance
        action["attack"] = int(aimed and distance < env.reach - self.reach_margin)
        return action
