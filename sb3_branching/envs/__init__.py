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
