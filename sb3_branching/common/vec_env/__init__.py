"""
VecEnvs and the fault-tolerant env layer under them (as SB3 has ``stable_baselines3.common.vec_env``):
:class:`SubprocVecEnv` (SB3's, whose ``close()`` survives dead workers), :class:`RayVecEnv` (envs in Ray actors, on a
cluster; ``ray`` is imported only when one is created) and :class:`RestartOnCrash` (an env re-created when it crashes
or hangs), whose contract both VecEnvs follow.
"""

from sb3_branching.common.vec_env.ray_vec_env import ActorRestartError, RayVecEnv
from sb3_branching.common.vec_env.restart import EnvRestartError, EnvTimeoutError, RestartOnCrash
from sb3_branching.common.vec_env.subproc_vec_env import SubprocVecEnv, WorkerDiedError

__all__ = [
    "ActorRestartError",
    "EnvRestartError",
    "EnvTimeoutError",
    "RayVecEnv",
    "RestartOnCrash",
    "SubprocVecEnv",
    "WorkerDiedError",
]
