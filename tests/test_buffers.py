"""PrioritizedReplayBuffer: sum tree, proportional sampling, importance weights, lazy frame stacks."""

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecTransposeImage

from sb3_branching.common.buffers import PrioritizedReplayBuffer, SumTree

# 99.9% quantiles of the chi-square distribution (df -> value), for frequency tests with a fixed seed.
CHI2_999 = {7: 24.32, 9: 27.88, 11: 31.26}


def chi_square(counts: np.ndarray, probabilities: np.ndarray) -> float:
    expected = probabilities * counts.sum()
    return float(((counts - expected) ** 2 / expected).sum())


# --- sum tree ---------------------------------------------------------------------------------------------------------
BACKENDS = ["numba", "numpy"]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(
    "capacity, fanout, top_size", [(1, 2, 1), (7, 2, 1), (100, 4, 3), (5000, 8, 16), (70_000, 32, 4096), (70_000, None, None)]
)
def test_sum_tree_find_matches_prefix_sums(capacity, fanout, top_size, backend):
    rng = np.random.default_rng(0)
    tree = SumTree(capacity, fanout=fanout, top_size=top_size, backend=backend)
    values = rng.random(capacity)
    values[rng.random(capacity) < 0.3] = 0.0
    values[0] = max(values[0], 0.5)
    tree.update(np.arange(capacity), values)
    assert tree.total() == pytest.approx(values.sum(), rel=1e-12)
    assert tree.min() == values[values > 0].min()
    cs = np.cumsum(values)
    u = rng.random(2000) * values.sum()
    expected = np.searchsorted(cs, u, side="right")
    np.testing.assert_array_equal(tree.find(u), expected)
    leaves, found = tree.sample(256, rng=rng)
    assert np.all(values[leaves] > 0) and np.array_equal(found, values[leaves])


@pytest.mark.parametrize("backend", BACKENDS)
def test_sum_tree_updates_with_repeated_indices_stay_consistent(backend):
    rng = np.random.default_rng(1)
    n = 3000
    tree = SumTree(n, fanout=8, top_size=10, rebuild_interval=10**9, backend=backend)
    reference = np.zeros(n)
    for _ in range(300):
        idx = rng.integers(0, n, 64)
        idx[:8] = idx[8:16]  # repeated leaves in one call
        vals = rng.random(64) * (rng.random(64) > 0.1)
        tree.update(idx, vals)
        reference[idx] = tree.leaves[idx]  # whichever repeated value the backend kept
        for i in np.unique(idx):
            assert tree.leaves[i] in vals[idx == i]
    np.testing.assert_array_equal(tree.leaves, reference)
    assert tree.total() == pytest.approx(reference.sum(), rel=1e-9)
    assert tree.min() == reference[reference > 0].min()
    # inner levels match an exact rebuild
    before = [level.copy() for level in tree.levels]
    tree.rebuild()
    for a, b in zip(before, tree.levels):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_sum_tree_backends_agree():
    """The compiled kernels against the numpy reference: same leaves, same sums, same minimum, same draws."""
    rng = np.random.default_rng(2)
    n = 20_000
    trees = {backend: SumTree(n, fanout=8, top_size=8, backend=backend) for backend in BACKENDS}
    for step in range(200):
        idx = rng.integers(0, n, 256 if step else n)
        vals = rng.random(idx.size) ** 3 * (rng.random(idx.size) > 0.05)
        idx = np.unique(idx)  # repeated leaves may keep different values (numpy's assignment order is unspecified)
        vals = vals[: idx.size]
        for tree in trees.values():
            tree.update(idx, vals, keep_zeros=step % 3 == 0)
    fast, reference = trees["numba"], trees["numpy"]
    np.testing.assert_array_equal(fast.leaves, reference.leaves)
    for a, b in zip(fast.levels, reference.levels):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    assert fast.min() == reference.min()
    u = rng.random(5000) * reference.total() * (1 - 1e-9)
    np.testing.assert_array_equal(fast.find(u), reference.find(u))
    draws = {backend: tree.sample(512, rng=np.random.default_rng(3)) for backend, tree in trees.items()}
    np.testing.assert_array_equal(draws["numba"][0], draws["numpy"][0])
    np.testing.assert_array_equal(draws["numba"][1], draws["numpy"][1])


