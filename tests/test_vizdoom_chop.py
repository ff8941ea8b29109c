"""DoomChop-v0, the sparse Treechop analog: the chopping rule, the scripted expert against random play, recording."""

from __future__ import annotations

import importlib.util
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import sb3_branching  # noqa: F401  (registers the ids)
from sb3_branching import HybridActionWrapper
from sb3_branching.envs.vizdoom import DoomChopEnv, DoomChopExpert, DoomNavigateEnv, DoomNavigateExpert

pytestmark = pytest.mark.skipif(importlib.util.find_spec("vizdoom") is None, reason="vizdoom is not installed")

CHOP = "sb3_branching/DoomChop-v0"


def _episodes(env: gym.Env, policy: Any, n_episodes: int, seed: int) -> list[dict[str, Any]]:
    """``n_episodes`` of ``policy(env) -> native action``: return, length, success, logs and the per-step infos."""
    out = []
    env.reset(seed=seed)
    for episode in range(n_episodes):
        if episode:
            env.reset()
        rewards, infos, attacks = [], [], []
        while True:
            action = policy(env)
            _, reward, terminated, truncated, info = env.step(action)
            rewards.append(reward)
            infos.append(info)
            attacks.append(int(action["attack"]))
            if terminated or truncated:
                break
        summary = {"return": sum(rewards), "length": len(rewards), "success": info["is_success"], "logs": info["logs"]}
        out.append({**summary, "terminated": terminated, "rewards": rewards, "infos": infos, "attacks": attacks})
    return out


def _random(env: gym.Env) -> Any:
    return env.action_space.sample()


def _expert_vs_random(n_expert: int, n_random: int, seed: int) -> tuple[list[dict], list[dict]]:
    env = gym.make(CHOP)
    try:
        expert = _episodes(env, DoomChopExpert(seed=seed), n_expert, seed=seed)
        env.action_space.seed(seed + 1)
        random = _episodes(env, _random, n_random, seed=seed + 1)
    finally:
        env.close()
    return expert, random


def _report(name: str, episodes: list[dict]) -> str:
    returns = np.array([e["return"] for e in episodes])
    success = np.mean([e["success"] for e in episodes])
    length = np.mean([e["length"] for e in episodes])
    return (
        f"{name}: {len(episodes)} episodes, mean return {returns.mean():.3f} +- {returns.std():.3f}, "
        f"success {success:.2f}, mean length {length:.0f}"
    )


def test_chop_rejects_arguments_of_the_navigation_reward_and_bad_values() -> None:
    with pytest.raises(TypeError, match="DoomChopEnv has no 'dense'"):
        DoomChopEnv(dense=True)
    with pytest.raises(ValueError, match="logs and chop_steps must be >= 1, got 0 and 8"):
        DoomChopEnv(logs=0)
    with pytest.raises(ValueError, match="reach and tree_radius must be > 0"):
        DoomChopEnv(reach=-1.0)


def test_chop_is_pixels_only_with_the_ten_hybrid_branches() -> None:
    env = HybridActionWrapper(gym.make(CHOP))
    try:
        assert list(env.observation_space.spaces) == ["pov"]
        assert env.observation_space["pov"].shape == (64, 64, 3)
        assert len(env.branch_names) == 10 and list(env.action_space.nvec) == [2] * 8
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        assert info == {"is_success": False, "logs": 0, "chop_progress": 0}
    finally:
        env.close()


def test_a_log_needs_chop_steps_consecutive_hits() -> None:
    """The expert's episode, with one of its hits replaced by a miss: the count starts again, the log comes later."""
    env = DoomChopEnv(logs=2, chop_steps=5)
    expert = DoomChopExpert(seed=0)
    try:
        _, info = env.reset(seed=3)
        rewards, progress, dropped = [], [], False
        while True:
            action = expert(env)
            if not dropped and info["chop_progress"] == 3:  # after 3 hits: no attack this step
                action["attack"], dropped = 0, True
            _, reward, terminated, truncated, info = env.step(action)
            rewards.append(reward)
            progress.append(info["chop_progress"])
            if terminated or truncated:
                break
    finally:
        env.close()
    assert dropped and info["is_success"] and info["logs"] == 2 and sum(rewards) == 2.0
    assert [0, 1, 2, 3, 0, 1] == progress[progress.index(3) - 3 : progress.index(3) + 3]  # the miss reset the count
    # each +1 arrives on the step of the 5th consecutive hit (the count shows 0 again), never otherwise
    for t, reward in enumerate(rewards):
        if reward:
            assert progress[t] == 0 and progress[t - 4 : t] == [1, 2, 3, 4]
        else:
            assert progress[t] < 5


