"""Branching Dueling Q-Network (thesis 3.2, 4.3.1; Tavakoli et al. 2018)."""

from sb3_branching.bdq.bdq import BDQ
from sb3_branching.bdq.policies import BranchingQPolicy, CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["BDQ", "BranchingQPolicy", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
