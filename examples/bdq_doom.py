"""BDQ (thesis 3.2, 4.3.1) on the hybrid Doom task: continuous turn/look discretised by DiscretizeActions.

    python examples/bdq_doom.py --timesteps 20000

Same from the shell: python -m sb3_branching train --algo bdq --env sb3_branching/DoomNavigateDense-v0
(BDQ_DEMO / DQfD: add --demos data/ once BDQ has its demonstration support; see sb3_branching/hyperparams/bdq.yml).
With Minecraft: sb3_branching/MineRLNavigateDense-v0 with bins=36 (36 points over [-180, 180], thesis 4.3).
"""

import argparse

import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecFrameStack

import sb3_branching  # noqa: F401
from sb3_branching import HybridActionWrapper
from sb3_branching.bdq import BDQ
from sb3_branching.common.wrappers import DiscretizeActions

parser = argparse.ArgumentParser()
parser.add_argument("--timesteps", type=int, default=20_000)
args = parser.parse_args()


def wrap(env: gym.Env) -> gym.Env:
    # Dict actions -> flat HybridBox -> MultiDiscrete (turn and look: {-10, 0, 10} degrees; bins are native values,
    # whatever the HybridBox's [-1, 1] encoding)
    return DiscretizeActions(HybridActionWrapper(env), bins=[-10, 0, 10])


env = VecFrameStack(make_vec_env("sb3_branching/DoomNavigateDense-v0", wrapper_class=wrap), 4)  # 4 frames (thesis)
print("action space:", env.action_space)
model = BDQ(
    "MultiInputPolicy", env, buffer_size=50_000, learning_starts=1_000, batch_size=32, learning_rate=2.5e-4,
    target_update_interval=1_000, exploration_fraction=0.5, replay_buffer_kwargs=dict(frame_stack=4), verbose=1,
    policy_kwargs=dict(preset="thesis"),  # the thesis network (4.3.1); leave it out for SB3 DQN's cost
)  # fmt: skip
model.learn(args.timesteps, progress_bar=True)
model.save("bdq_doom.zip")
