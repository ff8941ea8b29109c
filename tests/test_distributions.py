import math

import numpy as np
import pytest
import torch as th
from torch.distributions import Categorical, Normal

from sb3_branching import HybridDistribution


def make(fixed_std=None, nvec=(2, 3, 5), n_cont=2, batch=6, seed=0):
    th.manual_seed(seed)
    dist = HybridDistribution(list(nvec), n_cont, fixed_std=fixed_std)
    params = th.randn(batch, sum(nvec) + n_cont)
    log_std = th.tensor([-0.5, 0.3])[:n_cont]
    dist.proba_distribution(params, log_std)
    return dist, params, log_std


def reference(params, nvec, log_std, fixed_std=None):
    cats, start = [], 0
    for n in nvec:
        cats.append(Categorical(logits=params[:, start : start + n]))
        start += n
    means = params[:, start:]
    std = th.full_like(means, fixed_std) if fixed_std else log_std.exp().expand_as(means)
    return cats, Normal(means, std)


@pytest.mark.parametrize("fixed_std", [None, 1.0])
def test_branch_log_prob_and_entropy_match_torch(fixed_std):
    nvec = (2, 3, 5)
    dist, params, log_std = make(fixed_std)
    cats, normal = reference(params, nvec, log_std, fixed_std)
    actions = dist.sample()
    assert actions.shape == (6, 5)
    blp = dist.branch_log_prob(actions)
    assert blp.shape == (6, 5)
    for i, cat in enumerate(cats):
        th.testing.assert_close(blp[:, i], cat.log_prob(actions[:, i].long()))
    th.testing.assert_close(blp[:, 3:], normal.log_prob(actions[:, 3:]))
    th.testing.assert_close(dist.log_prob(actions), blp.sum(1))
    ent = dist.branch_entropy()
    for i, cat in enumerate(cats):
        th.testing.assert_close(ent[:, i], cat.entropy())
    th.testing.assert_close(ent[:, 3:], normal.entropy())
    th.testing.assert_close(dist.entropy(), ent.sum(1))


def test_fixed_std_is_one_and_no_parameter():
    dist = HybridDistribution([2], 2, fixed_std=1.0)
    net, log_std = dist.proba_distribution_net(latent_dim=8)
    assert log_std is None
    dist.proba_distribution(net(th.zeros(4, 8)))
    th.testing.assert_close(dist.std, th.ones(2))
    expected = 0.5 + 0.5 * math.log(2 * math.pi)
    th.testing.assert_close(dist.branch_entropy()[:, 1:], th.full((4, 2), expected))


def test_learned_std_parameter_gets_gradients():
    dist = HybridDistribution([3], 1)
    net, log_std = dist.proba_distribution_net(latent_dim=4, log_std_init=-1.0)
    assert isinstance(log_std, th.nn.Parameter) and log_std.item() == pytest.approx(-1.0)
    dist.proba_distribution(net(th.randn(5, 4)), log_std)
    loss = -dist.log_prob(th.tensor([[0.0, 0.3]] * 5)).mean()
    loss.backward()
    assert log_std.grad is not None and log_std.grad.abs().sum() > 0


def test_mode_and_sampling_frequencies():
    dist = HybridDistribution([3], 1, fixed_std=0.5)
    logits = th.log(th.tensor([[0.2, 0.5, 0.3]])).repeat(20000, 1)
    params = th.cat([logits, th.full((20000, 1), 2.0)], dim=1)
    dist.proba_distribution(params)
    mode = dist.mode()
    assert mode[0, 0] == 1 and mode[0, 1] == pytest.approx(2.0)
    s = dist.sample()
    freq = np.bincount(s[:, 0].long().numpy(), minlength=3) / 20000
    np.testing.assert_allclose(freq, [0.2, 0.5, 0.3], atol=0.015)
    assert abs(s[:, 1].mean().item() - 2.0) < 0.02 and abs(s[:, 1].std().item() - 0.5) < 0.02


def test_non_integral_and_out_of_range_discrete_actions_are_rounded_and_clipped():
    dist, _, _ = make()
    a = dist.mode().clone()
    b = a.clone()
    b[:, 0] += 0.3
    th.testing.assert_close(dist.log_prob(a), dist.log_prob(b))
    c = a.clone()
    c[:, 2] = 99.0
    d = a.clone()
    d[:, 2] = 4.0
    th.testing.assert_close(dist.log_prob(c), dist.log_prob(d))


def test_integer_actions_and_one_dimensional_input():
    dist = HybridDistribution([4], 0, integer_actions=True)
    dist.proba_distribution(th.randn(3, 4))
    s = dist.sample()
    assert s.dtype == th.long and s.shape == (3, 1)
    # SB3 passes Discrete actions flattened
    th.testing.assert_close(dist.log_prob(s.flatten()), dist.log_prob(s))


def test_bad_arguments():
    with pytest.raises(ValueError, match="at least one"):
        HybridDistribution([], 0)
    with pytest.raises(ValueError, match="fixed_std"):
        HybridDistribution([2], 1, fixed_std=0.0)
    with pytest.raises(ValueError, match="integer_actions"):
        HybridDistribution([2], 1, integer_actions=True)