@pytest.mark.parametrize("backend", BACKENDS)
def test_sum_tree_min_after_the_minimum_is_raised_or_cleared(backend):
    tree = SumTree(10, fanout=2, top_size=2, backend=backend)
    tree.update(np.arange(10), np.arange(1, 11, dtype=float))
    assert tree.min() == 1.0
    tree.update([0], [5.0])  # raise the minimum
    assert tree.min() == 2.0
    tree.update([1], [0.0])  # clear the new minimum
    assert tree.min() == 3.0
    tree.update([9], [0.5])  # lower
    assert tree.min() == 0.5
    tree.update([9, 9], [0.25, 4.0])  # lowered, then raised again in the same call
    assert tree.min() == 3.0
    tree.update([3], [7.0], keep_zeros=True)
    tree.update([1], [9.0], keep_zeros=True)  # a zero leaf stays zero
    assert tree.leaves[1] == 0.0 and tree.leaves[3] == 7.0
    assert tree.total() == pytest.approx(5 + 3 + 7 + 5 + 6 + 7 + 8 + 9 + 4)


@pytest.mark.parametrize("backend", BACKENDS)
def test_sum_tree_sample_at_the_rounding_edge_returns_positive_leaves(backend):
    """A parent sum slightly above its children's (rounding): draws at the top of its range still land on leaves > 0."""
    tree = SumTree(64, fanout=4, top_size=4, backend=backend, rebuild_interval=10**9)
    values = np.zeros(64)
    values[[5, 17, 40]] = [1.0, 2.0, 3.0]
    tree.update(np.arange(64), values)
    for level in tree.levels[1:]:
        level[level > 0] *= 1 + 1e-6  # every inner sum a little too large
    if backend == "numba":  # the compiled descent falls back to the last positive child; numpy's may hit a zero leaf
        edges = np.array([tree.total() * (1 - 1e-9), 1.0 + 0.5e-6, 3.0 + 2.5e-6])
        np.testing.assert_array_equal(tree.find(edges), [40, 5, 17])
    drawn, found = tree.sample(1000, rng=np.random.default_rng(0))
    assert set(np.unique(drawn)) <= {5, 17, 40} and np.all(found > 0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_sum_tree_pickles(backend):
    tree = SumTree(1000, backend=backend)
    tree.update(np.arange(1000), np.linspace(0.1, 1.0, 1000))
    copy = pickle.loads(pickle.dumps(tree))
    assert copy.backend == backend and copy.min() == tree.min() and copy.total() == tree.total()
    copy.update([0], [5.0])  # the levels are still views of one array after unpickling
    assert copy.total() == pytest.approx(tree.total() + 4.9) and copy.levels[0].base is copy._flat
    u = np.random.default_rng(0).random(100) * tree.total()
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(tree)).find(u), tree.find(u))


def test_sum_tree_loads_the_earlier_pickled_layout():
    """Replay buffers saved by 0.1 hold trees with a list of levels (``_sums``): they load into the flat layout."""
    reference = SumTree(300, fanout=4, top_size=4, backend="numpy")
    reference.update(np.arange(300), np.arange(300) % 7 + 1.0)
    state = {key: value for key, value in reference.__getstate__().items() if key not in ("_flat", "_offsets", "backend")}
    state["_sums"] = [level.copy() for level in reference.levels]
    state["_last_writer"], state["_cache"] = np.zeros(len(reference.levels[0]), dtype=np.int64), {}
    old = SumTree.__new__(SumTree)
    old.__setstate__(state)
    assert old.backend == "numpy" and old.total() == reference.total()
    u = np.linspace(0, reference.total() * 0.999, 50)
    np.testing.assert_array_equal(old.find(u), reference.find(u))
    old.update([0], [10.0])
    assert old.total() == reference.total() + 9.0


