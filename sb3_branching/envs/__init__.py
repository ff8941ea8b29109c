"""Gymnasium environments with hybrid action spaces (toy task, MineRL adapters, ViZDoom tasks).

Importing ``sb3_branching`` registers the ids below with gymnasium. Neither ``minerl`` nor ``vizdoom`` is imported
here: making a MineRL id imports ``minerl``, making a ViZDoom task imports ``vizdoom``.

* :mod:`~sb3_branching.envs.action_layout`: the native action keys and space both families share (thesis order)
* :mod:`~sb3_branching.envs.toy`: :class:`HybridTargetEnv`, a small hybrid-action task for tests and examples
* :mod:`~sb3_branching.envs.minerl`: MineRL adapter, reduced actions, dataset reader/writer and recorder
* :mod:`~sb3_branching.envs.vizdoom`: ViZDoom engine, tasks, navigation grid and scripted experts
"""

from gymnasium.envs.registration import register, registry

from sb3_branching.envs.minerl import MINERL_ENV_IDS, MineRLAdapter, ReduceActionDims, make_minerl
from sb3_branching.envs.toy import HybridTargetEnv
from sb3_branching.envs.vizdoom import (
    DoomAttackEnv,
    DoomAttackExpert,
    DoomChopEnv,
    DoomChopExpert,
    DoomNavigateEnv,
    DoomNavigateExpert,
)

__all__ = [
    "DoomAttackEnv",
    "DoomAttackExpert",
    "DoomChopEnv",
    "DoomChopExpert",
    "DoomNavigateEnv",
    "DoomNavigateExpert",
    "HybridTargetEnv",
    "MineRLAdapter",
    "ReduceActionDims",
    "make_minerl",
]


def _register(env_id: str, entry_point: str, **kwargs) -> None:
    if env_id not in registry:
        register(id=env_id, entry_point=entry_point, **kwargs)


_register("sb3_branching/HybridTarget-v0", "sb3_branching.envs.toy:HybridTargetEnv")
_register("sb3_branching/HybridTargetPixels-v0", "sb3_branching.envs.toy:HybridTargetEnv", kwargs={"obs_mode": "dict"})
_register("sb3_branching/DoomNavigateDense-v0", "sb3_branching.envs.vizdoom:DoomNavigateEnv", kwargs={"dense": True})
_register("sb3_branching/DoomNavigate-v0", "sb3_branching.envs.vizdoom:DoomNavigateEnv", kwargs={"dense": False})
_register("sb3_branching/DoomAttack-v0", "sb3_branching.envs.vizdoom:DoomAttackEnv")
_register("sb3_branching/DoomChop-v0", "sb3_branching.envs.vizdoom:DoomChopEnv")
for _minerl_id in MINERL_ENV_IDS:
    _register(f"sb3_branching/{_minerl_id}", "sb3_branching.envs.minerl:make_minerl", kwargs={"env_id": _minerl_id})
