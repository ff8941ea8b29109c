"""Record demonstrations of the scripted ViZDoom navigation expert in MineRL's dataset format.

    python examples/record_demonstrations.py --episodes 20 --out data/

`load_demonstrations("data/", "DoomNavigateDense-v0", env=...)` reads them back, like human MineRL data (for
MineRL itself, download the dataset with minerl and point --demos / load_demonstrations at MINERL_DATA_ROOT).
"""

import argparse

import gymnasium as gym

import sb3_branching  # noqa: F401  (registers the env ids)
from sb3_branching import HybridActionWrapper
from sb3_branching.common.demonstrations import record_demonstrations
from sb3_branching.envs.vizdoom import DoomNavigateExpert

parser = argparse.ArgumentParser()
parser.add_argument("--episodes", type=int, default=20)
parser.add_argument("--out", default="data/")
args = parser.parse_args()

env = HybridActionWrapper(gym.make("sb3_branching/DoomNavigateDense-v0"))
streams = record_demonstrations(
    env, DoomNavigateExpert(noise=0.05, seed=0), args.episodes, args.out, "DoomNavigateDense-v0", seed=0,
    only_successful=True, progress_bar=True,
)  # fmt: skip
print(f"wrote {len(streams)} streams under {args.out}DoomNavigateDense-v0/")
