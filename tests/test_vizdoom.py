"""ViZDoom hybrid-action tasks: spaces, seeding, rewards, the scripted expert, SB3 training and vectorisation."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from collections import OrderedDict
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import sb3_branching  # noqa: F401  (registers the ids)
from sb3_branching import BranchingPolicy, HybridActionWrapper
from sb3_branching.envs.action_layout import action_keys, native_action_space
from sb3_branching.envs.vizdoom import (
    DoomAttackEnv,
    DoomAttackExpert,
    DoomChopEnv,
    DoomNavigateEnv,
    DoomNavigateExpert,
    noop_action,
)

#: the Doom tasks' native action keys: the thesis order without MineRL's ``place``
DOOM_KEYS = ("forward", "back", "left", "right", "attack", "jump", "sneak", "sprint", "direction", "sightline")

requires_vizdoom = pytest.mark.skipif(importlib.util.find_spec("vizdoom") is None, reason="vizdoom is not installed")

NAVIGATE_IDS = ["sb3_branching/DoomNavigateDense-v0", "sb3_branching/DoomNavigate-v0"]
ALL_IDS = [*NAVIGATE_IDS, "sb3_branching/DoomAttack-v0", "sb3_branching/DoomChop-v0"]


def _action(**values: Any) -> OrderedDict[str, Any]:
    action = noop_action()
    for key, value in values.items():
        action[key] = np.array([value], np.float32) if key in ("direction", "sightline") else int(value)
    return action


def _vizdoom_children() -> set[int]:
    """Pids of this process' child ``vizdoom`` engine processes."""
    pids = set()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            with open(f"/proc/{pid}/comm") as f:
                comm = f.read().strip()
        except OSError:
            continue
        if int(fields[1]) == os.getpid() and comm.startswith("vizdoom"):
            pids.add(int(pid))
    return pids


@pytest.fixture
def navigate() -> Any:
    env = DoomNavigateEnv()
    yield env
    env.close()


def test_missing_vizdoom_gives_install_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "vizdoom", None)  # makes `import vizdoom` raise ImportError
    with pytest.raises(ImportError, match="pip install vizdoom"):
        DoomNavigateEnv()
    with pytest.raises(ImportError, match="pip install vizdoom"):
        gym.make("sb3_branching/DoomAttack-v0")


def test_doom_tasks_use_the_thesis_action_layout_without_place() -> None:
    assert action_keys(has_place=False) == DOOM_KEYS
    assert action_keys(has_place=True) == (*DOOM_KEYS[:5], "place", *DOOM_KEYS[5:])
    space = native_action_space(False, turn_limit=7.0, look_limit=3.0)
    assert tuple(space.spaces) == DOOM_KEYS
    assert space["direction"] == spaces.Box(-7.0, 7.0, (1,), np.float32)
    assert space["sightline"] == spaces.Box(-3.0, 3.0, (1,), np.float32)
    assert tuple(noop_action()) == DOOM_KEYS


@requires_vizdoom
def test_doom_action_space_follows_the_turn_and_look_limits() -> None:
    env = DoomNavigateEnv(turn_limit=7.0, look_limit=3.0)  # the game starts at the first reset: nothing to close
    assert env.action_space == native_action_space(False, turn_limit=7.0, look_limit=3.0)


def test_import_does_not_need_vizdoom() -> None:
    code = "import sys; sys.modules['vizdoom'] = None; import sb3_branching.envs.vizdoom, sb3_branching.envs; print('ok')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "ok" in out.stdout


