from sb3_branching.ppo.bppo import BPPO
from sb3_branching.ppo.callbacks import InterleavedBC
from sb3_branching.ppo.policies import BranchingPolicy, CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["BPPO", "BranchingPolicy", "CnnPolicy", "InterleavedBC", "MlpPolicy", "MultiInputPolicy"]
