"""
``RayVecEnv`` on a real Ray cluster: actors and their processes, learning as from ``DummyVecEnv``, faults (a killed
actor process, a hung step, ``max_restarts`` exhausted, a dead actor at ``reset``), Monitor files across restarts,
a ``ray start --head`` cluster joined with ``address="auto"``, and ``python -m sb3_branching train --vec-env ray``.

Tests marked ``ray`` start Ray and run inside a private network namespace (``tests/test_ray_namespace.py``);
the argument checks run anywhere.
"""

from __future__ import annotations

import copy
import csv
import functools
import json
import os
import signal
import subprocess
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from ray_helpers import CLUSTERS, on_local_ray, ray_local, ray_marks, wait_until_gone  # noqa: F401  (ray_local: a fixture)
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv
from toy_helpers import make_toy, random_return

from sb3_branching import (
    BDQ,
    ActorRestartError,
    BranchingPolicy,
    DiscretizeActions,
    EnvRestartError,
    HybridActionWrapper,
    RayVecEnv,
)
from sb3_branching.envs.toy import HybridTargetEnv

TOY = "sb3_branching/HybridTarget-v0"
EPISODE = 8  # HybridTargetEnv's episode length


# --- envs (module level: the actors import them by name) ----------------------------------------------------------
class Faulty(gym.Wrapper):
    """
    The wrapped env, with faults: ``hang_flag`` (a file) makes one step hang for 10 minutes (the file is removed
    first, so the replacement does not hang); ``die`` kills the process at every step; ``hang_always`` makes every
    step hang; ``error`` makes every step raise ``ValueError``.
    """

    def __init__(self, env: gym.Env, hang_flag: str | None = None, die=False, hang_always=False, error=False):
        super().__init__(env)
        self.hang_flag, self.die, self.hang_always, self.error = hang_flag, die, hang_always, error

    def step(self, action: Any) -> Any:
        if self.hang_always or (self.hang_flag is not None and os.path.exists(self.hang_flag)):
            if self.hang_flag is not None:
                os.remove(self.hang_flag)
            time.sleep(600)
        if self.die:
            os.kill(os.getpid(), signal.SIGKILL)
        if self.error:
            raise ValueError("the env rejects this action")
        return self.env.step(action)

    def pid(self) -> int:
        return os.getpid()


def toy_env(rank: int = 0, monitor_dir: str | None = None, bins: int | None = None, **faults: Any) -> gym.Env:
    """The vector toy task (Monitor file ``<monitor_dir>/<rank>.monitor.csv``), optionally with faults."""
    inner: gym.Env = Faulty(HybridTargetEnv(), **faults)
    filename = None if monitor_dir is None else os.path.join(monitor_dir, str(rank))
    env: gym.Env = HybridActionWrapper(Monitor(inner, filename))
    return env if bins is None else DiscretizeActions(env, bins=bins)


def failing_env() -> gym.Env:
    raise RuntimeError("no Minecraft on this node")


def _fns(n: int, **kwargs: Any) -> list[Any]:
    return [functools.partial(toy_env, i, **kwargs) for i in range(n)]


def _monitor_rows(path: str) -> tuple[dict, list[dict[str, str]]]:
    with open(path) as fh:
        header = json.loads(fh.readline()[1:])
        return header, list(csv.DictReader(fh))


# --- arguments (no Ray needed) ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(envs_per_actor=0), "envs_per_actor must be an integer >= 1, got 0"),
        (dict(envs_per_actor=1.5), "envs_per_actor must be an integer >= 1, got 1.5"),
        (dict(max_restarts=-1), "max_restarts must be an integer >= 0, got -1"),
        (dict(step_timeout=0), "step_timeout must be a positive number of seconds or None, got 0"),
        (dict(reset_timeout=-2.0), "reset_timeout must be a positive number of seconds or None, got -2.0"),
        (dict(close_timeout=-1), "close_timeout must be >= 0 seconds, got -1"),
        (dict(actor_options="num_cpus=1"), "actor_options must be a dict of Ray actor options, got 'num_cpus=1'"),
        (dict(actor_options={"max_restarts": 2}), r"actor_options \['max_restarts'\]: RayVecEnv replaces failed"),
        (dict(transport="tcp"), r"transport must be one of \['socket', 'ray'\], got 'tcp'"),
        (dict(start_timeout=0), "start_timeout must be a positive number of seconds or None, got 0"),
        (dict(call_timeout="1"), "call_timeout must be a positive number of seconds or None, got '1'"),
        (dict(connect_timeout=True), "connect_timeout must be a positive number of seconds or None, got True"),
        (dict(actor_options={"num_cpus": "one"}), "The type of keyword 'num_cpus' must be"),
        (dict(actor_options={"bogus": 1}), "Invalid option keyword bogus for actors"),
    ],
)
def test_bad_arguments_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RayVecEnv(_fns(2), **kwargs)