@requires_vizdoom
@pytest.mark.parametrize("env_id", ALL_IDS)
def test_spaces(env_id: str) -> None:
    env = gym.make(env_id)
    try:
        assert isinstance(env.action_space, spaces.Dict)
        assert tuple(env.action_space.spaces) == DOOM_KEYS
        for key in DOOM_KEYS[:8]:
            assert env.action_space[key] == spaces.Discrete(2)
        for key in ("direction", "sightline"):
            assert env.action_space[key] == spaces.Box(-10.0, 10.0, (1,), np.float32)
        obs_space = env.observation_space
        assert isinstance(obs_space, spaces.Dict)
        assert obs_space["pov"] == spaces.Box(0, 255, (64, 64, 3), np.uint8)
        if "Navigate" in env_id:
            assert list(obs_space) == ["pov", "vector"]
            assert obs_space["vector"].shape == (2,) and obs_space["vector"].dtype == np.float32
        else:
            assert list(obs_space) == ["pov"]
        obs, _ = env.reset(seed=0)
        assert obs_space.contains(obs)
        assert obs["pov"].std() > 1.0  # a real picture, not a blank frame
        for _ in range(5):
            obs, reward, _, _, _ = env.step(env.action_space.sample())
            assert obs_space.contains(obs)
            assert isinstance(reward, float) and np.isfinite(reward)
        wrapped = HybridActionWrapper(env)
        assert wrapped.branch_names == [*DOOM_KEYS[:8], "direction[0]", "sightline[0]"]
        assert list(wrapped.action_space.nvec) == [2] * 8
        # turn and look deltas of +-10 degrees per step, presented in [-1, 1]
        assert wrapped.action_space.continuous_high.tolist() == [1.0, 1.0]
        assert wrapped.action_space.native_high.tolist() == [10.0, 10.0]
        assert wrapped.decode(np.array([0] * 8 + [0.5, -1.0], np.float32))["direction"].tolist() == [5.0]
    finally:
        env.close()


@requires_vizdoom
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
@pytest.mark.parametrize("env_cls", [DoomNavigateEnv, DoomAttackEnv, DoomChopEnv])
def test_gymnasium_env_checker(env_cls: type) -> None:
    from gymnasium.utils.env_checker import check_env

    env = env_cls()
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


@requires_vizdoom
@pytest.mark.parametrize("env_cls", [DoomNavigateEnv, DoomAttackEnv, DoomChopEnv])
def test_deterministic_under_seed(env_cls: type) -> None:
    def rollout(env: gym.Env, seed: int) -> tuple[list[np.ndarray], list[float]]:
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        frames, rewards = [obs["pov"]], []
        for step in range(40):
            obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            frames.append(obs["pov"])
            rewards.append(reward)
            if terminated or truncated or step == 20:
                obs, _ = env.reset()  # unseeded resets continue the seeded stream
                frames.append(obs["pov"])
        return frames, rewards

    env_a, env_b = env_cls(), env_cls()
    try:
        frames_a, rewards_a = rollout(env_a, 3)
        frames_b, rewards_b = rollout(env_b, 3)
        assert rewards_a == rewards_b
        assert all(np.array_equal(a, b) for a, b in zip(frames_a, frames_b, strict=True))
        frames_c, _ = rollout(env_a, 4)
        assert not all(np.array_equal(a, b) for a, b in zip(frames_a, frames_c, strict=True))
    finally:
        env_a.close()
        env_b.close()


@requires_vizdoom
def test_random_starts(navigate: DoomNavigateEnv) -> None:
    starts = set()
    for seed in range(6):
        navigate.reset(seed=seed)
        starts.add(tuple(np.round(navigate.player_position[:2])))
    assert len(starts) >= 3
    assert navigate.goal_position is not None and navigate.goal_position[0] == pytest.approx(1040.0)


def _face_goal(env: DoomNavigateEnv) -> None:
    for _ in range(40):
        if abs(env.compass()) < 0.5:
            return
        env.step(_action(direction=np.clip(env.compass(), -10, 10)))
    raise AssertionError("could not turn toward the goal")


@requires_vizdoom
def test_compass_points_at_goal(navigate: DoomNavigateEnv) -> None:
    obs, _ = navigate.reset(seed=0)
    assert obs["vector"][0] == pytest.approx(navigate.compass() / 180.0, abs=1e-6)
    before = navigate.compass()
    navigate.step(_action(direction=5.0))  # turning right moves the goal left in the view
    assert navigate.compass() == pytest.approx(before - 5.0, abs=0.5)
    _face_goal(navigate)
    assert abs(navigate.compass()) < 0.5


