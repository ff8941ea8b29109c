"""Gymnasium environments with hybrid action spaces (toy task, MineRL adapters, ViZDoom tasks).

Importing ``sb3_branching`` registers the ids below with gymnasium.
"""

from gymnasium.envs.registration import register, registry

from sb3_branching.envs.toy import HybridTargetEnv

__all__ = ["HybridTargetEnv"]


def _register(env_id: str, entry_point: str, **kwargs) -> None:
    if env_id not in registry:
        register(id=env_id, entry_point=entry_point, **kwargs)


_register("sb3_branching/HybridTarget-v0", "sb3_branching.envs.toy:HybridTargetEnv")
_register("sb3_branching/HybridTargetPixels-v0", "sb3_branching.envs.toy:HybridTargetEnv", kwargs={"obs_mode": "dict"})
_register("sb3_branching/DoomNavigateDense-v0", "sb3_branching.envs.vizdoom:DoomNavigateEnv", kwargs={"dense": True})
_register("sb3_branching/DoomNavigate-v0", "sb3_branching.envs.vizdoom:DoomNavigateEnv", kwargs={"dense": False})
_register("sb3_branching/DoomAttack-v0", "sb3_branching.envs.vizdoom:DoomAttackEnv")

# --- MineRL (sb3_branching.envs.minerl never imports minerl itself: making one of these ids does) ---
from sb3_branching.envs.minerl import MINERL_ENV_IDS, MineRLAdapter, ReduceActionDims, make_minerl  # noqa: E402

__all__ += ["MineRLAdapter", "ReduceActionDims", "make_minerl"]

for _minerl_id in MINERL_ENV_IDS:
    _register(f"sb3_branching/{_minerl_id}", "sb3_branching.envs.minerl:make_minerl", kwargs={"env_id": _minerl_id})

# --- ViZDoom (sb3_branching.envs.vizdoom imports vizdoom only when one of its envs is made) ---
from sb3_branching.envs.vizdoom import DoomAttackEnv, DoomAttackExpert, DoomNavigateEnv, DoomNavigateExpert  # noqa: E402

__all__ += ["DoomAttackEnv", "DoomAttackExpert", "DoomNavigateEnv", "DoomNavigateExpert"]
