"""precision="bf16": autocast around the networks, float32 everywhere else, close to float32, learning unchanged."""

import os
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from toy_helpers import evaluated_return, make_toy, random_return

from sb3_branching import BDQ, BPPO, BranchingPolicy, DiscretizeActions

PRESETS = ["sb3", "thesis"]


def _ppo(precision, preset="sb3", obs_mode="dict", algo=PPO, **kwargs):
    policy = BranchingPolicy if algo is PPO else "MultiInputPolicy"
    policy_kwargs = dict(preset=preset, precision=precision)
    return algo(policy, make_toy(obs_mode, seed=0), n_steps=32, batch_size=16, seed=0, policy_kwargs=policy_kwargs, **kwargs)


def _obs(model, n=8, seed=3):
    space = model.observation_space
    space.seed(seed)
    samples = [space.sample() for _ in range(n)]
    if isinstance(samples[0], dict):
        return {k: th.as_tensor(np.stack([s[k] for s in samples])) for k in samples[0]}
    return th.as_tensor(np.stack(samples))


def _twins(preset, obs_mode="dict"):
    """A float32 and a bfloat16 policy with the same weights."""
    fp32, bf16 = _ppo("fp32", preset, obs_mode).policy, _ppo("bf16", preset, obs_mode).policy
    bf16.load_state_dict(fp32.state_dict())
    return fp32, bf16


@pytest.mark.parametrize("preset", PRESETS)
def test_bf16_outputs_are_float32_and_close_to_fp32(preset):
    fp32, bf16 = _twins(preset)
    obs = _obs(fp32)
    actions = th.as_tensor(np.stack([fp32.action_space.sample() for _ in range(8)]))
    with th.no_grad():
        v32, lp32, ent32 = fp32.evaluate_branches(obs, actions)
        v16, lp16, ent16 = bf16.evaluate_branches(obs, actions)
        for name, x in dict(values=v16, log_prob=lp16, entropy=ent16).items():
            assert x.dtype == th.float32, name
        # bf16 really ran (8 significant bits: the values differ), and stayed close
        assert not th.equal(v16, v32)
        th.testing.assert_close(v16, v32, rtol=0.05, atol=0.02)
        th.testing.assert_close(lp16, lp32, rtol=0.05, atol=0.02)
        th.testing.assert_close(ent16, ent32, rtol=0.05, atol=0.02)
        # stock PPO / A2C's update path
        v16, lp16, ent16 = bf16.evaluate_actions(obs, actions)
        v32, lp32, ent32 = fp32.evaluate_actions(obs, actions)
        assert v16.dtype == lp16.dtype == ent16.dtype == th.float32 and not th.equal(lp16, lp32)
        th.testing.assert_close(lp16, lp32, rtol=0.05, atol=0.05)
        _, values, log_prob = bf16(obs)
        assert values.dtype == log_prob.dtype == th.float32
        assert bf16.predict_values(obs).dtype == th.float32
        assert bf16.get_distribution(obs).mean.dtype == th.float32


def test_distribution_casts_bfloat16_parameters_to_float32():
    from sb3_branching import HybridDistribution

    dist = HybridDistribution([3, 2], 1)
    params = th.tensor([[0.5, -1.0, 2.0, 0.25, 0.75, 0.125]])
    expected = dist.proba_distribution(params, th.zeros(1)).log_prob(th.tensor([[2.0, 0.0, 0.3]]))
    out = dist.proba_distribution(params.bfloat16(), th.zeros(1))
    assert out.log_probs_table.dtype == out.mean.dtype == th.float32
    # the values bfloat16 holds (these are exact in it) give the float32 result
    th.testing.assert_close(out.log_prob(th.tensor([[2.0, 0.0, 0.3]])), expected)


def test_gradients_and_optimizer_state_are_float32():
    model = _ppo("bf16", "thesis")
    model.learn(64)  # two rollouts, two updates
    policy = model.policy
    assert all(p.dtype == th.float32 for p in policy.parameters())
    assert all(p.grad is None or p.grad.dtype == th.float32 for p in policy.parameters())
    state = policy.optimizer.state_dict()["state"]
    assert state and all(t.dtype == th.float32 for s in state.values() for k, t in s.items() if k != "step")
    # a backward pass reaches every weight of the trunk through the bfloat16 forward
    policy.optimizer.zero_grad()
    obs = _obs(model)
    values, log_prob, entropy = policy.evaluate_branches(obs, th.as_tensor(np.stack([model.action_space.sample()] * 8)))
    (values.sum() + log_prob.sum() + entropy.sum()).backward()
    conv = policy.features_extractor.image_extractors["pov"].cnn[0]
    assert conv.weight.grad is not None and conv.weight.grad.dtype == th.float32 and conv.weight.grad.abs().sum() > 0


def test_bppo_ratios_and_losses_are_float32_under_bf16():
    model = _ppo("bf16", "sb3", algo=BPPO, n_epochs=1)
    model.learn(32)
    buffer = model.rollout_buffer
    assert buffer.old_branch_log_prob.dtype == np.float32
    data = next(buffer.get(16))
    values, branch_log_prob, _ = model.policy.evaluate_branches(data.observations, data.actions)
    assert values.dtype == branch_log_prob.dtype == th.float32
    assert np.isfinite(model.logger.name_to_value["train/loss"])


