import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.torch_layers import FlattenExtractor, NatureCNN
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize
from toy_helpers import evaluated_return, make_toy, random_return

from sb3_branching import BranchingPolicy, HybridActionWrapper
from sb3_branching.common.torch_layers import BranchingCombinedExtractor, MlpTrunk, ThesisCNN
from sb3_branching.envs.toy import HybridTargetEnv


def test_thesis_preset_shapes_for_pixel_and_vector_observations():
    env = make_toy("dict")
    model = PPO(BranchingPolicy, env, n_steps=16, batch_size=16, policy_kwargs=dict(preset="thesis"))
    policy = model.policy
    fe = policy.features_extractor
    assert isinstance(fe, BranchingCombinedExtractor)
    assert fe.features_dim == 3200
    convs = [m for m in fe.image_extractors["pov"].cnn if isinstance(m, th.nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size[0], c.stride[0]) for c in convs] == [(32, 7, 3), (64, 4, 2), (64, 3, 1)]
    obs = policy.obs_to_tensor(env.observation_space.sample())[0]
    pov = obs["pov"].float() / 255.0
    assert fe.image_extractors["pov"](pov).shape == (1, 3136)
    vec_layer = fe.vector_extractors["vector"][1]
    assert (vec_layer.in_features, vec_layer.out_features) == (2, 64)
    # value head 3200 -> 128 -> 1
    vf_layers = [m for m in policy.mlp_extractor.value_net if isinstance(m, th.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in vf_layers] == [(3200, 128)]
    assert (policy.value_net.in_features, policy.value_net.out_features) == (128, 1)
    # one branch per action coordinate: 3200 -> 128 -> |A_d| or 1
    heads = policy.action_net
    assert heads.first.in_features == 3200 and heads.first.out_features == 3 * 128
    assert heads.out_dims == [3, 2, 1]
    out = policy.action_net(th.zeros(5, 3200))
    assert out.shape == (5, 3 + 2 + 1)


def test_branches_are_independent_networks():
    policy = PPO(BranchingPolicy, make_toy(), n_steps=16, batch_size=16, policy_kwargs=dict(branch_net_arch=[128])).policy
    heads = policy.action_net
    x = th.randn(4, heads.first.in_features)
    out = heads(x)
    # perturb the second branch's hidden weights: only its outputs may change
    with th.no_grad():
        heads.first.weight[128:256] += 1.0
        heads.rest[0].weight[1] += 1.0
    out2 = heads(x)
    assert th.allclose(out[:, :3], out2[:, :3]) and th.allclose(out[:, 5:], out2[:, 5:])
    assert not th.allclose(out[:, 3:5], out2[:, 3:5])


def _image_only_toy():
    space = HybridTargetEnv(obs_mode="dict").observation_space["pov"]
    return HybridActionWrapper(gym.wrappers.TransformObservation(HybridTargetEnv(obs_mode="dict"), lambda o: o["pov"], space))


def test_trunk_chosen_from_observation_space():
    # the default: SB3's CnnPolicy (NatureCNN -> 512, linear heads); the thesis CNN one keyword away
    model = PPO(BranchingPolicy, _image_only_toy(), n_steps=16, batch_size=16)
    assert isinstance(model.policy.features_extractor, NatureCNN)
    assert model.policy.features_extractor.features_dim == 512
    assert model.policy.net_arch == dict(pi=[], vf=[]) and model.policy.branch_net_arch == []
    model = PPO(BranchingPolicy, _image_only_toy(), n_steps=16, batch_size=16, policy_kwargs=dict(preset="thesis"))
    assert isinstance(model.policy.features_extractor, ThesisCNN)
    assert model.policy.features_extractor.features_dim == 3136
    assert model.policy.net_arch == dict(pi=[], vf=[128]) and model.policy.branch_net_arch == [128]
    model = PPO(BranchingPolicy, make_toy(), n_steps=16, batch_size=16)
    assert isinstance(model.policy.features_extractor, FlattenExtractor)
    assert model.policy.net_arch == dict(pi=[64, 64], vf=[64, 64]) and model.policy.branch_net_arch == []
    assert model.policy.activation_fn is th.nn.Tanh
    model = PPO(BranchingPolicy, make_toy(), n_steps=16, batch_size=16, policy_kwargs=dict(features_extractor_class=MlpTrunk))
    assert isinstance(model.policy.features_extractor, MlpTrunk)


def test_overrides_are_honoured():
    model = PPO(
        BranchingPolicy,
        make_toy(),
        n_steps=16,
        batch_size=16,
        policy_kwargs=dict(
            features_extractor_class=FlattenExtractor,
            net_arch=dict(pi=[32], vf=[16, 16]),
            branch_net_arch=[8],
            share_features_extractor=False,
            log_std_init=-1.0,
        ),
    )
    p = model.policy
    assert isinstance(p.pi_features_extractor, FlattenExtractor) and p.pi_features_extractor is not p.vf_features_extractor
    assert p.action_net.first.in_features == 32 and p.action_net.first.out_features == 3 * 8
    assert p.value_net.in_features == 16
    assert p.log_std.item() == pytest.approx(-1.0)
    model.learn(32)
    fixed = PPO(BranchingPolicy, make_toy(), n_steps=16, batch_size=16, policy_kwargs=dict(fixed_std=1.0))
    assert not hasattr(fixed.policy, "log_std")
    assert fixed.policy.action_dist.fixed_std == 1.0


@pytest.mark.parametrize(
    "kwargs,match", [(dict(use_sde=True), "use_sde"), (dict(policy_kwargs=dict(squash_output=True)), "squash_output")]
)
def test_unsupported_options_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PPO(BranchingPolicy, make_toy(), n_steps=16, batch_size=16, **kwargs)


def test_dict_action_env_without_wrapper_gives_clear_error():
    with pytest.raises((TypeError, AssertionError)):
        PPO(BranchingPolicy, HybridTargetEnv(), n_steps=16)


def test_stock_ppo_learns_hybrid_task():
    env = make_toy(seed=0)
    baseline = random_return(make_toy())
    model = PPO(BranchingPolicy, env, n_steps=256, batch_size=64, learning_rate=1e-3, seed=0)
    before = evaluated_return(model, make_toy())
    model.learn(6144)
    after = evaluated_return(model, make_toy())
    # random ~ 1.33/step * 8 steps ~ 10.7, optimum 24
    assert after > baseline + 6.0, (baseline, before, after)
    assert after > before + 5.0


def test_stock_a2c_learns_hybrid_task():
    env = make_toy(seed=0)
    baseline = random_return(make_toy())
    model = A2C(BranchingPolicy, env, n_steps=8, seed=0)
    model.learn(12_000)
    after = evaluated_return(model, make_toy())
    assert after > baseline + 4.0, (baseline, after)


@pytest.mark.parametrize(
    "env_id,space_type",
    [("CartPole-v1", spaces.Discrete), ("Pendulum-v1", spaces.Box)],
)
def test_plain_action_spaces_are_all_discrete_or_all_continuous(env_id, space_type):
    env = gym.make(env_id)
    model = PPO(BranchingPolicy, env, n_steps=32, batch_size=16)
    assert isinstance(model.action_space, space_type)
    model.learn(64)
    action, _ = model.predict(env.observation_space.sample())
    assert env.action_space.contains(action)


def test_multidiscrete_and_multibinary_actions():
    class MD(gym.Env):
        def __init__(self, space):
            self.action_space = space
            self.observation_space = spaces.Box(-1, 1, (3,), dtype=np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(3, dtype=np.float32), {}

        def step(self, action):
            assert self.action_space.contains(action), action
            return np.zeros(3, dtype=np.float32), 0.0, False, True, {}

    for space in [spaces.MultiDiscrete([2, 4]), spaces.MultiBinary(3)]:
        model = PPO(BranchingPolicy, MD(space), n_steps=16, batch_size=8)
        model.learn(32)
        assert model.policy.action_dist.nvec.tolist() == ([2, 4] if isinstance(space, spaces.MultiDiscrete) else [2, 2, 2])


def test_vec_envs_vecnormalize_and_evaluate_policy():
    sub = make_vec_env(HybridTargetEnv, n_envs=2, wrapper_class=HybridActionWrapper, vec_env_cls=SubprocVecEnv, seed=1)
    try:
        model = PPO(BranchingPolicy, VecNormalize(sub), n_steps=32, batch_size=32, seed=1)
        model.learn(128)
        mean, _ = evaluate_policy(model, model.get_env(), n_eval_episodes=4)
        assert np.isfinite(mean)
    finally:
        sub.close()
    dummy = DummyVecEnv([lambda: make_toy("dict")])
    model = PPO(BranchingPolicy, dummy, n_steps=16, batch_size=16)
    model.learn(32)
    actions, _ = model.predict(dummy.reset(), deterministic=True)
    assert actions.shape == (1, 3) and model.action_space.contains(actions[0])


def test_predict_outputs_valid_hybrid_actions():
    env = make_toy()
    model = PPO(BranchingPolicy, env, n_steps=16, batch_size=16, seed=0)
    obs, _ = env.reset(seed=0)
    for deterministic in (True, False):
        action, _ = model.predict(obs, deterministic=deterministic)
        assert env.action_space.contains(action)
        np.testing.assert_array_equal(action[:2], np.round(action[:2]))


def test_adam_is_fused_unless_the_user_chooses_and_takes_the_same_steps():
    """BranchingPolicy's Adam uses the fused kernel (as BDQ's and BC's) unless the user picks an implementation or
    another optimizer; it is the same algorithm: one update ends where the per-tensor loop ends, within rounding."""
    from sb3_branching import BPPO

    ends = {}
    for fused in (True, False):
        kwargs = {} if fused else dict(policy_kwargs=dict(optimizer_kwargs=dict(fused=False, eps=1e-5)))
        model = BPPO("MlpPolicy", make_toy(seed=0), n_steps=64, batch_size=32, n_epochs=1, seed=0, **kwargs)
        assert bool(model.policy.optimizer.defaults["fused"]) is fused
        assert model.policy.optimizer.defaults["eps"] == 1e-5  # SB3's PPO eps is kept
        model.learn(64)
        ends[fused] = th.nn.utils.parameters_to_vector(model.policy.parameters()).detach()
    start = th.nn.utils.parameters_to_vector(BPPO("MlpPolicy", make_toy(seed=0), seed=0).policy.parameters()).detach()
    assert not th.allclose(ends[True], start)  # the update moved the weights
    th.testing.assert_close(ends[True], ends[False], rtol=0, atol=1e-5)
    ppo = PPO(BranchingPolicy, make_toy(seed=0), n_steps=16, batch_size=16)
    assert ppo.policy.optimizer.defaults["fused"] is True
    sgd = PPO(BranchingPolicy, make_toy(seed=0), n_steps=16, policy_kwargs=dict(optimizer_class=th.optim.SGD))
    assert not sgd.policy.optimizer.defaults.get("fused")