def test_without_ray_installed_the_error_says_how_to_get_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` meets where the package is missing
    with pytest.raises(ImportError, match=r"RayVecEnv needs Ray: pip install 'sb3-branching\[ray\]'"):
        RayVecEnv(_fns(1))


def test_no_env_factories_is_an_error():
    with pytest.raises(ValueError, match="at least one env factory"):
        RayVecEnv([])


# --- actors ---------------------------------------------------------------------------------------------------------
@on_local_ray
def test_actors_host_consecutive_envs_in_one_process_and_return_writable_arrays():
    venv = RayVecEnv(_fns(5), envs_per_actor=2)
    try:
        actors = venv.actors
        assert [a.envs for a in actors] == [range(0, 2), range(2, 4), range(4, 5)]
        assert venv.env_method("pid") == [actors[0].pid] * 2 + [actors[1].pid] * 2 + [actors[2].pid]
        assert len({a.pid for a in actors}) == 3 and os.getpid() not in {a.pid for a in actors}
        assert all(a.node_ip == "127.0.0.1" and a.restarts == 0 for a in actors)
        obs = venv.reset()
        assert isinstance(obs, np.ndarray) and obs.shape == (5, 5) and obs.dtype == np.float32 and obs.flags.writeable
        obs, rewards, dones, infos = venv.step(np.stack([venv.action_space.sample() for _ in range(5)]))
        assert obs.flags.writeable and rewards.shape == (5,) and dones.dtype == bool and len(infos) == 5
    finally:
        venv.close()


@on_local_ray
def test_close_releases_every_actor():
    venv = RayVecEnv(_fns(3))
    pids = [a.pid for a in venv.actors]
    venv.reset()
    venv.close()
    venv.close()
    assert wait_until_gone(pids) == []


@on_local_ray
def test_an_env_that_fails_to_build_names_its_actor():
    with pytest.raises(
        ActorRestartError,
        match=r"(?s)RayVecEnv actor 1 \(envs 1-1\) could not be started \(1 times in a row \(max_restarts=0\)\): "
        r"ActorDiedError: .*no Minecraft on this node",
    ):
        RayVecEnv([functools.partial(toy_env, 0), failing_env], max_restarts=0)


@on_local_ray
def test_an_env_exception_propagates_and_is_no_restart():
    venv = RayVecEnv([functools.partial(toy_env, 0), functools.partial(toy_env, 1, error=True)])
    try:
        venv.reset()
        with pytest.raises(ValueError, match="the env rejects this action"):
            venv.step(np.stack([venv.action_space.sample() for _ in range(2)]))
        assert [a.restarts for a in venv.actors] == [0, 0]
        with pytest.raises(AttributeError, match="no_such_attribute"):
            venv.get_attr("no_such_attribute")
        # every actor's reply was read, so the next answers are this call's
        assert venv.env_method("pid") == [a.pid for a in venv.actors]
    finally:
        venv.close()


def switches_env() -> gym.Env:
    """Switches-v0 (invalid choices, ``action_masks()``), its levels bound to their switch."""
    from sb3_branching.envs.parameterised import SwitchesEnv

    return HybridActionWrapper(SwitchesEnv(), bind={f"0.{i}": [None, f"1.{i}"] for i in range(3)})


@on_local_ray
def test_masks_are_asked_for_on_the_actors_and_bppo_keeps_to_them():
    """``has_attr`` is answered by the actors (the env's bound method is never pickled back); BPPO reads the masks."""
    from sb3_branching import BPPO

    venv = RayVecEnv([switches_env, switches_env])
    try:
        assert venv.has_attr("action_masks") and not venv.has_attr("no_such_attribute")
        venv.reset()
        masks = np.stack(venv.env_method("action_masks"))
        assert masks.shape == (2, 6) and masks.dtype == bool
        model = BPPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0).learn(256)
        stored = model.rollout_buffer.action_masks.reshape(-1, 6)
        taken = model.rollout_buffer.actions.reshape(-1, 6)[:, :3].astype(np.int64)
        for masks_row, switches_row in zip(stored, taken):
            assert all(masks_row[2 * i + s] for i, s in enumerate(switches_row))
    finally:
        venv.close()


@on_local_ray
def test_ray_calls_transport_gives_the_same_trajectories_and_survives_a_kill():
    """transport="ray" (every command a Ray actor call): DummyVecEnv's trajectories; a killed actor is replaced."""
    reference, venv = DummyVecEnv(_fns(4)), RayVecEnv(_fns(4), envs_per_actor=2, transport="ray")
    try:
        for vec in (reference, venv):
            vec.seed(3)
        assert np.array_equal(reference.reset(), venv.reset())
        space = venv.action_space
        space.seed(0)
        for _ in range(12):
            actions = np.stack([space.sample() for _ in range(4)])
            expected, got = reference.step(actions), venv.step(actions)
            for e, g in zip(expected[:3], got[:3]):
                np.testing.assert_array_equal(e, np.asarray(g, dtype=e.dtype))
            assert [sorted(info) for info in expected[3]] == [sorted(info) for info in got[3]]
        os.kill(venv.actors[1].pid, signal.SIGKILL)
        _, rewards, dones, infos = venv.step(np.stack([space.sample() for _ in range(4)]))
        assert [bool(info.get("env_restarted")) for info in infos] == [False, False, True, True]
        assert dones[2:].all() and not rewards[2:].any() and venv.actors[1].restarts == 1
    finally:
        venv.close()


# --- learning -------------------------------------------------------------------------------------------------------
def _ppo_return(venv: Any) -> float:
    model = PPO(BranchingPolicy, venv, n_steps=64, batch_size=64, learning_rate=1e-3, seed=0)
    model.learn(6144)
    mean, _ = evaluate_policy(model, make_toy(), n_eval_episodes=30, deterministic=True)
    return float(mean)


@on_local_ray
def test_ppo_branching_policy_learns_from_ray_as_from_dummy():
    baseline = random_return(make_toy())
    from_dummy = _ppo_return(DummyVecEnv(_fns(4)))
    venv = RayVecEnv(_fns(4), envs_per_actor=2)
    try:
        from_ray = _ppo_return(venv)
    finally:
        venv.close()
    # random ~ 1.33 per step x 8 steps ~ 10.7, optimum 24; the same seeds give the same rollouts, hence the same model
    assert from_ray > baseline + 6.0, (baseline, from_ray)
    assert from_ray == pytest.approx(from_dummy, abs=0.5), (from_dummy, from_ray)


def _bdq_return(venv: Any) -> float:
    model = BDQ("MlpPolicy", venv, learning_starts=200, train_freq=1, target_update_interval=250,
                exploration_fraction=0.3, buffer_size=5000, seed=0)  # fmt: skip
    model.learn(2500)
    eval_env = DummyVecEnv([functools.partial(toy_env, bins=5)])
    eval_env.seed(123)  # the same evaluation episodes for both models
    mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=30, deterministic=True)
    return float(mean)


@on_local_ray
def test_bdq_learns_from_ray_as_from_dummy():
    baseline = random_return(toy_env(bins=5))
    from_dummy = _bdq_return(DummyVecEnv(_fns(2, bins=5)))
    venv = RayVecEnv(_fns(2, bins=5), envs_per_actor=1)
    try:
        from_ray = _bdq_return(venv)
    finally:
        venv.close()
    assert from_ray > baseline + 8.0, (baseline, from_ray)
    # same env seeds -> the same transitions -> the same model, scored on the same seeded evaluation episodes
    assert from_ray == pytest.approx(from_dummy, abs=1e-6), (from_dummy, from_ray)


# --- faults ---------------------------------------------------------------------------------------------------------
class FaultInjector(BaseCallback):
    """Records every step; kills actor 0's process (by the pid the actor reported) after step ``kill_at`` and makes
    env 2's next step hang (its flag file) after step ``hang_at``."""

    def __init__(self, venv: RayVecEnv, kill_at: int, hang_at: int, flag: str, monitor_file: str):
        super().__init__()
        self.venv, self.kill_at, self.hang_at, self.flag, self.monitor_file = venv, kill_at, hang_at, flag, monitor_file
        self.steps: list[dict[str, Any]] = []
        self.killed_pid = -1
        self.monitor_before_kill = ""

    def _on_step(self) -> bool:
        # copies: PPO adds the bootstrapped value of truncated episodes to its rewards array after this call
        self.steps.append({key: copy.deepcopy(self.locals[key]) for key in ("new_obs", "rewards", "dones", "infos")})
        if len(self.steps) == self.kill_at:
            with open(self.monitor_file) as fh:
                self.monitor_before_kill = fh.read()
            self.killed_pid = self.venv.actors[0].pid
            os.kill(self.killed_pid, signal.SIGKILL)
        if len(self.steps) == self.hang_at:
            open(self.flag, "w").close()
        return True


@ray_marks
@pytest.mark.parametrize("cluster", ["ray.init", "ray start --head"])
def test_killed_and_hung_actors_are_replaced_while_training(cluster, tmp_path, request):
    address = None
    if cluster == "ray.init":
        request.getfixturevalue("ray_local")
    else:
        CLUSTERS.head()  # this process is not connected: RayVecEnv joins the head itself
        address = "auto"
    flag, monitor_dir = str(tmp_path / "hang-env-2"), str(tmp_path / "monitor")
    fns = [functools.partial(toy_env, i, monitor_dir=monitor_dir, hang_flag=flag if i == 2 else None) for i in range(4)]
    venv = RayVecEnv(fns, envs_per_actor=2, address=address, step_timeout=3.0, max_restarts=1)
    try:
        pids = [a.pid for a in venv.actors]
        model = PPO(BranchingPolicy, venv, n_steps=32, batch_size=64, seed=0)
        injector = FaultInjector(venv, kill_at=10, hang_at=40, flag=flag, monitor_file=f"{monitor_dir}/0.monitor.csv")
        model.learn(3 * 32 * 4, callback=injector)
        assert model.num_timesteps == 384 and len(injector.steps) == 96  # training went on
        assert [a.restarts for a in venv.actors] == [1, 1]
        assert all(a.pid != old for a, old in zip(venv.actors, pids))
        assert wait_until_gone([injector.killed_pid]) == []
    finally:
        venv.close()
    restarted = {
        (t, i) for t, step in enumerate(injector.steps, 1) for i, info in enumerate(step["infos"]) if info.get("env_restarted")
    }
    assert restarted == {(11, 0), (11, 1), (41, 2), (41, 3)}  # the step after the kill; the hung step
    for t, i in restarted:
        step, info = injector.steps[t - 1], injector.steps[t - 1]["infos"][i]
        assert step["dones"][i] and step["rewards"][i] == 0.0 and info["TimeLimit.truncated"]
        assert np.array_equal(info["terminal_observation"], injector.steps[t - 2]["new_obs"][i])  # the last one seen
        assert ("did not return within 3.0 s" in info["env_error"]) == (t == 41)
    # no spliced episode: every finished episode has the task's length, in the statistics and in the Monitor files
    assert {e["l"] for e in model.ep_info_buffer} == {EPISODE}
    for i in range(4):
        _, rows = _monitor_rows(f"{monitor_dir}/{i}.monitor.csv")
        assert {int(r["l"]) for r in rows} == {EPISODE}
        restart_step = 11 if i < 2 else 41
        # episodes before the restart end at 8, 16, ...; after it, every 8 steps from the restart step
        assert len(rows) == (restart_step - 1) // EPISODE + (96 - restart_step) // EPISODE, (i, len(rows))
        assert [float(r["t"]) for r in rows] == sorted(float(r["t"]) for r in rows)
    # the file of the killed env kept what it had before the kill (its header, t_start and rows)
    with open(f"{monitor_dir}/0.monitor.csv") as fh:
        assert fh.read().startswith(injector.monitor_before_kill) and injector.monitor_before_kill.count("\n") == 3


@on_local_ray
def test_max_restarts_exhausted_names_the_actor_and_the_last_cause():
    venv = RayVecEnv([functools.partial(toy_env, 0), functools.partial(toy_env, 1, die=True)], max_restarts=2)
    try:
        venv.reset()
        actions = np.stack([venv.action_space.sample() for _ in range(2)])
        for _ in range(2):
            _, rewards, dones, infos = venv.step(actions)
            assert infos[1]["env_restarted"] and dones[1] and rewards[1] == 0.0
            assert not infos[0].get("env_restarted")
        with pytest.raises(ActorRestartError) as caught:
            venv.step(actions)
        message = str(caught.value)
        assert message.startswith("RayVecEnv actor 1 (envs 1-1, pid ") and " on 127.0.0.1)" in message
        assert "failed 3 times in a row (max_restarts=2); last cause, in step: ActorDiedError" in message
        assert isinstance(caught.value, EnvRestartError)
    finally:
        venv.close()


@on_local_ray
def test_a_step_that_keeps_hanging_gives_the_clear_error():
    venv = RayVecEnv([functools.partial(toy_env, 0, hang_always=True)], step_timeout=0.5, max_restarts=0)
    try:
        venv.reset()
        start = time.monotonic()
        with pytest.raises(ActorRestartError, match=r"failed 1 times in a row \(max_restarts=0\); .*within 0.5 s"):
            venv.step(np.stack([venv.action_space.sample()]))
        assert time.monotonic() - start < 30
    finally:
        venv.close()


@on_local_ray
def test_a_reset_on_a_dead_actor_is_retried_with_its_seeds():
    venv = RayVecEnv(_fns(4), envs_per_actor=2)
    try:
        venv.seed(5)
        first = venv.reset()
        dead = venv.actors[1].pid
        os.kill(dead, signal.SIGKILL)
        assert wait_until_gone([dead]) == []
        venv.seed(5)
        again = venv.reset()
        assert np.array_equal(first, again)
        assert [info.get("env_restarted", False) for info in venv.reset_infos] == [False, False, True, True]
        assert [a.restarts for a in venv.actors] == [0, 1]
    finally:
        venv.close()


# --- the CLI --------------------------------------------------------------------------------------------------------
@ray_marks
def test_train_with_vec_env_ray_on_a_head_cluster(tmp_path):
    """``RAY_ADDRESS`` (the head started with ``ray start --head``), ``--vec-env ray --n-envs 4 --envs-per-actor 2``:
    the actors write each env's Monitor file into the run folder, the model is saved."""
    cmd = [sys.executable, "-m", "sb3_branching", "train", "--algo", "ppo", "--env", TOY, "-n", "512", "--seed", "0",
           "--eval-freq", "-1", "-f", "logs", "-params", "n_steps:64", "--vec-env", "ray", "--n-envs", "4",
           "--envs-per-actor", "2"]  # fmt: skip
    env = {**os.environ, "RAY_ADDRESS": CLUSTERS.head(), "OMP_NUM_THREADS": "1"}
    out = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "RayVecEnv: 2 actors x 2 envs (4 envs;" in out.stdout
    run = tmp_path / "logs" / "ppo" / "sb3_branching-HybridTarget-v0_1"
    assert (run / "sb3_branching-HybridTarget-v0.zip").is_file()
    for i in range(4):
        _, rows = _monitor_rows(str(run / f"{i}.monitor.csv"))
        assert len(rows) == 512 // 4 // EPISODE and {int(r["l"]) for r in rows} == {EPISODE}
