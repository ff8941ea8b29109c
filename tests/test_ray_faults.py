"""
``RayVecEnv`` faults of issue 32 on a real (local) Ray cluster: silent peers at the rendezvous port, results that do
not pickle, deterministic seeds after a restart, observations of the wrong shape, a replacement whose factory fails
after its ``Monitor`` opened the log, hung attribute calls, slow and failed first starts.

Marked ``ray``: they run inside a private network namespace (``tests/test_ray_namespace.py``).
"""

from __future__ import annotations

import functools
import os
import signal
import socket
import threading
import time
from multiprocessing.connection import Connection, answer_challenge
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from ray_helpers import on_local_ray, ray_local  # noqa: F401  (ray_local: a fixture)
from stable_baselines3.common.monitor import Monitor
from test_ray_vec_env import _monitor_rows, toy_env

from sb3_branching import RayVecEnv
from sb3_branching.common.vec_env.ray_actor import NotSentError, ObservationShapeError
from sb3_branching.common.vec_env.ray_channels import HANDSHAKE_TIMEOUT
from sb3_branching.envs.toy import HybridTargetEnv


# --- envs (module level: the actors import them by name) ----------------------------------------------------------
class Odd(gym.Wrapper):
    """Step ``at`` gives an ``info`` that does not pickle (``lock``) or an observation one element short (``short``)."""

    def __init__(self, env: gym.Env, at: int, what: str):
        super().__init__(env)
        self.at, self.what, self.t = at, what, 0

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        if self.t == self.at and self.what == "lock":
            info = {**info, "lock": threading.Lock()}
        if self.t == self.at and self.what == "short":
            obs = obs[:-1]
        return obs, reward, terminated, truncated, info

    def hang(self) -> None:
        time.sleep(600)


def odd_env(at: int, what: str) -> gym.Env:
    return Odd(toy_env(), at, what)


def wide_env() -> gym.Env:
    """The toy task with one more observation entry than the others."""

    class Wide(gym.ObservationWrapper):
        def __init__(self, env: gym.Env):
            super().__init__(env)
            self.observation_space = spaces.Box(-np.inf, np.inf, (6,), np.float32)

        def observation(self, observation: Any) -> Any:
            return np.append(observation, np.float32(0))

    return Wide(toy_env())


def flaky_env(flag: str, monitor_file: str | None = None, delay: float = 0.0) -> gym.Env:
    """The toy task (``Monitor`` at ``monitor_file``), built after ``delay`` seconds; while ``flag`` exists the
    factory removes it and raises, after the ``Monitor`` was created (which truncates its file)."""
    time.sleep(delay)
    env = Monitor(HybridTargetEnv(), monitor_file)
    if os.path.exists(flag):
        os.remove(flag)
        raise RuntimeError("the engine did not come up")
    from sb3_branching import HybridActionWrapper

    return HybridActionWrapper(env)


def _actions(venv: RayVecEnv, seed: int = 0) -> np.ndarray:
    space = venv.action_space
    space.seed(seed)
    return np.stack([space.sample() for _ in range(venv.num_envs)])


# --- 1. the rendezvous port -------------------------------------------------------------------------------------
@on_local_ray
def test_silent_peers_and_wrong_keys_at_the_rendezvous_do_not_delay_a_restart():
    venv = RayVecEnv([toy_env])
    silent = []
    try:
        venv.reset()
        address = venv._rendezvous.address
        silent = [socket.create_connection(address) for _ in range(3)]  # connect, then say nothing
        intruder = Connection(socket.create_connection(address).detach())
        with pytest.raises(Exception):  # noqa: B017  (AuthenticationError or a closed connection)
            answer_challenge(intruder, b"not the key")
            intruder.recv()
        intruder.close()
        os.kill(venv.actors[0].pid, signal.SIGKILL)
        start = time.monotonic()
        _, _, dones, infos = venv.step(_actions(venv))
        took = time.monotonic() - start
        assert infos[0]["env_restarted"] and dones[0] and venv.actors[0].restarts == 1
        # not serialised behind the silent peers (3 x 30 s before, plus the restart itself: 10-25 s here)
        assert took < 2 * HANDSHAKE_TIMEOUT, took
    finally:
        for sock in silent:
            sock.close()
        venv.close()


# --- 2. results that do not pickle --------------------------------------------------------------------------------
@pytest.mark.slow  # 25-110 s on a loaded 2-core machine (Ray worker start-ups)
@on_local_ray
def test_an_info_that_does_not_pickle_raises_naming_the_env_and_is_no_restart():
    venv = RayVecEnv([toy_env, functools.partial(odd_env, 2, "lock")], envs_per_actor=1)
    try:
        venv.reset()
        venv.step(_actions(venv))
        with pytest.raises(NotSentError) as caught:
            venv.step(_actions(venv))
        message = str(caught.value)
        assert message.startswith("RayVecEnv actor 1 (envs 1-1, pid "), message
        assert "env 1's step() observation or info could not be sent to the learner (it does not pickle)" in message
        assert "lock" in message and caught.value.env == 1
        assert [a.restarts for a in venv.actors] == [0, 0]
        venv.step(_actions(venv))  # the actor is still up and its connection in step
    finally:
        venv.close()


# --- 3. seeds after a restart -------------------------------------------------------------------------------------
def _after_a_kill(seed: int) -> np.ndarray:
    venv = RayVecEnv([toy_env, toy_env], envs_per_actor=1)
    try:
        venv.seed(seed)
        venv.reset()
        for _ in range(3):
            venv.step(_actions(venv))
        os.kill(venv.actors[1].pid, signal.SIGKILL)
        obs, _, _, infos = venv.step(_actions(venv))
        assert infos[1]["env_restarted"] and not infos[0].get("env_restarted")
        return obs
    finally:
        venv.close()