@requires_vizdoom
@pytest.mark.parametrize("distance", ["euclidean", "path"])
def test_dense_reward_sign(distance: str) -> None:
    env = DoomNavigateEnv(distance=distance)
    try:
        checked = 0
        for seed in range(12):
            env.reset(seed=seed)
            _face_goal(env)
            if distance == "path":
                # walk with the expert: its steps lower the walking distance
                expert = DoomNavigateExpert(sprint=False)
                for _ in range(3):
                    pos = env.player_position.copy()
                    d = env.goal_distance()
                    _, reward, terminated, _, _ = env.step(expert(env))
                    if terminated:
                        break
                    assert reward == pytest.approx((d - env.goal_distance()) / env.distance_scale)
                    if np.hypot(*(env.player_position - pos)[:2]) > 4.0 and reward > 0:
                        checked += 1
                continue
            pos = env.player_position.copy()
            d = env.goal_distance()
            _, forward_reward, terminated, _, _ = env.step(_action(forward=1))
            if terminated or np.hypot(*(env.player_position - pos)[:2]) < 4.0:
                continue  # a wall right ahead: try another start
            assert forward_reward > 0
            assert forward_reward == pytest.approx((d - env.goal_distance()) / env.distance_scale)
            for _ in range(3):
                env.step(noop_action())  # stop
            _, back_reward, _, _, _ = env.step(_action(back=1))
            assert back_reward < 0
            checked += 1
        assert checked >= 2
    finally:
        env.close()


@requires_vizdoom
def test_sparse_reward_is_zero_until_goal() -> None:
    env = gym.make("sb3_branching/DoomNavigate-v0")
    try:
        env.reset(seed=0)
        for _ in range(10):
            _, reward, terminated, _, _ = env.step(_action(forward=1, direction=3.0))
            assert reward == 0.0 or terminated
    finally:
        env.close()


@requires_vizdoom
@pytest.mark.parametrize("dense", [True, False])
def test_terminates_on_reaching_goal(dense: bool) -> None:
    env = DoomNavigateEnv(dense=dense)
    expert = DoomNavigateExpert()
    try:
        obs, _ = env.reset(seed=1)
        d0 = env.goal_distance()
        total = 0.0
        for _ in range(525):
            obs, reward, terminated, truncated, info = env.step(expert(env))
            total += reward
            if terminated or truncated:
                break
        assert terminated and not truncated
        assert info["is_success"]
        assert env.observation_space.contains(obs)
        assert total == pytest.approx(100.0 + d0 / 32.0 if dense else 100.0)
        env.reset()  # a new episode after success
    finally:
        env.close()


@requires_vizdoom
def test_time_limit_truncates() -> None:
    env = DoomNavigateEnv(episode_timeout=40)  # 10 steps at frame skip 4
    try:
        env.reset(seed=0)
        for step in range(10):
            _, _, terminated, truncated, info = env.step(noop_action())
            assert not terminated
            assert truncated == (step == 9)
        assert not info["is_success"]
    finally:
        env.close()


@requires_vizdoom
def test_expert_success_rate() -> None:
    env = gym.make("sb3_branching/DoomNavigateDense-v0")
    expert = DoomNavigateExpert(seed=0)
    successes, returns = [], []
    try:
        env.reset(seed=123)
        for _ in range(15):
            total = 0.0
            while True:
                action = expert(env)
                assert env.action_space.contains(action)
                _, reward, terminated, truncated, info = env.step(action)
                total += reward
                if terminated or truncated:
                    break
            successes.append(info["is_success"])
            returns.append(total)
            env.reset()
    finally:
        env.close()
    assert np.mean(successes) >= 0.8
    assert np.mean(returns) > 90.0


@requires_vizdoom
@pytest.mark.slow
def test_expert_success_rate_50_episodes() -> None:
    env = DoomNavigateEnv(dense=True)
    expert = DoomNavigateExpert(seed=1)
    successes = []
    try:
        env.reset(seed=2024)
        for _ in range(50):
            while True:
                _, _, terminated, truncated, info = env.step(expert(env))
                if terminated or truncated:
                    break
            successes.append(info["is_success"])
            env.reset()
    finally:
        env.close()
    assert np.mean(successes) >= 0.9