def test_walking_into_the_tree_ends_the_episode_without_reward() -> None:
    """The navigation expert walks into the goal: on DoomChop that picks the armor up, the map ends, no log."""
    env = gym.make(CHOP)
    try:
        assert isinstance(env.unwrapped, DoomNavigateEnv)
        (episode,) = _episodes(env, DoomNavigateExpert(seed=0), 1, seed=0)
    finally:
        env.close()
    assert episode["terminated"] and not episode["success"]
    assert episode["return"] == 0.0 and episode["logs"] == 0
    assert episode["length"] < 525


def test_expert_needs_a_reset_chop_env() -> None:
    with pytest.raises(TypeError, match="DoomChopExpert needs a reset DoomChopEnv"):
        DoomChopExpert()(DoomChopEnv())  # never reset
    env = DoomNavigateEnv()
    try:
        env.reset(seed=0)
        with pytest.raises(TypeError, match="got DoomNavigateEnv"):
            DoomChopExpert()(env)
    finally:
        env.close()


def test_random_play_gets_almost_nothing_of_the_experts_return() -> None:
    """The issue's criterion on a few episodes (the 100-episode measurement is the slow test below)."""
    expert, random = _expert_vs_random(n_expert=6, n_random=4, seed=0)
    print(_report("expert", expert), _report("random", random), sep="\n")
    expert_return = np.mean([e["return"] for e in expert])
    assert np.mean([e["success"] for e in expert]) >= 5 / 6
    assert expert_return >= 2.5
    assert np.mean([e["return"] for e in random]) <= 0.05 * expert_return
    # the expert hits in runs: its attacks (one per hit) are the logs' hits, few are wasted
    for e in expert:
        assert sum(e["attacks"]) >= 8 * e["logs"]
        assert sum(e["attacks"]) <= 8 * e["logs"] + 8


@pytest.mark.slow
def test_random_vs_expert_over_100_episodes() -> None:
    """
    The issue's criteria: random play's mean return <= 5% of the expert's over 100 episodes, expert success >= 90%.
    Measured (seed 0): expert 3.00 per episode, success 100%, mean length 73 steps; random 0.000 (best run of hits
    2 of 8), 13% of random episodes end by walking into the tree. About 1.5 minutes on an idle core.
    """
    expert, random = _expert_vs_random(n_expert=100, n_random=100, seed=0)
    print(_report("expert", expert), _report("random", random), sep="\n")
    assert np.mean([e["success"] for e in expert]) >= 0.9
    assert np.mean([e["return"] for e in random]) <= 0.05 * np.mean([e["return"] for e in expert])


def test_record_chop_demonstrations_in_minerl_format(tmp_path: Any) -> None:
    pytest.importorskip("av")
    from sb3_branching.envs.minerl import load_demonstrations, record_demonstrations

    env = HybridActionWrapper(gym.make(CHOP))
    try:
        streams = record_demonstrations(env, DoomChopExpert(seed=0), 2, tmp_path, "DoomChop-v0", seed=0)
        demos = load_demonstrations(tmp_path, "DoomChop-v0", env=env)
        replay = _episodes(env.unwrapped, DoomChopExpert(seed=0), 2, seed=0)  # the same episodes again
    finally:
        env.close()
    assert len(streams) == 2 and demos.n_episodes == 2
    assert len(demos) == sum(e["length"] for e in replay)
    assert demos.observations["pov"].shape[1:] == (64, 64, 3)
    assert demos.actions.shape[1] == 10
    np.testing.assert_array_equal(demos.rewards, np.concatenate([e["rewards"] for e in replay]))
    assert demos.rewards.sum() == 6.0  # 3 logs in each episode
    attack = env.branch_names.index("attack")
    np.testing.assert_array_equal(demos.actions[:, attack], np.concatenate([e["attacks"] for e in replay]))