def test_sum_tree_rejects_bad_arguments():
    with pytest.raises(ValueError, match="capacity"):
        SumTree(0)
    with pytest.raises(ValueError, match="fanout"):
        SumTree(10, fanout=1)
    with pytest.raises(ValueError, match="backend"):
        SumTree(10, backend="cuda")
    with pytest.raises(ValueError, match="2 indices but 3 values"):
        SumTree(10).update([0, 1], [1.0, 2.0, 3.0])
    for backend in BACKENDS:
        tree = SumTree(10, fanout=4, top_size=2, backend=backend)  # 12 leaf slots: 10 and 11 are padding
        for bad in ([10], [-1], [3, 12]):
            with pytest.raises(ValueError, match=r"indices must be in \[0, 10\)"):
                tree.update(bad, np.ones(len(bad)))
        assert tree.total() == 0.0
    for backend in BACKENDS:
        with pytest.raises(ValueError, match="nothing to sample"):
            SumTree(4, backend=backend).sample(2)
        with pytest.raises(ValueError, match="batch_size must be >= 1"):
            SumTree(4, backend=backend).sample(0)


def test_sum_tree_falls_back_to_numpy_without_a_working_numba(monkeypatch):
    from sb3_branching.common import sum_tree

    monkeypatch.setattr(sum_tree, "_kernels", None)
    monkeypatch.setattr(sum_tree, "_numba_error", None)

    def broken() -> None:
        raise ImportError("numba needs numpy < 2.6")

    monkeypatch.setattr(sum_tree, "_compiled", broken)
    with pytest.warns(UserWarning, match="numba is not usable .*numpy < 2.6.*numpy backend"):
        assert sum_tree.default_backend() == "numpy"
    assert SumTree(10).backend == "numpy"
    with pytest.raises(ValueError, match="backend='numba' is not usable here"):
        SumTree(10, backend="numba")


# --- prioritized buffer -----------------------------------------------------------------------------------------------
def make_buffer(size=16, n_envs=1, obs_dim=3, **kwargs) -> PrioritizedReplayBuffer:
    obs_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    return PrioritizedReplayBuffer(size, obs_space, spaces.MultiDiscrete([3, 4]), device="cpu", n_envs=n_envs, **kwargs)


def add_numbered(buffer: PrioritizedReplayBuffer, n: int, start: int = 0) -> None:
    """Transitions whose obs / reward encode (step, env); next_obs is (step + 1, env, 1)."""
    envs = buffer.n_envs
    for t in range(start, start + n):
        obs = np.array([[t, e, 0] for e in range(envs)], dtype=np.float32)
        nxt = obs.copy()
        nxt[:, 0] += 1
        nxt[:, 2] = 1
        buffer.add(
            obs,
            nxt,
            np.array([[t % 3, e % 4] for e in range(envs)]),
            np.full(envs, t, np.float32),
            np.zeros(envs),
            [{}] * envs,
        )


@pytest.mark.parametrize("tree_backend", BACKENDS)
def test_sampling_frequencies_match_priorities(tree_backend):
    np.random.seed(0)
    buffer = make_buffer(size=10, alpha=0.7, tree_backend=tree_backend)
    assert buffer.tree.backend == tree_backend
    add_numbered(buffer, 10)
    leaves = np.arange(10)
    td = np.linspace(0.1, 3.0, 10)
    buffer.update_priorities(leaves, td)
    p = (td + buffer.priority_eps) ** 0.7
    counts = np.zeros(10)
    for _ in range(500):
        batch = buffer.sample(32)
        counts += np.bincount(batch.indices, minlength=10)
        # the data belongs to the sampled leaf
        np.testing.assert_array_equal(batch.observations[:, 0].numpy(), batch.indices)
    assert chi_square(counts, p / p.sum()) < CHI2_999[9]
    np.testing.assert_allclose(buffer.priorities(), td + buffer.priority_eps, rtol=1e-12)


def test_uniform_mode_samples_valid_entries_uniformly():
    np.random.seed(1)
    buffer = make_buffer(size=12, prioritized=False)
    add_numbered(buffer, 20)  # wrapped around: the 12 newest transitions remain
    counts = np.zeros(12)
    for _ in range(300):
        batch = buffer.sample(40)
        assert batch.weights is None
        steps = batch.observations[:, 0].numpy()
        assert steps.min() >= 8
        counts += np.bincount(steps.astype(int) - 8, minlength=12)
    assert chi_square(counts, np.full(12, 1 / 12)) < CHI2_999[11]
    buffer.update_priorities(batch.indices, np.ones(40))  # a no-op