@pytest.mark.parametrize("preset", PRESETS)
def test_bdq_q_values_and_td_errors_are_float32_under_bf16(preset):
    def make(precision):
        env = DiscretizeActions(make_toy("dict", seed=0), bins=3)
        kwargs = dict(preset=preset, precision=precision)
        return BDQ("MultiInputPolicy", env, learning_starts=16, buffer_size=200, batch_size=8, seed=0, policy_kwargs=kwargs)

    fp32, bf16 = make("fp32"), make("bf16")
    bf16.policy.load_state_dict(fp32.policy.state_dict())
    bf16.learn(64)
    batch = bf16.replay_buffer.sample(8)
    out = bf16.compute_loss(batch)
    assert out.td_errors.dtype == out.q_values.dtype == out.loss.dtype == th.float32
    with th.no_grad():
        q16 = bf16.q_net.q_values(batch.observations)
        fp32.policy.load_state_dict(bf16.policy.state_dict())
        q32 = fp32.q_net.q_values(batch.observations)
    assert not th.equal(q16, q32)
    th.testing.assert_close(q16, q32, rtol=0.05, atol=0.02)
    assert all(p.dtype == th.float32 for p in bf16.policy.parameters())


@pytest.mark.parametrize("algo", [PPO, BPPO, BDQ])
def test_save_load_keeps_precision(algo, tmp_path):
    if algo is BDQ:
        model = BDQ("MlpPolicy", DiscretizeActions(make_toy(), bins=3), buffer_size=50, policy_kwargs=dict(precision="bf16"))
    else:
        model = _ppo("bf16", obs_mode="vector", algo=algo)
    model.save(tmp_path / "m.zip")
    loaded = algo.load(tmp_path / "m.zip")
    assert loaded.policy.precision == "bf16"
    if algo is BDQ:
        assert loaded.q_net.precision == loaded.q_net_target.precision == "bf16"


def test_unknown_precision_is_refused():
    with pytest.raises(ValueError, match=r"precision must be one of \('fp32', 'bf16'\), got 'fp16'"):
        _ppo("fp16")
    with pytest.raises(ValueError, match=r"BranchingQPolicy: precision must be one of"):
        BDQ("MlpPolicy", DiscretizeActions(make_toy(), bins=3), policy_kwargs=dict(precision="float32"))


def test_bppo_learns_the_toy_task_in_bf16():
    baseline = random_return(make_toy())
    model = BPPO(
        "MlpPolicy",
        make_toy(seed=0),
        n_steps=256,
        batch_size=64,
        learning_rate=1e-3,
        seed=0,
        policy_kwargs=dict(precision="bf16"),
    )
    model.learn(6144)
    after = evaluated_return(model, make_toy())
    assert after > baseline + 6.0, (baseline, after)  # as test_bppo_learns_hybrid_task in float32


def test_bdq_learns_the_toy_task_in_bf16():
    env = DiscretizeActions(make_toy(seed=0), bins=5)
    baseline = random_return(DiscretizeActions(make_toy(seed=1), bins=5))
    model = BDQ(
        "MlpPolicy",
        env,
        learning_starts=200,
        train_freq=1,
        target_update_interval=250,
        exploration_fraction=0.3,
        buffer_size=5000,
        seed=0,
        policy_kwargs=dict(precision="bf16"),
    )
    model.learn(2500)
    learned = evaluated_return(model, DiscretizeActions(make_toy(seed=2), bins=5))
    assert learned > baseline + 8.0, (learned, baseline)  # as the float32 test in test_bdq.py


_NO_AMX_SCRIPT = textwrap.dedent(
    """
    import torch as th
    from stable_baselines3 import PPO
    from sb3_branching import BranchingPolicy, HybridActionWrapper
    from sb3_branching.envs.toy import HybridTargetEnv

    th.set_num_threads(1)
    env = HybridActionWrapper(HybridTargetEnv(obs_mode="dict"))
    kwargs = dict(n_steps=16, batch_size=16, n_epochs=1, seed=0)
    model = PPO(BranchingPolicy, env, policy_kwargs=dict(preset="thesis", precision="bf16"), **kwargs)
    model.learn(16)
    values = [p for p in model.policy.parameters()]
    assert all(th.isfinite(p).all() for p in values)
    print("isa", th.backends.cpu.get_cpu_capability())
    """
)


def test_bf16_runs_on_a_cpu_without_amx_or_avx512():
    # oneDNN and ATen limited to AVX2: the kernels of a CPU without AMX-BF16 (slower bf16, the same results)
    env = dict(os.environ, ONEDNN_MAX_CPU_ISA="AVX2", ATEN_CPU_CAPABILITY="avx2", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", _NO_AMX_SCRIPT], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "isa AVX2" in out.stdout


@pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA device")
def test_bf16_on_cuda():
    model = PPO(
        BranchingPolicy,
        make_toy("dict", seed=0),
        n_steps=32,
        batch_size=16,
        device="cuda",
        policy_kwargs=dict(preset="thesis", precision="bf16"),
    )
    model.learn(64)
    obs = {k: v.to("cuda") for k, v in _obs(model).items()}
    values, log_prob, entropy = model.policy.evaluate_actions(obs, th.zeros(8, 3, device="cuda"))
    assert values.dtype == log_prob.dtype == entropy.dtype == th.float32 and values.device.type == "cuda"


def test_emulated_bf16_warns_and_native_or_fp32_does_not():
    """On a CPU without native bfloat16 (this AVX2 EPYC: autocast ~7x slower) bf16 says so; fp32 never warns."""
    from sb3_branching.common.precision import autocast, native_bf16

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with autocast("fp32", th.device("cpu")):
            pass
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with autocast("bf16", th.device("cpu")):
            assert th.get_autocast_dtype("cpu") == th.bfloat16
    emulated = [w for w in caught if "without native bfloat16" in str(w.message)]
    assert len(emulated) == (0 if native_bf16("cpu") else 1)
