"""The toy hybrid task and return measurements shared by the learning tests (fixtures are in ``conftest.py``)."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_branching import HybridActionWrapper
from sb3_branching.envs.toy import HybridTargetEnv


def make_toy(obs_mode: str = "vector", seed: int | None = None) -> HybridActionWrapper:
    env = HybridActionWrapper(Monitor(HybridTargetEnv(obs_mode=obs_mode)))
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env


def random_return(env, n_episodes: int = 30, seed: int = 123) -> float:
    """Mean episode return of uniformly random hybrid actions."""
    env.action_space.seed(seed)
    total = []
    for i in range(n_episodes):
        env.reset(seed=seed + i)
        done, ret = False, 0.0
        while not done:
            _, r, term, trunc, _ = env.step(env.action_space.sample())
            ret += r
            done = term or trunc
        total.append(ret)
    return float(np.mean(total))


def evaluated_return(model, env, n_episodes: int = 30) -> float:
    mean, _ = evaluate_policy(model, env, n_eval_episodes=n_episodes, deterministic=True)
    return float(mean)


class ActionSpaceEnv(gym.Env):
    """Records the native actions it receives."""

    def __init__(self, action_space: spaces.Space):
        self.action_space = action_space
        self.observation_space = spaces.Box(-1, 1, (2,), dtype=np.float32)
        self.received: list = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        assert self.action_space.contains(action), action
        self.received.append(action)
        return np.zeros(2, dtype=np.float32), 0.0, False, len(self.received) % 5 == 0, {}


def record_random_toy_episodes(folder, n_episodes: int) -> HybridActionWrapper:
    """``n_episodes`` random episodes of the dict-observation toy task (8 steps each) recorded under ``folder`` in
    MineRL's dataset format as ``HybridTargetPixels-v0``; returns the env they were recorded in."""
    from sb3_branching.envs.minerl import record_demonstrations

    env = make_toy(obs_mode="dict", seed=0)
    env.action_space.seed(0)

    class Random:
        def predict(self, obs, deterministic=True):
            return env.action_space.sample(), None

    record_demonstrations(env, Random(), n_episodes, folder, "HybridTargetPixels-v0", seed=0)
    return env