@pytest.mark.parametrize("tree_backend", BACKENDS)
def test_new_transitions_get_the_largest_priority_and_weights_are_normalised(tree_backend):
    buffer = make_buffer(size=8, alpha=0.5, beta=0.4, tree_backend=tree_backend)
    add_numbered(buffer, 4)
    np.testing.assert_allclose(buffer.priorities()[:4], 1.0)
    buffer.update_priorities(np.array([0, 1, 2, 3]), np.array([[1.0, 2.0], [0.0, 0.5], [5.0, -4.0], [0.1, 0.0]]))
    # priority = sum_d |delta_d| + eps (eq. 3.2.6)
    expected = np.array([3.0, 0.5, 9.0, 0.1]) + buffer.priority_eps
    np.testing.assert_allclose(buffer.priorities()[:4], expected, rtol=1e-12)
    assert buffer.max_priority == pytest.approx(9.0 + buffer.priority_eps)
    add_numbered(buffer, 1, start=4)
    assert buffer.priorities()[4] == pytest.approx(9.0 + buffer.priority_eps)
    # w_i = (N P(i))^-beta / max_j (N P(j))^-beta
    np.random.seed(0)
    batch = buffer.sample(64)
    p = buffer.priorities()[:5] ** 0.5
    prob = p / p.sum()
    w = (5 * prob) ** -0.4
    w /= w.max()
    np.testing.assert_allclose(batch.weights.numpy().ravel(), w[batch.indices], rtol=1e-5)
    assert batch.weights.max() <= 1.0
    buffer.anneal_beta(1.0)
    assert buffer.beta == 1.0
    buffer.anneal_beta(0.5)
    assert buffer.beta == pytest.approx(0.7)


def test_update_priorities_rejects_bad_input():
    buffer = make_buffer(size=8)
    add_numbered(buffer, 4)
    with pytest.raises(ValueError, match="NaN or infinite"):
        buffer.update_priorities(np.array([0, 1]), np.array([1.0, np.nan]))
    with pytest.raises(ValueError, match="2 indices but 3"):
        buffer.update_priorities(np.array([0, 1]), np.ones(3))
    before, highest = buffer.priorities().copy(), buffer.max_priority
    with pytest.raises(ValueError, match="leaf ids"):
        buffer.update_priorities(np.array([0, 100]), np.full(2, 50.0))
    np.testing.assert_array_equal(buffer.priorities(), before)  # a rejected call changes nothing
    assert buffer.max_priority == highest
    with pytest.raises(ValueError, match="shape"):
        buffer.update_priorities(np.array([0]), np.ones((1, 2, 2)))
    buffer.update_priorities(th.tensor([0, 1]), th.tensor([[0.5, 0.5], [1.0, 1.0]]))  # tensors are fine
    with pytest.raises(ValueError, match="alpha"):
        make_buffer(alpha=-1)
    with pytest.raises(ValueError, match="priority_eps"):
        make_buffer(priority_eps=0)
    with pytest.raises(ValueError, match="frame_stack"):
        make_buffer(frame_stack=0)
    with pytest.raises(ValueError, match="empty"):
        make_buffer().sample(4)


@pytest.mark.parametrize("prioritized", [True, False])
def test_multiple_envs_map_leaves_to_the_right_env(prioritized):
    np.random.seed(2)
    buffer = make_buffer(size=30, n_envs=3, prioritized=prioritized)
    add_numbered(buffer, 7)
    batch = buffer.sample(200)
    obs = batch.observations.numpy()
    rows, envs = np.divmod(batch.indices, 3)
    np.testing.assert_array_equal(obs[:, 0], rows)
    np.testing.assert_array_equal(obs[:, 1], envs)
    np.testing.assert_array_equal(batch.actions.numpy(), np.stack([rows % 3, envs % 4], axis=1))
    np.testing.assert_array_equal(batch.next_observations.numpy()[:, 2], 1)
    assert set(envs.tolist()) == {0, 1, 2}


