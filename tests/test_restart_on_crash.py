"""RestartOnCrash: envs that raise or hang on chosen calls are re-created, and training goes on."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3 import PPO

from sb3_branching import BranchingPolicy, HybridActionWrapper, HybridBox
from sb3_branching.common.vec_env.restart import EnvRestartError, EnvTimeoutError, RestartOnCrash
from sb3_branching.envs.toy import HybridTargetEnv


class Plan:
    """Shared by every instance a factory builds: global call counters and the calls that fail."""

    def __init__(self, crash_steps=(), crash_resets=(), hang_steps=(), fail_builds=()):
        self.crash_steps, self.crash_resets = set(crash_steps), set(crash_resets)
        self.hang_steps, self.fail_builds = set(hang_steps), set(fail_builds)
        self.steps = self.resets = self.builds = 0
        self.envs: list[CrashyEnv] = []


class CrashyEnv(gym.Env):
    """Counts up; raises (or blocks until closed) on the planned global step / reset numbers."""

    def __init__(self, plan: Plan, obs_dim: int = 1):
        self.plan = plan
        self.observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self.action_space = spaces.Discrete(2)
        self.closed = threading.Event()
        self.t = 0
        self.thread_ids: set[int] = set()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.thread_ids.add(threading.get_ident())
        self.plan.resets += 1
        if self.plan.resets in self.plan.crash_resets:
            raise ConnectionError(f"reset {self.plan.resets} crashed")
        self.t = 0
        return np.zeros(1, np.float32), {"fresh": True}

    def step(self, action):
        self.thread_ids.add(threading.get_ident())
        self.plan.steps += 1
        n = self.plan.steps
        if n in self.plan.crash_steps:
            raise RuntimeError(f"step {n} crashed")
        if n in self.plan.hang_steps:
            self.closed.wait(10.0)  # like a socket read that only a kill of the game ends
        self.t += 1
        return np.array([self.t], np.float32), 1.0, False, self.t >= 5, {}

    def close(self):
        self.closed.set()


def factory(plan: Plan, **kwargs: Any):
    def make() -> CrashyEnv:
        plan.builds += 1
        if plan.builds in plan.fail_builds:
            raise OSError(f"build {plan.builds} failed")
        env = CrashyEnv(plan, **kwargs)
        plan.envs.append(env)
        return env

    return make


def test_step_crash_truncates_and_restarts(caplog):
    plan = Plan(crash_steps={3})
    env = RestartOnCrash(factory(plan), max_restarts=2)
    obs, _ = env.reset(seed=0)
    env.step(0)
    last, _, _, _, _ = env.step(1)
    with caplog.at_level(logging.WARNING):
        obs, reward, terminated, truncated, info = env.step(0)
    assert "restarting" in caplog.text and "step 3 crashed" in caplog.text
    np.testing.assert_array_equal(obs, last)  # the last good observation ends the episode
    assert (reward, terminated, truncated) == (0.0, False, True)
    assert info["env_restarted"] and "step 3 crashed" in info["env_error"] and info["restart_count"] == 1
    assert len(plan.envs) == 2 and plan.envs[0].closed.is_set() and not plan.envs[1].closed.is_set()
    assert env.env is plan.envs[1] and env.restart_count == 1
    obs, info = env.reset()
    assert info == {"fresh": True}
    assert env.step(0)[0][0] == 1.0
    env.close()
    assert plan.envs[1].closed.is_set()


def test_reset_crash_retries():
    plan = Plan(crash_resets={1, 2})
    env = RestartOnCrash(factory(plan), max_restarts=2)
    _, info = env.reset()
    assert info["env_restarted"] and info["fresh"] and info["restart_count"] == 2
    assert len(plan.envs) == 3 and plan.envs[0].closed.is_set() and plan.envs[1].closed.is_set()


def test_gives_up_after_max_restarts_in_a_row():
    plan = Plan(crash_resets={1, 2, 3})
    env = RestartOnCrash(factory(plan), max_restarts=2)
    with pytest.raises(EnvRestartError, match="3 times in a row") as info:
        env.reset()
    assert isinstance(info.value.__cause__, ConnectionError)
    # zero restarts allowed: the first crash gives up
    env = RestartOnCrash(factory(Plan(crash_steps={1})), max_restarts=0)
    env.reset()
    with pytest.raises(EnvRestartError, match="max_restarts=0"):
        env.step(0)


def test_successful_steps_reset_the_count():
    plan = Plan(crash_steps={2, 4, 6, 8})
    env = RestartOnCrash(factory(plan), max_restarts=1)
    env.reset()
    restarts = 0
    for _ in range(10):
        *_, truncated, info = env.step(0)
        if info.get("env_restarted"):
            restarts += 1
            env.reset()
        elif truncated:
            env.reset()
    assert restarts == 4 == env.restart_count and env.consecutive_failures == 0


def test_failed_builds_count_and_are_retried():
    plan = Plan(crash_steps={1}, fail_builds={2})
    env = RestartOnCrash(factory(plan), max_restarts=2)
    env.reset()
    assert env.step(0)[4]["env_restarted"]
    assert plan.builds == 3 and env.restart_count == 2 and len(plan.envs) == 2
    plan = Plan(crash_steps={1}, fail_builds={2, 3})
    env = RestartOnCrash(factory(plan), max_restarts=2)
    env.reset()
    with pytest.raises(EnvRestartError, match="env_fn"):
        env.step(0)


def test_other_exceptions_propagate():
    env = RestartOnCrash(factory(Plan(crash_steps={1})), catch=(ConnectionError,))
    env.reset()
    with pytest.raises(RuntimeError, match="step 1 crashed"):
        env.step(0)


def test_hanging_step_times_out():
    plan = Plan(hang_steps={2})
    env = RestartOnCrash(factory(plan), max_restarts=1, step_timeout=0.3)
    env.reset()
    env.step(0)
    start = time.monotonic()
    *_, truncated, info = env.step(0)
    assert time.monotonic() - start < 5.0
    assert truncated and info["env_restarted"] and "EnvTimeoutError" in info["env_error"]
    assert plan.envs[0].closed.is_set()  # closing the hung env is what unblocks its call
    env.reset()
    assert env.step(0)[0][0] == 1.0
    # every call of one env instance runs on that instance's helper thread, never on ours
    assert len(plan.envs[1].thread_ids) == 1 and threading.get_ident() not in plan.envs[1].thread_ids
    env.close()


def test_hanging_reset_times_out():
    class SlowReset(CrashyEnv):
        def reset(self, *, seed=None, options=None):
            if len(self.plan.envs) == 1:
                self.closed.wait(10.0)
            return super().reset(seed=seed, options=options)

    plan = Plan()

    def make():
        env = SlowReset(plan)
        plan.envs.append(env)
        return env

    env = RestartOnCrash(make, max_restarts=1, reset_timeout=0.3)
    _, info = env.reset()
    assert info["env_restarted"] and len(plan.envs) == 2 and plan.envs[0].closed.is_set()


def test_spaces_must_match_and_arguments():
    sizes = iter([1, 2])
    env = RestartOnCrash(lambda: CrashyEnv(Plan(crash_steps={1}), obs_dim=next(sizes)))
    env.reset()
    with pytest.raises(EnvRestartError, match="different spaces"):
        env.step(0)
    with pytest.raises(ValueError, match="max_restarts"):
        RestartOnCrash(factory(Plan()), max_restarts=-1)
    with pytest.raises(ValueError, match="step_timeout"):
        RestartOnCrash(factory(Plan()), step_timeout=0)
    with pytest.raises(TypeError, match="gymnasium Env"):
        RestartOnCrash(lambda: object())
    assert issubclass(EnvTimeoutError, TimeoutError)


class CrashingToy(HybridTargetEnv):
    """The toy hybrid task, crashing on planned global step numbers."""

    def __init__(self, plan: Plan):
        super().__init__(episode_length=8)
        self.plan = plan

    def step(self, action):
        self.plan.steps += 1
        if self.plan.steps in self.plan.crash_steps:
            raise RuntimeError("Minecraft crashed")
        return super().step(action)


def test_training_goes_on_through_crashes():
    plan = Plan(crash_steps={30, 31, 100})  # two in a row (the second on the fresh env), then another
    env = HybridActionWrapper(RestartOnCrash(lambda: CrashingToy(plan), max_restarts=2))
    model = PPO(BranchingPolicy, env, n_steps=64, batch_size=32, n_epochs=2, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(192)
    inner = env.env
    assert isinstance(inner, RestartOnCrash) and inner.restart_count == 3
    assert model.num_timesteps >= 192
    assert any(not np.allclose(b.numpy(), p.detach().numpy()) for b, p in zip(before, model.policy.parameters(), strict=True))


class HybridSpaceEnv(gym.Env):
    """Actions in a given HybridBox; crashes on its first step."""

    def __init__(self, action_space):
        self.observation_space = spaces.Box(-1, 1, (1,), np.float32)
        self.action_space = action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        raise RuntimeError("the game crashed")


def test_a_re_created_env_with_one_more_continuous_coordinate_is_refused():
    # these two HybridBoxes once compared equal (broadcasting allclose), so the check let the new env through
    boxes = iter([HybridBox([3, 2], [-1.0], [1.0]), HybridBox([3, 2], [-1.0, -1.0], [1.0, 1.0])])
    env = RestartOnCrash(lambda: HybridSpaceEnv(next(boxes)), max_restarts=1)
    env.reset()
    with pytest.raises(EnvRestartError, match=r"different spaces .*HybridBox\(nvec=\[3, 2\], low=\[-1.0, -1.0\]"):
        env.step(np.zeros(3, np.float32))