@requires_vizdoom
def test_attack_reward_counts_kills() -> None:
    env = gym.make("sb3_branching/DoomAttack-v0")
    try:
        env.reset(seed=0)
        total, kills = 0.0, 0
        for _ in range(400):
            _, reward, terminated, truncated, info = env.step(_action(attack=1, direction=6.0))
            total += reward
            kills = info["kills"]
            if terminated or truncated:
                break
        assert total >= 1.0
        assert total == kills
    finally:
        env.close()


@requires_vizdoom
def test_attack_terminates_on_death() -> None:
    env = DoomAttackEnv(death_penalty=1.0)
    try:
        env.reset(seed=0)
        for _ in range(525):
            _, reward, terminated, truncated, _ = env.step(noop_action())  # stand still: the monsters win
            if terminated or truncated:
                break
        assert terminated and not truncated
        assert reward == -1.0
        assert env.unwrapped.game.is_player_dead()
    finally:
        env.close()


def _attack_episodes(env: gym.Env, policy: Any, n_episodes: int, seed: int) -> tuple[list[int], list[int]]:
    """Kills and attack presses of ``n_episodes`` episodes of ``policy(env)``, checking every action."""
    kills, presses = [], []
    env.reset(seed=seed)
    for episode in range(n_episodes):
        if episode:
            env.reset()
        pressed, previous = 0, 0
        while True:
            action = policy(env)
            assert env.action_space.contains(action)
            pressed += int(action["attack"])
            if isinstance(policy, DoomAttackExpert):
                assert not (action["attack"] and previous), "the expert holds attack (Doom re-fires with random spread)"
                assert abs(float(action["direction"][0])) <= env.unwrapped.turn_limit
            previous = int(action["attack"])
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        kills.append(info["kills"])
        presses.append(pressed)
    return kills, presses


@requires_vizdoom
def test_attack_expert_kills_many_more_than_random() -> None:
    env = gym.make("sb3_branching/DoomAttack-v0", expert_info=True)
    try:
        expert_kills, expert_presses = _attack_episodes(env, DoomAttackExpert(seed=0), 5, seed=0)
        env.action_space.seed(0)
        random_kills, _ = _attack_episodes(env, lambda e: e.action_space.sample(), 5, seed=1)
    finally:
        env.close()
    # measured (seed 0, 30 episodes): expert 26.0 +- 0.2 kills (all 26 bullets hit), random 2.0 +- 1.3 (max 6)
    assert np.mean(expert_kills) >= 20.0
    assert min(expert_kills) >= 15
    assert np.mean(expert_kills) >= 3.0 * max(np.mean(random_kills), 1.0)
    # one pistol shot per press, and each bullet kills on defend_the_center: few presses are wasted
    assert sum(expert_kills) >= 0.9 * sum(expert_presses)


@requires_vizdoom
def test_attack_expert_needs_expert_info() -> None:
    from sb3_branching.envs.toy import HybridTargetEnv

    env = DoomAttackEnv()  # never reset: the check comes first
    with pytest.raises(ValueError, match="expert_info=True"):
        DoomAttackExpert()(env)
    with pytest.raises(TypeError, match="DoomAttackEnv"):
        DoomAttackExpert()(HybridTargetEnv())
    env = DoomAttackEnv(expert_info=True)
    with pytest.raises(TypeError, match="reset"):
        DoomAttackExpert()(env)


@requires_vizdoom
def test_attack_expert_info_does_not_change_the_game() -> None:
    runs = []
    for expert_info in (False, True):
        env = DoomAttackEnv(expert_info=expert_info)
        env.action_space.seed(0)
        try:
            obs, _ = env.reset(seed=5)
            frames, rewards = [obs["pov"]], []
            for _ in range(60):
                obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
                frames.append(obs["pov"])
                rewards.append(reward)
                assert not (terminated or truncated)
            if expert_info:
                names = {obj.name for obj in env.objects}
                assert {"MarineChainsawVzd", "Demon"} <= names
                assert env.variable("ATTACK_READY") in (0.0, 1.0)
            else:
                assert env.objects == []
        finally:
            env.close()
        runs.append((np.stack(frames), rewards))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]


