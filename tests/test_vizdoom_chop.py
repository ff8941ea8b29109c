"""DoomChop-v0, the sparse Treechop analog: the solid tree, the chopping rule, the expert against random play, recording."""

from __future__ import annotations

import importlib.util
import os
import re
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import sb3_branching  # noqa: F401  (registers the ids)
from sb3_branching import HybridActionWrapper
from sb3_branching.envs.vizdoom import DoomChopEnv, DoomChopExpert, DoomNavigateEnv, DoomNavigateExpert, noop_action
from sb3_branching.envs.vizdoom.wad import read_wad, replace_udmf_things, write_wad

pytestmark = pytest.mark.skipif(importlib.util.find_spec("vizdoom") is None, reason="vizdoom is not installed")

CHOP = "sb3_branching/DoomChop-v0"
#: a thing block of a UDMF TEXTMAP
THING = re.compile(r"thing[^{]*\{[^}]*\}")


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
    with pytest.raises(ValueError, match=r"reach must be at least 67.9 \(sqrt\(2\) \* \(player_radius"):
        DoomChopEnv(reach=60.0)  # touching the trunk at a corner of the collision squares is 67.9 away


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


def test_the_tree_replaces_the_armor_in_a_copy_of_the_map(tmp_path: Any) -> None:
    """The WAD edit: the copy differs from my_way_home.wad in the goal thing only, now an untagged BigTree."""
    source = os.path.join(pytest.importorskip("vizdoom").scenarios_path, "my_way_home.wad")
    kind, lumps = read_wad(source)
    assert kind == b"PWAD" and [name for name, _ in lumps][:2] == ["MAP01", "TEXTMAP"]
    write_wad(str(tmp_path / "same.wad"), kind, lumps)
    assert (tmp_path / "same.wad").read_bytes() == open(source, "rb").read()  # the format round-trips exactly

    path = DoomChopEnv()._tree_wad(source, str(tmp_path))
    assert path == str(tmp_path / "tree_my_way_home.wad")
    _, edited = read_wad(path)
    assert [name for name, _ in edited] == [name for name, _ in lumps]
    changed = [k for k, (a, b) in enumerate(zip(lumps, edited, strict=True)) if a != b]
    assert changed == [1]  # TEXTMAP only (BEHAVIOR, the compiled scripts, and ZNODES stay)
    old, new = (THING.findall(lump[1].decode()) for lump in (lumps[1], edited[1]))
    assert len(old) == len(new) == 19
    assert [k for k, (a, b) in enumerate(zip(old, new, strict=True)) if a != b] == [0]
    assert "type = 2018;" in old[0] and "id = 22;" in old[0]  # the armor, tagged for the exit script
    assert "type = 54;" in new[0] and "id =" not in new[0]
    assert "x = 1040.000;" in new[0] and "y = -352.000;" in new[0]
    assert new[0].replace("type = 54;\n", "") == old[0].replace("type = 2018;\n", "").replace("id = 22;\n", "")
    assert replace_udmf_things(lumps[1][1].decode(), 9999, 54) == (lumps[1][1].decode(), 0)
    assert DoomChopEnv()._tree_wad(path, str(tmp_path / "again")) == path  # no armor left: played as it is


def test_a_map_that_is_not_a_wad_fails_at_reset_naming_the_file(tmp_path: Any) -> None:
    """The tree edit reads the map before the game starts: a bad file raises, naming it, and leaves no folder."""
    bad = tmp_path / "maze.wad"
    bad.write_bytes(b"not a map")
    env = DoomChopEnv(wad=str(bad))
    try:
        with pytest.raises(ValueError, match=r"maze.wad is not a WAD file: 9 bytes"):
            env.reset(seed=0)
        assert env._tmpdir is None and env.game is None
    finally:
        env.close()


def test_walking_into_the_tree_stops_against_the_trunk_and_chops_there() -> None:
    """
    The navigation expert leads to the tree, then the player runs straight into it for 40 steps: the trunk is solid
    (the player is never closer than touching it, and stays against it) and the episode goes on; attack held there,
    facing the trunk, fells a log on the chop_steps-th step.
    """
    env = DoomChopEnv()
    navigate = DoomNavigateExpert(seed=0)
    distances: list[float] = []
    steps: list[tuple[float, bool, bool, dict[str, Any]]] = []

    def step(action: Any) -> None:
        _, reward, terminated, truncated, info = env.step(action)
        steps.append((reward, terminated, truncated, info))
        distances.append(env.aim()[0])

    def into_the_tree(attack: int) -> Any:
        _, yaw, pitch = env.aim()
        action = noop_action()
        action.update(forward=1, sprint=1, attack=attack)
        action["direction"] = np.array([np.clip(yaw, -env.turn_limit, env.turn_limit)], np.float32)
        action["sightline"] = np.array([np.clip(pitch, -env.look_limit, env.look_limit)], np.float32)
        return action

    try:
        env.reset(seed=0)
        assert env.goal_object == "BigTree" and env.goal_position is not None
        np.testing.assert_allclose(env.goal_position[:2], [1040.0, -352.0])  # where the armor was
        while env.aim()[0] > 160.0 and len(steps) < 300:
            step(navigate(env))
        assert env.in_sight() and env.aim()[0] <= 160.0
        reached = len(steps)
        for _ in range(40):
            step(into_the_tree(attack=0))
        for _ in range(env.chop_steps):
            step(into_the_tree(attack=1))
    finally:
        env.close()
    assert not any(terminated or truncated for _, terminated, truncated, _ in steps)
    assert min(distances) >= env.touch_distance - 1.0  # Doom's collision: never inside the trunk's radius
    assert max(distances[reached + 20 :]) <= env.touch_distance + 2.0  # against the trunk, face-on, from then on
    rewards = [reward for reward, *_ in steps]
    assert sum(rewards[:-1]) == 0.0 and rewards[-1] == 1.0  # the log, on the last attack
    assert [info["chop_progress"] for *_, info in steps[-env.chop_steps :]] == [*range(1, env.chop_steps), 0]
    assert steps[-1][3]["logs"] == 1 and reached < 300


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
    The issue's criteria: random play's mean return <= 5% of the expert's over 100 episodes, and the expert fells
    all 3 logs in (nearly) every episode (the issue asked for >= 90%). The tree is solid, so no episode ends at it.
    Measured (expert seed 0, random seed 1): expert 3.00 per episode, success 100%, mean length 73 steps (29-140);
    random 0.000, i.e. 0% of the expert's return (longest run of hits 6 of 8; 21 of the 100 episodes come within
    reach of the tree, 11 touch it), every random episode runs to the 525-step limit. 100-110 s on one core of a
    busy 2-core machine.
    """
    expert, random = _expert_vs_random(n_expert=100, n_random=100, seed=0)
    print(_report("expert", expert), _report("random", random), sep="\n")
    assert np.mean([e["success"] for e in expert]) >= 0.98
    assert np.mean([e["return"] for e in random]) <= 0.05 * np.mean([e["return"] for e in expert])
    assert not any(e["terminated"] for e in random)  # walking into the tree ends nothing
    assert all(e["length"] == 525 for e in random)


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