@pytest.mark.slow  # 25-110 s on a loaded 2-core machine (Ray worker start-ups)
@on_local_ray
def test_a_replacement_is_reset_with_the_documented_seed_so_runs_repeat():
    first, second = _after_a_kill(7), _after_a_kill(7)
    np.testing.assert_array_equal(first, second)
    # the rule: env i after its actor's k-th restart is reset with seed + i + 1000 * k
    expected, _ = toy_env().reset(seed=7 + 1 + 1000 * 1)
    np.testing.assert_array_equal(first[1], expected)


# --- 4. observation shapes ----------------------------------------------------------------------------------------
@on_local_ray
def test_an_observation_of_the_wrong_shape_names_the_env_and_both_shapes():
    venv = RayVecEnv([toy_env, functools.partial(odd_env, 1, "short")], envs_per_actor=2)
    try:
        venv.reset()
        with pytest.raises(ObservationShapeError, match=r"actor 0 \(envs 0-1, .*\): env 1: step\(\) returned an "
                           r"observation of shape \(4,\), expected \(5,\)"):  # fmt: skip
            venv.step(_actions(venv))
    finally:
        venv.close()


@pytest.mark.slow  # 25-110 s on a loaded 2-core machine (Ray worker start-ups)
@on_local_ray
def test_actors_whose_observations_disagree_are_named():
    venv = RayVecEnv([toy_env, wide_env], envs_per_actor=1)
    try:
        with pytest.raises(ObservationShapeError, match=r"actor 1 \(envs 1-1, .*\) returned observations of shape "
                           r"\(1, 6\), expected \(1, 5\)"):  # fmt: skip
            venv.reset()
    finally:
        venv.close()


# --- 5. Monitor rows when a replacement's factory fails -------------------------------------------------------------
@pytest.mark.slow  # 25-110 s on a loaded 2-core machine (Ray worker start-ups)
@on_local_ray
def test_monitor_rows_survive_a_replacement_whose_factory_fails_after_creating_its_monitor(tmp_path):
    flag, log = str(tmp_path / "fail-once"), str(tmp_path / "0")
    venv = RayVecEnv([functools.partial(flaky_env, flag, log)], max_restarts=2)
    try:
        venv.reset()
        for _ in range(16):  # two episodes of 8 steps
            venv.step(_actions(venv))
        assert len(_monitor_rows(log + ".monitor.csv")[1]) == 2
        open(flag, "w").close()  # the next factory call fails, after Monitor(...) truncated the file
        os.kill(venv.actors[0].pid, signal.SIGKILL)
        _, _, _, infos = venv.step(_actions(venv))
        assert infos[0]["env_restarted"] and venv.actors[0].restarts == 2 and not os.path.exists(flag)
        for _ in range(8):
            venv.step(_actions(venv))
    finally:
        venv.close()
    _, rows = _monitor_rows(log + ".monitor.csv")
    assert len(rows) == 3 and {int(r["l"]) for r in rows} == {8}  # the two rows from before, one after


# --- 7. attribute calls have a deadline ---------------------------------------------------------------------------
@pytest.mark.slow  # 25-110 s on a loaded 2-core machine (Ray worker start-ups)
@on_local_ray
def test_a_hung_env_method_times_out_and_its_actor_is_replaced_at_the_next_step():
    venv = RayVecEnv([toy_env, functools.partial(odd_env, 0, "")], envs_per_actor=1, call_timeout=1.0)
    try:
        venv.reset()
        start = time.monotonic()
        with pytest.raises(RuntimeError, match=r"actor 1 .* did not answer env_method \(EnvTimeoutError: "
                           r"env_method did not return within 1.0 s\); it is replaced at the next step"):  # fmt: skip
            venv.env_method("hang", indices=[1])
        assert time.monotonic() - start < 10
        _, _, dones, infos = venv.step(_actions(venv))
        assert infos[1]["env_restarted"] and dones[1] and not infos[0].get("env_restarted")
        assert [a.restarts for a in venv.actors] == [0, 1]
        # the replacement answers (the late reply of the hung actor is never read)
        assert venv.env_method("pid") == [a.pid for a in venv.actors]
    finally:
        venv.close()


# --- 8. start-up --------------------------------------------------------------------------------------------------
@pytest.mark.slow  # 25-110 s on a loaded 2-core machine (Ray worker start-ups)
@on_local_ray
def test_a_slow_start_is_bounded_by_start_timeout_not_reset_timeout(tmp_path):
    venv = RayVecEnv([functools.partial(flaky_env, str(tmp_path / "no-flag"), delay=3.0)], reset_timeout=1.0)
    try:
        assert venv.reset().shape == (1, 5) and venv.actors[0].restarts == 0
    finally:
        venv.close()


@pytest.mark.slow  # 25-110 s on a loaded 2-core machine (Ray worker start-ups)
@on_local_ray
def test_a_failed_first_start_is_retried_like_a_restart(tmp_path):
    flag = str(tmp_path / "fail-once")
    open(flag, "w").close()
    venv = RayVecEnv([functools.partial(flaky_env, flag)], max_restarts=1)
    try:
        assert venv.actors[0].restarts == 1 and not os.path.exists(flag)
        assert venv.reset().shape == (1, 5)
    finally:
        venv.close()
