"""
ViZDoom tasks with MineRL's hybrid action structure: real 3D first-person environments that run headless on any
machine (``pip install vizdoom``, or the ``.[vizdoom]`` extra), so that everything built for MineRL can be trained
and measured without Minecraft.

* :mod:`~sb3_branching.envs.vizdoom.engine`: :class:`DoomHybridEnv`, the game (buttons, camera deltas, ``pov``)
* :mod:`~sb3_branching.envs.vizdoom.tasks`: :class:`DoomNavigateEnv` (Navigate analog), :class:`DoomAttackEnv`
  (Treechop analog, reward for shooting) and :class:`DoomChopEnv` (Treechop's sparse reward: hit the tree for
  several consecutive steps per log)
* :mod:`~sb3_branching.envs.vizdoom.grid`: :class:`NavigationGrid` (walkable cells, Dijkstra fields, line of sight)
* :mod:`~sb3_branching.envs.vizdoom.experts`: :class:`DoomNavigateExpert`, :class:`DoomAttackExpert`,
  :class:`DoomChopExpert` (scripted experts for demonstrations)
* :mod:`~sb3_branching.envs.vizdoom.wad`: read and write ``.wad`` maps, change a UDMF map's things (the tree of
  :class:`DoomChopEnv`)
* :mod:`~sb3_branching.envs.vizdoom.watchdog`: the engine process never outlives the process that owns the env
  (its segments and temporary folder are removed when that process dies, however it dies)

vizdoom is imported only when a game is made, so importing this package works without it.
"""

from sb3_branching.envs.vizdoom.engine import DoomHybridEnv, noop_action
from sb3_branching.envs.vizdoom.experts import DoomAttackExpert, DoomChopExpert, DoomNavigateExpert
from sb3_branching.envs.vizdoom.grid import NavigationGrid
from sb3_branching.envs.vizdoom.tasks import DoomAttackEnv, DoomChopEnv, DoomNavigateEnv

__all__ = [
    "DoomAttackEnv",
    "DoomAttackExpert",
    "DoomChopEnv",
    "DoomChopExpert",
    "DoomHybridEnv",
    "DoomNavigateEnv",
    "DoomNavigateExpert",
    "NavigationGrid",
    "noop_action",
]