@pytest.mark.parametrize("nvec,n_cont", [((2, 3, 5), 2), ((4,), 0), ((), 3), ((2, 2), 1)])
@pytest.mark.parametrize("deterministic", [False, True])
def test_fused_sample_log_prob_equals_density(nvec, n_cont, deterministic):
    th.manual_seed(1)
    dist = HybridDistribution(list(nvec), n_cont)
    heads, log_std = dist.proba_distribution_net(latent_dim=6)
    with th.no_grad():
        heads.first.weight.normal_()
    x = th.randn(7, 6)
    dist.proba_distribution(heads.forward_padded(x), log_std)
    actions, log_prob = dist.sample_and_log_prob(deterministic)
    assert actions.shape == (7, len(nvec) + n_cont) and log_prob.shape == (7,)
    th.testing.assert_close(log_prob, dist.log_prob(actions))
    # padded and flat parameter layouts describe the same distribution
    flat = HybridDistribution(list(nvec), n_cont).proba_distribution(heads(x), log_std)
    th.testing.assert_close(flat.log_prob(actions), dist.log_prob(actions))
    th.testing.assert_close(flat.entropy(), dist.entropy())


@pytest.mark.parametrize("nvec,match", [([2.7], "nvec must hold integers"), ([3, 0], ">= 1"), ([2**17], "65536")])
def test_nvec_is_validated(nvec, match):
    with pytest.raises(ValueError, match=match):
        HybridDistribution(nvec, 1)


@pytest.mark.parametrize("n_continuous", [True, 1.5, -1])
def test_n_continuous_is_validated(n_continuous):
    with pytest.raises(ValueError, match="n_continuous must be a non-negative int"):
        HybridDistribution([2], n_continuous)


# --- bounded learned std (issue 30: the learned-std ablation) -------------------------------------------------


def test_bounded_log_std_maps_the_parameter_into_the_bounds():
    low, high = math.log(0.01), math.log(0.5)
    dist = HybridDistribution([2], 2, log_std_bounds=(low, high))
    _, raw = dist.proba_distribution_net(latent_dim=4, log_std_init=math.log(0.1))
    # the parameter starts at the pre-image of log(0.1): sigmoid(raw) = (log 0.1 - low) / (high - low)
    dist.proba_distribution(th.zeros(3, 4), raw)
    np.testing.assert_allclose(dist.std.detach().numpy(), [0.1, 0.1], rtol=1e-5)
    expected = (math.log(0.1) - low) / (high - low)
    np.testing.assert_allclose(th.sigmoid(raw).detach().numpy(), [expected] * 2, rtol=1e-5)
    # far out, the std stays inside the bounds and the gradient does not vanish as a clamp's would
    extreme = th.tensor([-50.0, 8.0], requires_grad=True)
    dist.proba_distribution(th.zeros(3, 4), extreme)
    std = dist.std.detach().numpy()
    assert 0.01 <= std[0] < 0.0101 and 0.49 < std[1] <= 0.5
    dist.branch_log_prob(th.zeros(3, 3)).sum().backward()
    assert extreme.grad is not None and float(extreme.grad[1].abs()) > 0


def test_bounded_log_std_is_refused_with_a_fixed_std_and_for_bad_bounds():
    with pytest.raises(ValueError, match="pass either fixed_std or log_std_bounds"):
        HybridDistribution([2], 1, fixed_std=0.1, log_std_bounds=(-3.0, 0.0))
    with pytest.raises(ValueError, match=r"log_std_bounds must be two finite numbers \(low, high\) with low < high"):
        HybridDistribution([2], 1, log_std_bounds=(0.0, -1.0))
    with pytest.raises(ValueError, match=r"log_std_init=0.5 must lie strictly inside log_std_bounds=\(-3.0, 0.0\)"):
        HybridDistribution([2], 1, log_std_bounds=(-3.0, 0.0)).proba_distribution_net(4, log_std_init=0.5)


def test_policy_with_bounded_std_reports_it_and_saves_the_bounds(tmp_path):
    from stable_baselines3 import PPO
    from toy_helpers import make_toy

    from sb3_branching import BranchingPolicy

    kwargs = dict(log_std_init=math.log(0.1), log_std_bounds=(math.log(0.01), math.log(0.5)))
    model = PPO(BranchingPolicy, make_toy(), n_steps=16, batch_size=16, policy_kwargs=kwargs)
    np.testing.assert_allclose(model.policy.branch_std().numpy(), [0.1], rtol=1e-5)
    with th.no_grad():
        model.policy.log_std.fill_(100.0)  # pushed far past the upper bound
    np.testing.assert_allclose(model.policy.branch_std().numpy(), [0.5], rtol=1e-5)
    model.save(tmp_path / "m.zip")
    loaded = PPO.load(tmp_path / "m.zip")
    assert loaded.policy.log_std_bounds == pytest.approx((math.log(0.01), math.log(0.5)))
    np.testing.assert_allclose(loaded.policy.branch_std().numpy(), [0.5], rtol=1e-5)
    fixed = PPO(BranchingPolicy, make_toy(), n_steps=16, batch_size=16, policy_kwargs=dict(fixed_std=0.1))
    np.testing.assert_allclose(fixed.policy.branch_std().numpy(), [0.1], rtol=1e-6)
