"""sb3-branching: Stable-Baselines3 extension for multi-dimensional hybrid action spaces."""

import os

from sb3_branching import envs  # noqa: F401  (registers the gymnasium ids)
from sb3_branching.bdq import BDQ, BranchingQPolicy
from sb3_branching.bppo import BPPO, BranchingPolicy, InterleavedBC
from sb3_branching.common.buffers import PrioritizedReplayBuffer
from sb3_branching.common.demonstrations import DatasetError, Demonstrations
from sb3_branching.common.distributions import HybridDistribution, NonFiniteError
from sb3_branching.common.save_util import ModelLoadError
from sb3_branching.common.spaces import HybridBox
from sb3_branching.common.vec_env import (  # RayVecEnv imports ray only when one is created
    ActorRestartError,
    EnvRestartError,
    EnvTimeoutError,
    RayVecEnv,
    RestartOnCrash,
)
from sb3_branching.common.wrappers import ContinuousRelaxation, DiscretizeActions, HybridActionWrapper
from sb3_branching.envs.minerl import load_demonstrations, record_demonstrations, write_minerl_dataset
from sb3_branching.ppo_mask import MaskableBranchingPolicy

with open(os.path.join(os.path.dirname(__file__), "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

__all__ = [
    "BDQ",
    "BPPO",
    "ActorRestartError",
    "BranchingPolicy",
    "BranchingQPolicy",
    "ContinuousRelaxation",
    "DatasetError",
    "Demonstrations",
    "DiscretizeActions",
    "EnvRestartError",
    "EnvTimeoutError",
    "HybridActionWrapper",
    "HybridBox",
    "HybridDistribution",
    "InterleavedBC",
    "MaskableBranchingPolicy",
    "ModelLoadError",
    "NonFiniteError",
    "PrioritizedReplayBuffer",
    "RayVecEnv",
    "RestartOnCrash",
    "__version__",
    "load_demonstrations",
    "record_demonstrations",
    "write_minerl_dataset",
]