@requires_vizdoom
def test_attack_expert_deterministic_under_seed() -> None:
    runs = []
    for _ in range(2):
        env = HybridActionWrapper(gym.make("sb3_branching/DoomAttack-v0", expert_info=True))
        expert = DoomAttackExpert(noise=0.2, seed=3)
        actions, rewards = [], []
        try:
            env.reset(seed=7)
            for _ in range(150):
                action = expert(env)  # a native action, through the wrapper's base env
                actions.append(np.concatenate([np.ravel(action[key]).astype(np.float64) for key in DOOM_KEYS]))
                _, reward, terminated, truncated, _ = env.unwrapped.step(action)
                rewards.append(reward)
                if terminated or truncated:
                    break
        finally:
            env.close()
        runs.append((np.stack(actions), rewards))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]
    assert sum(runs[0][1]) >= 3.0


@requires_vizdoom
def test_configurable_frame_skip_and_resolution() -> None:
    env = DoomNavigateEnv(frame_skip=2, resolution=(320, 240), image_size=48, turn_limit=5.0, render_mode="rgb_array")
    try:
        obs, _ = env.reset(seed=0)
        assert obs["pov"].shape == (48, 48, 3)
        assert env.render().shape == (240, 320, 3)
        assert env.action_space["direction"].high[0] == 5.0
        angle = env.player_angle
        env.step(_action(direction=5.0))
        assert (angle - env.player_angle) % 360.0 == pytest.approx(5.0, abs=0.5)  # degrees per step, not per tic
        env.step(_action(direction=50.0))  # clipped to the limit
        assert (angle - env.player_angle) % 360.0 == pytest.approx(10.0, abs=0.5)
        env.step(_action(sightline=5.0))  # positive looks down
        assert env.player_pitch == pytest.approx(5.0, abs=0.5)
    finally:
        env.close()
    with pytest.raises(ValueError, match="resolution"):
        DoomNavigateEnv(resolution="RES_1X1").reset()


@requires_vizdoom
def test_close_releases_game() -> None:
    before = _vizdoom_children()
    env = DoomAttackEnv()
    env.reset(seed=0)
    game = env.game
    assert game.is_running()
    assert len(_vizdoom_children() - before) == 1
    tmpdir = env._tmpdir
    env.close()
    assert env.game is None and not game.is_running()
    assert _vizdoom_children() - before == set()
    assert tmpdir is not None and not os.path.exists(tmpdir)
    env.close()  # closing twice is fine
    env.reset(seed=0)  # and a closed env can start again
    env.step(noop_action())
    env.close()


@requires_vizdoom
@pytest.mark.parametrize("env_id", ["sb3_branching/DoomNavigateDense-v0", "sb3_branching/DoomAttack-v0"])
def test_stock_ppo_branching_policy(env_id: str) -> None:
    from stable_baselines3 import PPO

    env = HybridActionWrapper(gym.make(env_id))
    try:
        model = PPO(BranchingPolicy, env, n_steps=16, batch_size=8, n_epochs=1, seed=0, device="cpu")
        model.learn(16)
        losses = {k: v for k, v in model.logger.name_to_value.items() if k.startswith("train/")}
        assert "train/loss" in losses
        assert all(np.isfinite(v) for v in losses.values())
        obs, _ = env.reset(seed=0)
        action, _ = model.predict(obs, deterministic=True)
        assert env.action_space.contains(action)
    finally:
        env.close()


@requires_vizdoom
def test_subproc_vec_env() -> None:
    from stable_baselines3.common.vec_env import SubprocVecEnv

    def make(env_id: str) -> Any:
        return lambda: HybridActionWrapper(gym.make(env_id))

    vec_env = SubprocVecEnv([make("sb3_branching/DoomNavigateDense-v0"), make("sb3_branching/DoomNavigateDense-v0")])
    try:
        vec_env.seed(0)
        obs = vec_env.reset()
        assert obs["pov"].shape == (2, 64, 64, 3) and obs["vector"].shape == (2, 2)
        assert not np.array_equal(obs["vector"][0], obs["vector"][1])  # different seeds, different starts
        for _ in range(10):
            actions = np.stack([vec_env.action_space.sample() for _ in range(2)])
            obs, rewards, _, _ = vec_env.step(actions)
            assert rewards.shape == (2,) and np.all(np.isfinite(rewards))
    finally:
        vec_env.close()


