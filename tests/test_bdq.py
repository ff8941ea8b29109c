"""BDQ: targets, aggregation, gradient rescaling, exploration, learning, save/load, DiscretizeActions."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.torch_layers import NatureCNN
from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack
from toy_helpers import make_toy, random_return

from sb3_branching import HybridActionWrapper, HybridBox
from sb3_branching.bdq import BDQ, BranchingQPolicy
from sb3_branching.bdq.losses import branch_td_targets
from sb3_branching.bdq.policies import BranchingQNetwork, aggregate_q, aggregation_matrix
from sb3_branching.common.buffers import PrioritizedReplayBuffer, PrioritizedReplayBufferSamples
from sb3_branching.common.torch_layers import MlpTrunk, ThesisCNN
from sb3_branching.common.wrappers import DiscretizeActions
from sb3_branching.envs.toy import HybridTargetEnv

NEG_INF = float("-inf")


def discrete_toy(bins=5, seed=0):
    """HybridTargetEnv (button, sign, steer in [-1, 1]) as MultiDiscrete([3, 2, bins])."""
    env = DiscretizeActions(make_toy(seed=seed), bins=bins)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env


class ObsEnv(gym.Env):
    """A one-step env with a given action space (for API and error tests)."""

    def __init__(self, action_space, obs_space=None):
        self.action_space = action_space
        self.observation_space = obs_space or spaces.Box(-1, 1, (3,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        assert self.action_space.contains(np.asarray(action, dtype=self.action_space.dtype)), action
        return self.observation_space.sample(), 0.0, False, True, {}


# --- targets and aggregation ------------------------------------------------------------------------------------------
def test_td_targets_by_hand():
    rewards = th.tensor([[1.0], [0.5]])
    dones = th.tensor([[0.0], [1.0]])
    next_q = th.tensor([[1.0, 2.0, 6.0], [4.0, 5.0, 6.0]])
    # eq. 3.2.2: per branch
    y = branch_td_targets(rewards, dones, next_q, 0.5, "independent")
    th.testing.assert_close(y, th.tensor([[1.5, 2.0, 4.0], [0.5, 0.5, 0.5]]))
    # eq. 3.2.4: mean over branches, shared by every branch
    y = branch_td_targets(rewards, dones, next_q, 0.5, "mean")
    th.testing.assert_close(y, th.tensor([[2.5, 2.5, 2.5], [0.5, 0.5, 0.5]]))
    # eq. 3.2.3: max over branches
    y = branch_td_targets(rewards, dones, next_q, 0.5, "max")
    th.testing.assert_close(y, th.tensor([[4.0, 4.0, 4.0], [0.5, 0.5, 0.5]]))
    # per-sample discounts (n-step batches)
    y = branch_td_targets(rewards, th.zeros(2, 1), next_q, th.tensor([[0.5], [0.25]]), "mean")
    th.testing.assert_close(y[:, 0], th.tensor([2.5, 0.5 + 0.25 * 5.0]))
    with pytest.raises(ValueError, match="td_target"):
        branch_td_targets(rewards, dones, next_q, 0.5, "min")


def test_aggregations_by_hand_with_branches_of_different_sizes():
    value = th.tensor([[10.0]])
    adv = th.tensor([[[1.0, 2.0, 3.0], [4.0, 0.0, 99.0]]])  # branch 1 has 2 actions: 99 is padding
    mask = th.tensor([[True, True, True], [True, True, False]])
    q = aggregate_q(value, adv, "mean", mask)
    th.testing.assert_close(q, th.tensor([[[9.0, 10.0, 11.0], [12.0, 8.0, NEG_INF]]]))
    q = aggregate_q(value, adv, "max", mask)
    th.testing.assert_close(q, th.tensor([[[8.0, 9.0, 10.0], [10.0, 6.0, NEG_INF]]]))
    q = aggregate_q(value, adv, "naive", mask)
    th.testing.assert_close(q, th.tensor([[[11.0, 12.0, 13.0], [14.0, 10.0, NEG_INF]]]))
    q = aggregate_q(None, adv, None, mask)
    th.testing.assert_close(q, th.tensor([[[1.0, 2.0, 3.0], [4.0, 0.0, NEG_INF]]]))
    with pytest.raises(ValueError, match="dueling"):
        aggregate_q(value, adv, "sum", mask)


@pytest.mark.parametrize("dueling", ["mean", "naive", "max", None])
@pytest.mark.parametrize("nvec", [[4], [3, 2, 5]])
def test_network_q_values_equal_the_reference_aggregation(dueling, nvec):
    th.manual_seed(0)
    obs_space = spaces.Box(-1, 1, (4,), np.float32)
    trunk = MlpTrunk(obs_space, net_arch=[8])
    net = BranchingQNetwork(obs_space, spaces.MultiDiscrete(nvec), trunk, 8, net_arch=[6], dueling=dueling)
    assert net._matrix_aggregation == (dueling in ("mean", "naive"))
    with th.no_grad():
        for p in net.heads.parameters():
            p.normal_()
        x = th.randn(5, 4)
        out = net.heads.forward_padded(net.features_extractor(x))
        mask = None if len(set(nvec)) == 1 else net.action_mask
        if dueling is None:
            expected = aggregate_q(None, out, None, mask)
        else:
            expected = aggregate_q(out[:, 0, :1], out[:, 1:], dueling, mask)
        th.testing.assert_close(net.q_values(x), expected)
    if dueling in ("mean", "naive"):
        g = aggregation_matrix(nvec, net.heads.max_out, dueling)
        assert g.shape == ((1 + len(nvec)) * net.heads.max_out, len(nvec) * max(nvec))


def test_shared_trunk_gradient_is_rescaled_by_one_over_n_plus_one():
    th.manual_seed(0)
    obs_space = spaces.Box(-1, 1, (4,), np.float32)
    action_space = spaces.MultiDiscrete([3, 2, 4])  # N = 3 branches + the value stream
    nets = []
    for rescale in (True, False):
        th.manual_seed(0)
        trunk = MlpTrunk(obs_space, net_arch=[8])
        nets.append(BranchingQNetwork(obs_space, action_space, trunk, 8, net_arch=[6], rescale_shared_gradients=rescale))
    scaled, plain = nets
    plain.load_state_dict(scaled.state_dict())
    x = th.randn(7, 4)
    weights = th.randn(3, 4)
    for net in nets:
        q = net.q_values(x)
        (th.nan_to_num(q, neginf=0.0) * weights).sum().backward()
        net.scale_shared_gradients()  # a no-op for the unscaled network
    for (name, a), (_, b) in zip(scaled.named_parameters(), plain.named_parameters()):
        if name.startswith("features_extractor"):
            th.testing.assert_close(a.grad, b.grad / 4.0)
        else:
            th.testing.assert_close(a.grad, b.grad)
    assert scaled.gradient_scale == pytest.approx(1 / 4)
    no_value = BranchingQNetwork(obs_space, action_space, MlpTrunk(obs_space, net_arch=[8]), 8, dueling=None)
    assert no_value.gradient_scale == pytest.approx(1 / 3)


def test_bdq_gradient_step_rescales_the_trunk_gradient():
    env = discrete_toy()  # 3 branches + value stream
    models = [
        BDQ(
            "MlpPolicy",
            env,
            learning_rate=0.0,
            max_grad_norm=1e9,
            buffer_size=100,
            seed=0,
            policy_kwargs=dict(rescale_shared_gradients=r),
        )
        for r in (True, False)
    ]
    models[1].policy.load_state_dict(models[0].policy.state_dict())
    obs = th.randn(8, env.observation_space.shape[0])
    actions = th.as_tensor(np.stack([env.action_space.sample() for _ in range(8)]))
    batch = PrioritizedReplayBufferSamples(obs, actions, th.randn_like(obs), th.zeros(8, 1), th.ones(8, 1))
    for model in models:
        model._gradient_step(model.compute_loss(batch).loss)
    scaled, plain = (dict(m.q_net.named_parameters()) for m in models)
    for name in scaled:
        factor = 0.25 if name.startswith("features_extractor") else 1.0
        th.testing.assert_close(scaled[name].grad, plain[name].grad * factor)


def test_compute_loss_uses_double_q_targets_and_importance_weights():
    env = discrete_toy()
    model = BDQ("MlpPolicy", env, learning_starts=0, buffer_size=100, seed=0, gamma=0.9, td_target="mean")
    with th.no_grad():
        for p in model.q_net_target.parameters():
            p.add_(0.3 * th.randn_like(p))  # online and target networks differ
    obs = th.randn(4, env.observation_space.shape[0])
    next_obs = th.randn(4, env.observation_space.shape[0])
    actions = th.tensor([[0, 1, 4], [2, 0, 0], [1, 1, 2], [0, 0, 3]])
    rewards = th.tensor([[1.0], [0.0], [2.0], [-1.0]])
    dones = th.tensor([[0.0], [1.0], [0.0], [0.0]])
    weights = th.tensor([[1.0], [0.5], [0.25], [1.0]])
    batch = PrioritizedReplayBufferSamples(obs, actions, next_obs, dones, rewards, None, weights, np.arange(4))
    for td_target, reduce in (
        ("mean", lambda x: x.mean(1, keepdim=True)),
        ("max", lambda x: x.amax(1, keepdim=True)),
        ("independent", lambda x: x),
    ):
        model.td_target = td_target
        out = model.compute_loss(batch)
        with th.no_grad():
            best = model.q_net.q_values(next_obs).argmax(-1, keepdim=True)  # online argmax
            next_q = model.q_net_target.q_values(next_obs).gather(-1, best).squeeze(-1)  # target evaluation
            y = rewards + 0.9 * (1 - dones) * reduce(next_q)
            q = model.q_net.q_values(obs).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
            expected = ((y - q) ** 2 * weights).mean()  # mean over batch and branches (eq. 3.2.5)
        th.testing.assert_close(out.loss, expected)
        th.testing.assert_close(out.td_errors, (y - q).expand(-1, 3))
    model.loss = "huber"
    out = model.compute_loss(batch._replace(weights=None))
    assert out.loss.item() > 0
    model.double_q = False
    model.td_target = "independent"
    out = model.compute_loss(batch._replace(weights=None))
    with th.no_grad():
        y = rewards + 0.9 * (1 - dones) * model.q_net_target.q_values(next_obs).amax(-1)
    th.testing.assert_close(out.td_errors, y - model.q_net.q_values(obs).gather(-1, actions.unsqueeze(-1)).squeeze(-1))


# --- the algorithm ----------------------------------------------------------------------------------------------------
def test_bdq_learns_a_multidiscrete_task_with_a_discretised_continuous_branch():
    env = discrete_toy(bins=5, seed=0)
    assert env.action_space == spaces.MultiDiscrete([3, 2, 5])
    baseline = random_return(discrete_toy(bins=5, seed=1))
    model = BDQ(
        "MlpPolicy",
        env,
        learning_starts=200,
        train_freq=1,
        target_update_interval=250,
        exploration_fraction=0.3,
        buffer_size=5000,
        seed=0,
    )
    model.learn(2500)
    learned, _ = evaluate_policy(model, discrete_toy(bins=5, seed=2), n_eval_episodes=30, deterministic=True)
    # random: about 1/3 + 1/2 + 1/3 per step (8 steps); optimal: close to 3 per step
    assert learned > baseline + 8.0, (learned, baseline)
    keys = model.logger.name_to_value
    for key in (
        "train/loss",
        "train/mean_q",
        "train/q_branch_0",
        "train/q_branch_2",
        "train/beta",
        "rollout/exploration_rate",
    ):
        assert key in keys


def test_per_branch_exploration_is_independent_and_deterministic_predict_is_greedy():
    env = DummyVecEnv([lambda: ObsEnv(spaces.MultiDiscrete([4, 4, 4, 4]))] * 3)
    model = BDQ("MlpPolicy", env, learning_starts=0, buffer_size=100, seed=0)
    obs = np.random.default_rng(0).uniform(-1, 1, (2000, 3)).astype(np.float32)
    greedy, _ = model.predict(obs, deterministic=True)
    q = model.policy.q_values(th.as_tensor(obs)).detach()
    np.testing.assert_array_equal(greedy, q.argmax(-1).numpy())
    model.exploration_rate = 0.5
    np.random.seed(0)
    explored, _ = model.predict(obs, deterministic=False)
    assert explored.shape == (2000, 4)
    differs = explored != greedy
    # each branch explores on its own: P(differ) = eps * (1 - 1/4) per branch, and branches are independent
    np.testing.assert_allclose(differs.mean(0), 0.375, atol=0.04)
    both = (differs[:, 0] & differs[:, 1]).mean()
    assert both == pytest.approx(differs[:, 0].mean() * differs[:, 1].mean(), abs=0.03)
    # all or nothing (SB3's joint epsilon) would make these equal to P(differ) itself
    assert (differs.all(1)).mean() < 0.1
    # vectorised env: one action per env
    actions, _ = model.predict(env.reset())
    assert actions.shape == (3, 4) and env.action_space.contains(actions[0])
    model.exploration_rate = 1.0
    actions, _ = model.predict(obs[:1000])
    for d in range(4):
        np.testing.assert_allclose(np.bincount(actions[:, d], minlength=4) / 1000, 0.25, atol=0.05)


@pytest.mark.parametrize(
    "space", [spaces.MultiDiscrete([4, 2, 3]), spaces.MultiDiscrete([2, 3], start=[1, -2]), spaces.Discrete(3, start=-1)]
)
def test_exploration_draws_the_same_numbers_and_skips_the_forward_pass_when_every_branch_explores(space):
    model = BDQ("MlpPolicy", ObsEnv(space), learning_starts=0, buffer_size=100, seed=0)
    nvec, start = model._nvec, model._action_start
    obs = np.random.default_rng(1).uniform(-1, 1, (50, 3)).astype(np.float32)
    greedy = np.asarray(model.predict(obs, deterministic=True)[0]).reshape(50, -1)
    model.exploration_rate = 0.6
    np.random.seed(3)
    explored, _ = model.predict(obs)
    # by hand: which branches explore, then their random choices (the draws of epsilon-greedy after the forward pass)
    np.random.seed(3)
    explore = np.random.random((50, len(nvec))) < 0.6
    choices = np.random.randint(0, nvec, size=(50, len(nvec))) + start
    np.testing.assert_array_equal(np.asarray(explored).reshape(50, -1), np.where(explore, choices, greedy))
    assert np.asarray(explored).shape == (50, *space.shape)
    # every branch explores: the same draws, and no forward pass (the network is not needed)
    model.exploration_rate = 1.0

    def no_forward(*args, **kwargs):
        raise AssertionError("forward pass")

    model.policy.q_net.q_values = no_forward
    for batch, shape in ((obs[:7], (7, *space.shape)), (obs[0], space.shape)):
        np.random.seed(4)
        actions, _ = model.predict(batch)
        np.random.seed(4)
        np.random.random((len(batch) if batch.ndim == 2 else 1, len(nvec)))
        expected = np.random.randint(0, nvec, size=(len(batch) if batch.ndim == 2 else 1, len(nvec))) + start
        assert actions.shape == shape and actions.dtype == np.int64
        np.testing.assert_array_equal(actions.reshape(-1, len(nvec)), expected)


def test_discrete_multibinary_and_start_offsets():
    for space in (spaces.Discrete(3, start=-1), spaces.MultiBinary(3), spaces.MultiDiscrete([2, 3], start=[1, -2])):
        env = ObsEnv(space)
        model = BDQ("MlpPolicy", env, learning_starts=20, buffer_size=200, train_freq=2, batch_size=8, seed=0)
        model.learn(80)  # ObsEnv asserts every action is inside its space
        action, _ = model.predict(env.observation_space.sample(), deterministic=True)
        assert space.contains(np.asarray(action, dtype=space.dtype))
        obs = np.stack([env.observation_space.sample() for _ in range(5)])
        actions, _ = model.predict(obs, deterministic=True)
        assert actions.shape == (5, *space.shape)
        assert model.n_branches == (1 if isinstance(space, spaces.Discrete) else space.shape[0])


def test_save_load_keeps_greedy_predictions_and_replay_buffer(tmp_path):
    env = discrete_toy()
    model = BDQ(
        "MlpPolicy",
        env,
        learning_starts=50,
        train_freq=1,
        buffer_size=1000,
        seed=0,
        policy_kwargs=dict(net_arch=[32], dueling="max"),
        td_target="independent",
    )
    model.learn(300)
    obs = np.stack([env.observation_space.sample() for _ in range(64)])
    before, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "bdq.zip")
    model.save_replay_buffer(tmp_path / "rb.pkl")
    without_env = BDQ.load(tmp_path / "bdq.zip")
    np.testing.assert_array_equal(without_env.predict(obs, deterministic=True)[0], before)
    loaded = BDQ.load(tmp_path / "bdq.zip", env=discrete_toy())
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    assert loaded.td_target == "independent" and loaded.q_net.dueling == "max"
    th.testing.assert_close(loaded.q_net_target.q_values(th.as_tensor(obs)), model.q_net_target.q_values(th.as_tensor(obs)))
    loaded.load_replay_buffer(tmp_path / "rb.pkl")
    assert isinstance(loaded.replay_buffer, PrioritizedReplayBuffer)
    np.testing.assert_array_equal(loaded.replay_buffer.priorities(), model.replay_buffer.priorities())
    loaded.learn(100, reset_num_timesteps=False)  # training continues from the loaded buffer


def test_uniform_replay_multiple_envs_and_target_updates():
    env = make_vec_env(lambda: discrete_toy(), n_envs=4, seed=0)
    model = BDQ(
        "MlpPolicy",
        env,
        prioritized_replay=False,
        learning_starts=64,
        buffer_size=400,
        target_update_interval=40,
        tau=0.5,
        seed=0,
    )
    assert isinstance(model.replay_buffer, PrioritizedReplayBuffer) and not model.replay_buffer.prioritized
    model.learn(400)
    assert model.replay_buffer.n_envs == 4 and model.replay_buffer.size() == 100
    assert "train/beta" not in model.logger.name_to_value
    online = th.nn.utils.parameters_to_vector(model.q_net.parameters())
    target = th.nn.utils.parameters_to_vector(model.q_net_target.parameters())
    assert not th.allclose(online, target)  # soft updates lag behind
    with pytest.raises(ValueError, match="contradicts"):
        BDQ("MlpPolicy", env, prioritized_replay=False, replay_buffer_kwargs=dict(prioritized=True))


def test_priorities_follow_td_errors_and_memory_optimised_replay():
    model = BDQ("MlpPolicy", discrete_toy(), learning_starts=50, train_freq=1, buffer_size=300, seed=0)
    model.learn(150)
    p = model.replay_buffer.priorities()[: model.replay_buffer.size()]
    assert len(np.unique(p)) > 50 and np.all(p >= model.replay_buffer.priority_eps)
    # annealed towards 1 with SB3's progress remaining: the last gradient step ran at progress remaining 0
    assert model.replay_buffer.beta > model.replay_buffer.initial_beta
    assert model.replay_buffer.beta == pytest.approx(model.replay_buffer.final_beta)
    model = BDQ(
        "MlpPolicy",
        discrete_toy(),
        learning_starts=50,
        buffer_size=100,
        optimize_memory_usage=True,
        replay_buffer_kwargs=dict(handle_timeout_termination=False),
        seed=0,
    )
    model.learn(250)
    assert model.replay_buffer.optimize_memory_usage and model.replay_buffer.full


@pytest.mark.parametrize("preset", ["sb3", "thesis"])
def test_pixel_observations_and_lazy_frame_stacking(preset):
    venv = VecFrameStack(
        DummyVecEnv(
            [lambda: DiscretizeActions(HybridActionWrapper(Monitor(HybridTargetEnv(obs_mode="dict", image_size=36))), bins=3)]
        ),
        4,
    )
    model = BDQ(
        "MultiInputPolicy",
        venv,
        learning_starts=30,
        buffer_size=200,
        batch_size=8,
        train_freq=5,
        seed=0,
        replay_buffer_kwargs=dict(frame_stack=4),
        policy_kwargs=dict(preset=preset),
    )
    fe = model.q_net.features_extractor
    if preset == "thesis":
        cnn = fe.image_extractors["pov"]
        assert isinstance(cnn, ThesisCNN) and cnn.cnn[0].in_channels == 12  # 4 stacked RGB frames (thesis 4.3)
    else:  # SB3 DQN's MultiInputPolicy: CombinedExtractor -> 64 -> 64, linear streams
        cnn = fe.base.extractors["pov"]
        assert isinstance(fe, MlpTrunk) and isinstance(cnn, NatureCNN) and cnn.cnn[0].in_channels == 12
        assert model.policy.net_arch == [] and fe.features_dim == 64
    assert model.replay_buffer.lazy_frames and model.replay_buffer.frame_storage.axis == {"pov": 0, "vector": 0}
    model.learn(80)
    batch = model.replay_buffer.sample(4)
    assert batch.observations["pov"].shape == (4, 12, 36, 36)
    # double-Q targets on uint8 images: the next observations are preprocessed once for both networks, scaled once
    with th.no_grad():
        for p in model.q_net_target.parameters():
            p.add_(0.1 * th.randn_like(p))
        targets = model._td_targets(batch.next_observations, batch.rewards, batch.dones, model.gamma)
        best = model.q_net.q_values(batch.next_observations).argmax(-1, keepdim=True)
        next_q = model.q_net_target.q_values(batch.next_observations).gather(-1, best).squeeze(-1)
        expected = batch.rewards + model.gamma * (1 - batch.dones) * next_q.mean(1, keepdim=True)
    assert batch.next_observations["pov"].dtype == th.uint8
    th.testing.assert_close(targets, expected.expand(-1, model.n_branches))


def test_unsupported_action_spaces_and_bad_arguments():
    with pytest.raises(TypeError, match="DiscretizeActions"):
        BDQ("MlpPolicy", ObsEnv(spaces.Box(-1, 1, (2,), np.float32)))
    with pytest.raises(TypeError, match="DiscretizeActions"):
        BDQ("MlpPolicy", make_toy())  # a HybridBox
    with pytest.raises(TypeError, match="Discrete"):
        BDQ("MlpPolicy", ObsEnv(spaces.MultiDiscrete([[2, 2], [2, 2]])))
    env = discrete_toy()
    for kwargs, match in (
        (dict(td_target="sum"), "td_target"),
        (dict(loss="l1"), "loss"),
        (dict(exploration_final_eps=2.0), "exploration_final_eps"),
        (dict(exploration_fraction=0.0), "exploration_fraction"),
        (dict(tau=1.5), "tau"),
        (dict(target_update_interval=0), "target_update_interval"),
        (dict(policy_kwargs=dict(dueling="sum")), "dueling"),
        (dict(policy_kwargs=dict(net_arch=[0])), "net_arch"),
    ):
        with pytest.raises(ValueError, match=match):
            BDQ("MlpPolicy", env, buffer_size=10, **kwargs)
    assert BranchingQPolicy is BDQ.policy_aliases["CnnPolicy"]


# --- DiscretizeActions ------------------------------------------------------------------------------------------------
class RecordingEnv(gym.Env):
    def __init__(self, action_space):
        self.action_space = action_space
        self.observation_space = spaces.Box(-1, 1, (1,), np.float32)
        self.received = []

    def reset(self, *, seed=None, options=None):
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.received.append(action)
        return np.zeros(1, np.float32), 0.0, False, False, {}


def test_discretize_hybrid_actions_thesis_grid_and_explicit_values():
    camera = HybridBox(nvec=[2, 3], low=[-180, -180], high=[180, 180])
    env = DiscretizeActions(RecordingEnv(camera), bins=36)
    assert env.action_space == spaces.MultiDiscrete([2, 3, 36, 36])
    np.testing.assert_allclose(env.bin_values[0], np.linspace(-180, 180, 36), rtol=1e-6)
    env.step(np.array([1, 2, 0, 35]))
    np.testing.assert_allclose(env.unwrapped.received[-1], [1, 2, -180, 180])
    assert env.unwrapped.received[-1].dtype == np.float32
    three = DiscretizeActions(RecordingEnv(camera), bins=[-10, 0, 10])
    assert three.action_space == spaces.MultiDiscrete([2, 3, 3, 3])
    np.testing.assert_allclose(three.decode(np.array([[0, 0, 0, 2], [1, 1, 1, 1]])), [[0, 0, -10, 10], [1, 1, 0, 0]])
    listed = DiscretizeActions(RecordingEnv(camera), bins=list(range(-180, 181, 10)))  # the set listed in 4.3
    assert listed.action_space.nvec[-1] == 37
    mixed = DiscretizeActions(RecordingEnv(camera), bins=[[-10, 0, 10], 36])
    assert mixed.action_space == spaces.MultiDiscrete([2, 3, 3, 36])
    by_index = DiscretizeActions(RecordingEnv(camera), bins={0: 5, 1: [-90.0, 90.0]})
    assert by_index.action_space == spaces.MultiDiscrete([2, 3, 5, 2])
    np.testing.assert_array_equal(by_index.encode(np.array([1.2, 0.0, 100.0, -10.0])), [1, 0, 3, 0])
    # a toy env end to end: the agent sees MultiDiscrete, the env gets its native Dict action
    toy = DiscretizeActions(make_toy(seed=0), bins=5)
    toy.reset(seed=0)
    toy.step(toy.action_space.sample())


def test_discretize_box_actions_round_trip():
    box = spaces.Box(low=np.array([[-2.0, 0.0]]), high=np.array([[2.0, 1.0]]), dtype=np.float64)
    env = DiscretizeActions(RecordingEnv(box), bins=[[-2.0, 0.0, 2.0], [0.0, 0.5, 1.0]])
    assert env.action_space == spaces.MultiDiscrete([3, 3])
    env.step(np.array([2, 1]))
    sent = env.unwrapped.received[-1]
    assert sent.shape == (1, 2) and sent.dtype == np.float64
    np.testing.assert_allclose(sent, [[2.0, 0.5]])
    np.testing.assert_array_equal(env.encode(np.array([[1.4, 0.2]])), [2, 0])
    batch = env.decode(np.array([[0, 0], [1, 2]]))
    assert batch.shape == (2, 1, 2)
    with pytest.raises(ValueError, match="out of range"):
        env.decode(np.array([3, 0]))
    pendulum = DiscretizeActions(gym.make("Pendulum-v1"), bins=9)
    assert pendulum.action_space == spaces.MultiDiscrete([9])
    pendulum.reset(seed=0)
    pendulum.step(np.array([8]))


@pytest.mark.parametrize(
    "bins, match",
    [
        (1, "at least 2"),
        (2.5, "an int"),
        (True, "bins must be an int"),
        ([], "empty"),
        ([-200, 0], "outside"),
        ([0, 0, 1], "distinct"),
        ([[-1, 1]], "2 continuous coordinates"),
        ({0: 3}, "missing"),
        ({0: 3, 1: 3, 5: 3}, "unknown"),
        ([[-1, 1], [[0, 1]]], "flat"),
        ([np.nan, 1], "finite"),
    ],
)
def test_discretize_rejects_bad_bins(bins, match):
    space = HybridBox(nvec=[2], low=[-180, -1], high=[180, 1])
    with pytest.raises(ValueError, match=match):
        DiscretizeActions(RecordingEnv(space), bins=bins)


def test_discretize_rejects_unsupported_spaces():
    with pytest.raises(TypeError, match="HybridActionWrapper"):
        DiscretizeActions(RecordingEnv(spaces.Dict({"a": spaces.Discrete(2)})), bins=3)
    with pytest.raises(TypeError, match="integer Box"):
        DiscretizeActions(RecordingEnv(spaces.Box(0, 3, (2,), np.int64)), bins=3)
    with pytest.raises(ValueError, match="unbounded"):
        DiscretizeActions(RecordingEnv(spaces.Box(-np.inf, np.inf, (1,), np.float32)), bins=3)
    ok = DiscretizeActions(RecordingEnv(spaces.Box(-np.inf, np.inf, (1,), np.float32)), bins=[-1.0, 1.0])
    assert ok.action_space == spaces.MultiDiscrete([2])


# --- slow learning checks ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_bdq_learns_discretised_pendulum():
    def make(seed):
        env = DiscretizeActions(Monitor(gym.make("Pendulum-v1")), bins=9)
        env.reset(seed=seed)
        env.action_space.seed(seed)
        return env

    model = BDQ(
        "MlpPolicy",
        make(0),
        learning_rate=1e-3,
        learning_starts=1000,
        buffer_size=20_000,
        batch_size=64,
        train_freq=1,
        gamma=0.98,
        target_update_interval=500,
        exploration_fraction=0.2,
        exploration_final_eps=0.02,
        policy_kwargs=dict(net_arch=[64]),
        seed=0,
    )
    baseline = random_return(make(1), n_episodes=10)
    model.learn(15_000)
    learned, _ = evaluate_policy(model, make(2), n_eval_episodes=10, deterministic=True)
    # random: about -1200 per episode; swinging up and balancing: better than -400 (seeds 0, 1 reach about -120)
    assert learned > max(baseline + 600, -400), (learned, baseline)


def test_adam_is_fused_unless_the_user_chooses_the_implementation():
    env = gym.make("CartPole-v1")
    fused = BDQ("MlpPolicy", env, learning_starts=10, buffer_size=200, seed=0)
    assert fused.policy.optimizer.defaults["fused"] is True
    plain = BDQ(
        "MlpPolicy", env, learning_starts=10, buffer_size=200, seed=0, policy_kwargs=dict(optimizer_kwargs=dict(fused=False))
    )
    assert not plain.policy.optimizer.defaults["fused"]
    rms = BDQ(
        "MlpPolicy", env, learning_starts=10, buffer_size=200, seed=0, policy_kwargs=dict(optimizer_class=th.optim.RMSprop)
    )
    assert "fused" not in rms.policy.optimizer.defaults or not rms.policy.optimizer.defaults["fused"]
