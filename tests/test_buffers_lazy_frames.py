"""Lazy frame stacks: each frame stored once, stacks rebuilt exactly as VecFrameStack made them, read like SB3's arrays."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecTransposeImage

from sb3_branching.common.buffers import FrameStackView, PrioritizedReplayBuffer, ReplayStorage


class FrameEnv(gym.Env):
    """Frames that encode (env, episode, step) in every pixel; random episode lengths ending by termination or timeout."""

    def __init__(self, env_id: int, shape=(16, 16, 3), vector: bool = False):
        self.env_id = env_id
        self.frame_shape = shape
        image = spaces.Box(0, 255, shape, np.uint8)
        self.observation_space = (
            spaces.Dict({"pov": image, "vec": spaces.Box(-1e6, 1e6, (2,), np.float32)}) if vector else image
        )
        self.action_space = spaces.Discrete(2)
        self.vector = vector
        self.episode = 0
        self.t = 0
        self.length = 1

    def _obs(self):
        value = 1 + (self.env_id * 50 + self.episode * 7 + self.t * 3) % 250
        frame = np.full(self.frame_shape, value, np.uint8)
        frame[0, 0, 0] = self.t  # distinguishes frames with equal values
        if self.vector:
            return {"pov": frame, "vec": np.array([self.episode, self.t], np.float32)}
        return frame

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        self.length = int(self.np_random.integers(1, 9))
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        done = self.t >= self.length
        truncated = done and self.np_random.random() < 0.5
        return self._obs(), 1.0, done and not truncated, truncated, {}


def collect(venv, buffer, n_steps):
    """The SB3 collection loop (terminal observations from the infos); returns the true stacks per transition."""
    record = []
    obs = venv.reset()
    for _ in range(n_steps):
        actions = np.zeros(venv.num_envs, dtype=np.int64)
        new_obs, rewards, dones, infos = venv.step(actions)
        if isinstance(new_obs, dict):
            nxt = {k: v.copy() for k, v in new_obs.items()}
            for i, d in enumerate(dones):
                if d:
                    for k in nxt:
                        nxt[k][i] = infos[i]["terminal_observation"][k]
        else:
            nxt = new_obs.copy()
            for i, d in enumerate(dones):
                if d:
                    nxt[i] = infos[i]["terminal_observation"]
        buffer.add(obs, nxt, actions, rewards, dones, infos)
        copy = (lambda o: {k: v.copy() for k, v in o.items()}) if isinstance(obs, dict) else (lambda o: o.copy())
        record.append((copy(obs), copy(nxt)))
        obs = new_obs
    return record


def check_stacks(buffer, record, keys=(None,)):
    rows_total = buffer.buffer_size
    n_envs = buffer.n_envs
    recent = record[-rows_total:] if buffer.full else record
    start = (buffer.pos if buffer.full else 0) % rows_total
    alive = buffer._alive_start()
    checked = 0
    for age_offset, (obs, nxt) in enumerate(recent):
        row = (start + age_offset) % rows_total
        age = buffer._n_adds - len(recent) + age_offset
        for e in range(n_envs):
            if age < alive[e]:
                continue  # expired (frames overwritten)
            batch = buffer._get_samples_at(np.array([row]), np.array([e]))
            for key in keys:
                got_o = batch.observations if key is None else batch.observations[key]
                got_n = batch.next_observations if key is None else batch.next_observations[key]
                want_o = obs if key is None else obs[key]
                want_n = nxt if key is None else nxt[key]
                np.testing.assert_array_equal(got_o.numpy()[0], want_o[e])
                np.testing.assert_array_equal(got_n.numpy()[0], want_n[e])
            checked += 1
    return checked


@pytest.mark.parametrize("transpose", [False, True])
def test_lazy_frames_rebuild_exactly_what_vec_frame_stack_produced(transpose):
    venv = VecFrameStack(DummyVecEnv([lambda i=i: FrameEnv(i) for i in range(2)]), n_stack=4)
    if transpose:  # what SB3 does for channel-last images: stacks on the channel axis of (12, 16, 16)
        venv = VecTransposeImage(venv)
    venv.seed(0)
    buffer = PrioritizedReplayBuffer(
        60, venv.observation_space, venv.action_space, device="cpu", n_envs=2, frame_stack=4, frame_capacity=80
    )
    assert buffer.lazy_frames and buffer.frame_storage.axis[None] == (0 if transpose else 2)
    record = collect(venv, buffer, 75)  # wraps around the 30 rows per env
    assert check_stacks(buffer, record) == 60
    # terminations and timeouts both occurred, and timeouts bootstrap
    assert buffer.dones.sum() > 0 and buffer.timeouts.sum() > 0
    batch = buffer.sample(64)
    assert batch.observations.shape == (64, *venv.observation_space.shape)


def test_lazy_frames_with_dict_observations_and_expired_rows():
    venv = VecFrameStack(DummyVecEnv([lambda i=i: FrameEnv(i, vector=True) for i in range(2)]), n_stack=3)
    venv.seed(1)
    # a tight frame ring: short episodes use more frames than rows, so the oldest rows expire
    buffer = PrioritizedReplayBuffer(
        40, venv.observation_space, venv.action_space, device="cpu", n_envs=2, frame_stack=3, frame_capacity=24
    )
    record = collect(venv, buffer, 50)
    alive = buffer._alive_start()
    assert np.all(alive > buffer._n_adds - buffer.buffer_size)  # some rows expired in each env
    checked = check_stacks(buffer, record, keys=("pov", "vec"))
    assert 0 < checked < 40
    # expired rows have zero priority and are never sampled
    rows, envs = np.divmod(buffer.sample(500).indices, 2)
    ages = buffer._n_adds - 1 - ((buffer.pos - 1 - rows) % buffer.buffer_size)
    assert np.all(ages >= alive[envs])
    uniform = PrioritizedReplayBuffer(
        40,
        venv.observation_space,
        venv.action_space,
        device="cpu",
        n_envs=2,
        frame_stack=3,
        frame_capacity=24,
        prioritized=False,
    )
    storage = ReplayStorage(40, venv.observation_space, venv.action_space, "cpu", 2, frame_stack=3, frame_capacity=24)
    for buffer in (uniform, storage):  # the storage alone samples uniformly over what it can read too
        collect(venv, buffer, 50)
        rows, envs = np.divmod(buffer.sample(500).indices, 2)
        ages = buffer._n_adds - 1 - ((buffer.pos - 1 - rows) % buffer.buffer_size)
        assert np.all(ages >= buffer._alive_start()[envs])
        assert np.any(buffer._alive_start() > buffer._n_adds - buffer.buffer_size)  # some rows expired


def test_lazy_frames_detect_a_new_episode_without_done_and_reject_other_stackers():
    space = spaces.Box(0, 255, (4, 2), np.uint8)  # 2 frames of shape (4, 1) on the last axis
    buffer = PrioritizedReplayBuffer(10, space, spaces.Discrete(2), device="cpu", frame_stack=2)
    f = [np.full((4, 1), v, np.uint8) for v in range(1, 6)]
    z = np.zeros((4, 1), np.uint8)

    def s(a, b):
        return np.concatenate([a, b], axis=1)[None]

    info = [{}]
    buffer.add(s(z, f[0]), s(f[0], f[1]), np.zeros(1), np.zeros(1), np.zeros(1), info)
    # an env reset between two learn() calls: no done, but the stack restarts
    buffer.add(s(z, f[2]), s(f[2], f[3]), np.zeros(1), np.zeros(1), np.zeros(1), info)
    batch = buffer._get_samples_at(np.array([0, 1]), np.zeros(2, np.int64))
    np.testing.assert_array_equal(batch.observations.numpy()[1], s(z, f[2])[0])
    np.testing.assert_array_equal(batch.next_observations.numpy()[1], s(f[2], f[3])[0])
    with pytest.raises(ValueError, match="VecFrameStack"):
        buffer.add(s(f[4], f[0]), s(f[0], f[1]), np.zeros(1), np.zeros(1), np.zeros(1), info)
    with pytest.raises(ValueError, match="not a multiple"):
        PrioritizedReplayBuffer(10, spaces.Box(0, 255, (4, 3), np.uint8), spaces.Discrete(2), frame_stack=2)


def test_lazy_frames_detect_a_restart_in_one_env_of_several():
    space = spaces.Box(0, 255, (4, 2), np.uint8)  # 2 frames of shape (4, 1) on the last axis, 2 envs
    buffer = PrioritizedReplayBuffer(10, space, spaces.Discrete(2), device="cpu", n_envs=2, frame_stack=2)
    f = [np.full((4, 1), v, np.uint8) for v in range(1, 9)]
    z = np.zeros((4, 1), np.uint8)

    def s(*pairs):
        return np.stack([np.concatenate(pair, axis=1) for pair in pairs])

    info = [{}, {}]
    buffer.add(s((z, f[0]), (z, f[4])), s((f[0], f[1]), (f[4], f[5])), np.zeros(2), np.zeros(2), np.zeros(2), info)
    # env 0 continues, env 1 restarts without a done (every env compared)
    buffer.add(s((f[0], f[1]), (z, f[6])), s((f[1], f[2]), (f[6], f[7])), np.zeros(2), np.zeros(2), np.array([1, 0]), info)
    # after env 0's done only env 1 is compared: it continues; env 0 starts an episode
    buffer.add(s((z, f[3]), (f[6], f[7])), s((f[3], f[2]), (f[7], f[0])), np.zeros(2), np.zeros(2), np.zeros(2), info)
    rows, envs = np.repeat([0, 1, 2], 2), np.tile([0, 1], 3)
    batch = buffer._get_samples_at(rows, envs)
    want_obs = s((z, f[0]), (z, f[4]), (f[0], f[1]), (z, f[6]), (z, f[3]), (f[6], f[7]))
    want_next = s((f[0], f[1]), (f[4], f[5]), (f[1], f[2]), (f[6], f[7]), (f[3], f[2]), (f[7], f[0]))
    np.testing.assert_array_equal(batch.observations.numpy(), want_obs)
    np.testing.assert_array_equal(batch.next_observations.numpy(), want_next)


def test_lazy_frames_store_each_frame_once():
    k, frame = 4, (3, 64, 64)
    space = spaces.Box(0, 255, (k * 3, 64, 64), np.uint8)
    lazy = PrioritizedReplayBuffer(1000, space, spaces.Discrete(2), device="cpu", frame_stack=k)
    naive = ReplayBuffer(1000, space, spaces.Discrete(2), device="cpu")
    lazy_bytes = lazy.nbytes()
    naive_bytes = naive.observations.nbytes + naive.next_observations.nbytes
    assert naive_bytes / lazy_bytes > 7.0
    assert lazy_bytes / 1000 < 1.07 * np.prod(frame) + 100


def test_lazy_frames_in_a_one_row_buffer():
    """Loading a frame-stacking model to play it (rl-zoo3's enjoy uses buffer_size=1) needs a 1-row buffer."""
    venv = VecFrameStack(DummyVecEnv([lambda: FrameEnv(0)]), n_stack=4)
    buffer = PrioritizedReplayBuffer(1, venv.observation_space, venv.action_space, device="cpu", frame_stack=4)
    assert buffer.lazy_frames and buffer.frame_capacity == 2 * 4 + 2
    record = collect(venv, buffer, 5)
    assert check_stacks(buffer, record) == 1
    with pytest.raises(ValueError, match="frame_capacity must be >= 2 \\* frame_stack \\+ 2"):
        PrioritizedReplayBuffer(1, venv.observation_space, venv.action_space, device="cpu", frame_stack=4, frame_capacity=9)


def test_observations_are_views_indexed_like_sb3_arrays():
    """``observations`` / ``next_observations`` of a lazy buffer: shape, indexing and slicing of SB3's arrays."""
    venv = VecFrameStack(DummyVecEnv([lambda i=i: FrameEnv(i) for i in range(2)]), n_stack=3)
    venv.seed(3)
    buffer = PrioritizedReplayBuffer(40, venv.observation_space, venv.action_space, device="cpu", n_envs=2, frame_stack=3)
    record = collect(venv, buffer, 12)  # 12 rows per env, nothing wrapped or expired
    obs, nxt = buffer.observations, buffer.next_observations
    assert isinstance(obs, FrameStackView) and obs.shape == (20, 2, 16, 16, 9) and obs.dtype == np.uint8
    want_obs = np.stack([o for o, _ in record])  # (12, 2, 16, 16, 9)
    want_next = np.stack([n for _, n in record])
    np.testing.assert_array_equal(obs[np.arange(12)[:, None], np.arange(2)[None, :]], want_obs)  # broadcast indices
    np.testing.assert_array_equal(nxt[3:7, 1], want_next[3:7, 1])  # slice and int
    np.testing.assert_array_equal(obs[5], want_obs[5])  # one row, every env
    np.testing.assert_array_equal(obs[[2, 9], [1, 0], :, 0, -3:], want_obs[[2, 9], [1, 0], :, 0, -3:])  # trailing index
    assert obs.nbytes == buffer.frame_storage.frames[None].nbytes and nxt.nbytes == 0  # the ring is counted once
    with pytest.raises(TypeError, match="read-only"):
        obs[0] = 0
    with pytest.raises(IndexError, match="rows and envs first"):
        obs[..., 0]


def test_sb3_sampling_code_reads_the_lazy_storage():
    """SB3's own ``ReplayBuffer._get_samples`` (written for its arrays) returns the same batch as the buffer's."""
    venv = VecTransposeImage(VecFrameStack(DummyVecEnv([lambda i=i: FrameEnv(i) for i in range(2)]), n_stack=4))
    venv.seed(4)
    buffer = PrioritizedReplayBuffer(30, venv.observation_space, venv.action_space, device="cpu", n_envs=2, frame_stack=4)
    collect(venv, buffer, 20)  # wraps around the 15 rows per env
    rows = np.array([0, 3, 7, 14, 14, 9])
    np.random.seed(0)
    ours = buffer._get_samples(rows)
    np.random.seed(0)  # the same env per row
    sb3 = ReplayBuffer._get_samples(buffer, rows)
    for field in ("observations", "actions", "next_observations", "dones", "rewards"):
        np.testing.assert_array_equal(getattr(sb3, field).numpy(), getattr(ours, field).numpy(), err_msg=field)
