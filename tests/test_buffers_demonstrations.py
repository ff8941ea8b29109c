"""Demonstration storage (DQfD): permanent transitions, priority bonuses, observations in the buffer's layout."""

import numpy as np
import pytest
from buffer_helpers import by_index, make_buffer, vector_demos
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecTransposeImage

from sb3_branching.common.buffers import PrioritizedReplayBuffer, demonstration_layout
from sb3_branching.common.buffers.samples import merge_gathered
from sb3_branching.common.demonstrations import Demonstrations
from sb3_branching.envs.toy import HybridTargetEnv


@pytest.mark.parametrize("prioritized", [True, False])
def test_demonstrations_survive_wrap_around(prioritized):
    buffer = make_buffer(size=8, prioritized=prioritized)
    buffer.set_demonstrations(vector_demos(100 + np.arange(5), np.ones(5), [0, 0, 0, 0, 1]))
    for i in range(30):  # the agent ring wraps almost 4 times
        buffer.add(np.array([[i]]), np.array([[i + 0.5]]), np.array([[1]]), np.array([0.0]), np.array([0.0]), [{}])
    samples = buffer.sample(2000)
    obs = samples.observations[:, 0].numpy()
    demo = samples.is_demo[:, 0].numpy() > 0
    assert set(obs[demo]) == set(100.0 + np.arange(5))
    assert set(obs[~demo]) == set(np.arange(22, 30, dtype=np.float32))  # only the newest 8 agent transitions
    np.testing.assert_array_equal(samples.actions[demo].numpy(), 0)
    assert buffer.n_demonstrations == 5
    buffer.reset()  # clears the agent data only
    assert set(buffer.sample(100).observations[:, 0].numpy()) <= set(100.0 + np.arange(5))


@pytest.mark.parametrize("demo_eps, expected", [(0.01, 0.99), (1e-4, 0.5), (1e-3, 10 / 11)])
def test_demo_sampling_ratio_follows_the_priority_bonuses(demo_eps, expected):
    buffer = make_buffer(size=100, alpha=1.0, demo_priority_eps=demo_eps, priority_eps=1e-4)
    buffer.set_demonstrations(vector_demos(1000 + np.arange(100), np.zeros(100), np.zeros(100)))
    for i in range(100):
        buffer.add(np.array([[i]]), np.array([[i]]), np.array([[0]]), np.array([0.0]), np.array([0.0]), [{}])
    leaves = np.arange(buffer.tree.capacity)
    buffer.update_priorities(leaves, np.zeros(len(leaves)))  # priority = the bonus alone
    np.random.seed(0)
    fraction = np.mean([buffer.sample(256).is_demo.mean().item() for _ in range(40)])
    assert fraction == pytest.approx(expected, abs=0.02)
    # pretraining batches hold demonstrations only, weighted over the demonstrations
    samples = buffer.sample_demonstrations(64)
    assert samples.is_demo.min().item() == 1.0 and samples.weights.max().item() == pytest.approx(1.0)


def test_demonstration_frames_are_stacked_and_transposed_as_the_vec_env_does():
    env = HybridTargetEnv(obs_mode="dict", image_size=16, episode_length=4)
    venv = VecTransposeImage(VecFrameStack(DummyVecEnv([lambda: env]), n_stack=3))
    raw_obs, stacked = [], []
    venv.seed(0)
    o = venv.reset()
    for _ in range(6):  # VecFrameStack restarts its stacks after the done of step 4
        raw_obs.append({k: np.asarray(v).copy() for k, v in env._obs().items()})
        stacked.append({k: v[0].copy() for k, v in o.items()})
        o, _, _, _ = venv.step(np.array([env.action_space.sample()]))
    # two episodes of 4 and 2 steps, raw observations; next observations: the following raw one
    n = 6
    obs = {k: np.stack([r[k] for r in raw_obs]) for k in raw_obs[0]}
    next_obs = {k: np.roll(v, -1, axis=0) for k, v in obs.items()}
    demos = Demonstrations(obs, np.zeros((n, 3)), np.zeros(n), next_obs, [0, 0, 0, 1, 0, 0])
    buffer = PrioritizedReplayBuffer(16, venv.observation_space, spaces.MultiDiscrete([3, 2, 5]), device="cpu")
    buffer.set_demonstrations(demos)
    samples = buffer.sample_demonstrations(200)
    rows = by_index(samples, buffer.n_agent_leaves)
    for i in range(n):
        for key in ("pov", "vector"):
            np.testing.assert_array_equal(samples.observations[key][rows[i]].numpy(), stacked[i][key], err_msg=f"{key} {i}")
    # next observations: the following stack within an episode; at its end the stack moved on by the next frame
    for i in (0, 1, 2, 4):
        for key in ("pov", "vector"):
            np.testing.assert_array_equal(samples.next_observations[key][rows[i]].numpy(), stacked[i + 1][key])
    last_pov = np.concatenate([stacked[3]["pov"][3:], np.moveaxis(next_obs["pov"][3], -1, 0)])  # 3 channels a frame
    np.testing.assert_array_equal(samples.next_observations["pov"][rows[3]].numpy(), last_pov)
    last_vector = np.concatenate([stacked[3]["vector"][2:], next_obs["vector"][3]])  # 2 values a frame
    np.testing.assert_array_equal(samples.next_observations["vector"][rows[3]].numpy(), last_vector)
    assert samples.observations["pov"].is_contiguous() and samples.next_observations["pov"].is_contiguous()


def test_merge_gathered_puts_each_row_in_its_place():
    agent = {"obs": {"pov": np.array([[1], [2]], np.uint8)}, "rewards": np.array([0.5, 1.5], np.float32)}
    demo = {"obs": {"pov": np.array([[3]], np.uint8)}, "rewards": np.array([2.5], np.float64)}
    merged = merge_gathered([agent, demo], [np.array([0, 2]), np.array([1])])
    np.testing.assert_array_equal(merged["obs"]["pov"], [[1], [3], [2]])
    np.testing.assert_array_equal(merged["rewards"], [0.5, 2.5, 1.5])
    assert merged["obs"]["pov"].dtype == np.uint8 and merged["rewards"].dtype == np.float64  # np.concatenate's dtypes


def test_demonstration_layout_rules_by_hand():
    assert demonstration_layout((5,), (5,)) == (1, False)  # the same shape
    assert demonstration_layout((64, 64, 3), (3, 64, 64)) == (1, True)  # VecTransposeImage
    assert demonstration_layout((64, 64, 3), (64, 64, 12)) == (4, False)  # VecFrameStack (last axis)
    assert demonstration_layout((64, 64, 3), (12, 64, 64)) == (4, True)  # both
    assert demonstration_layout((2,), (6,)) == (3, False)  # stacked vectors
    assert demonstration_layout((64, 64, 3), (64, 64, 10)) is None  # 10 is not a multiple of 3
    assert demonstration_layout((3, 64, 64), (12, 64, 64)) is None  # channel-first demonstrations: not the env's own
    assert demonstration_layout((4,), (2, 2)) is None