@requires_vizdoom
@pytest.mark.parametrize("env_id", ["sb3_branching/DoomNavigateDense-v0", "sb3_branching/DoomAttack-v0"])
def test_reduce_action_dims(env_id: str) -> None:
    from sb3_branching.envs import ReduceActionDims

    env = HybridActionWrapper(ReduceActionDims(gym.make(env_id)))
    try:
        names = ["forward_back", "left_right", "attack", "jump", "sneak", "sprint", "direction[0]", "sightline[0]"]
        assert env.branch_names == names
        assert list(env.action_space.nvec) == [3, 3, 2, 2, 2, 2]
        env.reset(seed=0)
        env.action_space.seed(0)
        for _ in range(5):
            _, reward, _, _, _ = env.step(env.action_space.sample())
            assert np.isfinite(reward)
    finally:
        env.close()


@requires_vizdoom
@pytest.mark.parametrize("reduced", [False, True])
def test_discretize_actions_for_bdq(reduced: bool) -> None:
    from sb3_branching import BDQ, DiscretizeActions
    from sb3_branching.envs import ReduceActionDims

    base = gym.make("sb3_branching/DoomNavigateDense-v0")
    hybrid = HybridActionWrapper(ReduceActionDims(base) if reduced else base)
    env = DiscretizeActions(hybrid, bins=[-10.0, 0.0, 10.0])  # the thesis' 3-point camera variant
    try:
        n_disc = 6 if reduced else 8
        assert list(env.action_space.nvec) == list(hybrid.action_space.nvec) + [3, 3]
        # bins are native values: the grid points, in degrees per step, are -1 and 1 in the default [-1, 1] encoding
        # and exactly -10 and 10 degrees once decoded (in the raw encoding, -10 and 10 already)
        flat = env.decode(np.array([0] * n_disc + [0, 2]))
        assert flat[-2:].tolist() == [-1.0, 1.0]
        native = hybrid.decode(flat)
        assert native["direction"].tolist() == [-10.0] and native["sightline"].tolist() == [10.0]
        raw = DiscretizeActions(
            HybridActionWrapper(ReduceActionDims(base) if reduced else base, normalize=False), [-10, 0, 10]
        )
        assert raw.decode(np.array([0] * n_disc + [0, 2]))[-2:].tolist() == [-10.0, 10.0]
        model = BDQ("MultiInputPolicy", env, buffer_size=200, learning_starts=20, batch_size=8, train_freq=4)
        model.learn(40)
        obs, _ = env.reset(seed=0)
        action, _ = model.predict(obs, deterministic=True)
        assert env.action_space.contains(action)
        env.step(action)
    finally:
        env.close()


@requires_vizdoom
def test_record_attack_demonstrations(tmp_path: Any) -> None:
    pytest.importorskip("av")
    from sb3_branching.envs.minerl import load_demonstrations, record_demonstrations

    env = HybridActionWrapper(gym.make("sb3_branching/DoomAttack-v0", expert_info=True))
    try:
        streams = record_demonstrations(env, DoomAttackExpert(seed=0), 1, tmp_path, "DoomAttack-v0", seed=0)
        demos = load_demonstrations(tmp_path, "DoomAttack-v0", env=env)
        # the same episode again, counting the kills
        expert = DoomAttackExpert(seed=0)
        env.reset(seed=0)
        while True:
            _, _, terminated, truncated, info = env.unwrapped.step(expert(env))
            if terminated or truncated:
                break
    finally:
        env.close()
    assert len(streams) == 1 and demos.n_episodes == 1
    assert demos.observations["pov"].shape[1:] == (64, 64, 3)
    assert demos.actions.shape[1] == env.action_space.shape[0]
    assert demos.rewards.sum() == info["kills"] >= 20