@pytest.mark.parametrize("prioritized", [True, False])
def test_optimize_memory_usage_never_samples_the_overwritten_row(prioritized):
    np.random.seed(3)
    buffer = make_buffer(size=6, optimize_memory_usage=True, handle_timeout_termination=False, prioritized=prioritized)
    add_numbered(buffer, 9)  # full, pos = 3: row 3's obs was overwritten by the newest next_obs
    seen = set()
    for _ in range(50):
        batch = buffer.sample(16)
        seen.update(batch.indices.tolist())
        obs, nxt = batch.observations.numpy(), batch.next_observations.numpy()
        # with optimize_memory_usage next_obs is the following row's obs (SB3 semantics): step + 1
        np.testing.assert_array_equal(nxt[:, 0], obs[:, 0] + 1)
    assert buffer.pos not in seen and len(seen) == 5
    with pytest.raises(ValueError, match="handle_timeout_termination"):
        make_buffer(optimize_memory_usage=True)


def test_timeouts_bootstrap_and_terminations_do_not():
    buffer = make_buffer(size=4)
    obs = np.zeros((1, 3), np.float32)
    buffer.add(obs, obs, np.zeros((1, 2)), np.ones(1), np.array([True]), [{"TimeLimit.truncated": True}])
    buffer.add(obs, obs, np.zeros((1, 2)), np.ones(1), np.array([True]), [{}])
    leaves = np.array([0, 1])
    batch = buffer._get_samples_at(leaves, np.zeros(2, np.int64))
    np.testing.assert_array_equal(batch.dones.numpy().ravel(), [0.0, 1.0])


def test_stock_dqn_runs_with_the_prioritized_buffer_and_the_buffer_pickles(tmp_path):
    env = gym.make("CartPole-v1")
    model = DQN(
        "MlpPolicy",
        env,
        replay_buffer_class=PrioritizedReplayBuffer,
        learning_starts=50,
        buffer_size=500,
        train_freq=4,
        seed=0,
    )
    model.learn(300)
    buffer = model.replay_buffer
    assert isinstance(buffer, PrioritizedReplayBuffer) and buffer.size() == 300
    batch = buffer.sample(8)
    buffer.update_priorities(batch.indices, np.arange(8.0))
    model.save_replay_buffer(tmp_path / "rb.pkl")
    model.load_replay_buffer(tmp_path / "rb.pkl")
    restored = model.replay_buffer
    np.testing.assert_array_equal(restored.priorities(), buffer.priorities())
    np.random.seed(0)
    a = restored.sample(16)
    np.random.seed(0)
    b = pickle.loads(pickle.dumps(buffer)).sample(16)
    np.testing.assert_array_equal(a.indices, b.indices)
    np.testing.assert_array_equal(a.observations.numpy(), b.observations.numpy())


def test_dict_observations():
    space = spaces.Dict({"pos": spaces.Box(-1, 1, (2,), np.float32), "tag": spaces.Discrete(5)})
    buffer = PrioritizedReplayBuffer(10, space, spaces.Discrete(3), device="cpu", n_envs=2)
    for t in range(5):
        obs = {"pos": np.full((2, 2), t, np.float32), "tag": np.array([t % 5, (t + 1) % 5])}
        nxt = {"pos": np.full((2, 2), t + 0.5, np.float32), "tag": np.array([t % 5, (t + 1) % 5])}
        buffer.add(obs, nxt, np.array([1, 2]), np.zeros(2), np.zeros(2), [{}, {}])
    batch = buffer.sample(20)
    rows, envs = np.divmod(batch.indices, 2)
    np.testing.assert_array_equal(batch.observations["pos"][:, 0].numpy(), rows)
    np.testing.assert_array_equal(batch.next_observations["pos"][:, 0].numpy(), rows + 0.5)
    np.testing.assert_array_equal(batch.observations["tag"].numpy().ravel(), (rows + envs) % 5)


# --- lazy frame stacks ------------------------------------------------------------------------------------------------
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
    assert buffer.lazy_frames and buffer._frame_axis[None] == (0 if transpose else 2)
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
    collect(venv, uniform, 50)
    rows, envs = np.divmod(uniform.sample(500).indices, 2)
    ages = uniform._n_adds - 1 - ((uniform.pos - 1 - rows) % uniform.buffer_size)
    assert np.all(ages >= uniform._alive_start()[envs])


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
