"""The BC -> RL handover: the demonstrations' discounted returns, the critic fit of BPPO.pretrain(fit_value=True), and
(slow) that RL after pretraining keeps what behaviour cloning learned on the ViZDoom tasks."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from test_bc import memory_logger, random_toy_dataset, toy_demos
from toy_helpers import make_toy

from sb3_branching import BPPO
from sb3_branching.bppo.bc import ValueTrainer, actor_parameters, critic_parameters, value_stats
from sb3_branching.callbacks import LearnFromDemonstrations
from sb3_branching.common.demonstrations import Demonstrations, complete_episodes, discounted_returns
from sb3_branching.envs.minerl import record_demonstrations


# --- discounted returns ---------------------------------------------------------------------------------------------
def test_discounted_returns_by_hand():
    rewards = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    dones = np.array([False, False, True, False, True, False])
    # gamma 0.5: episode [1, 2, 3]: 3, 2 + 1.5, 1 + 1.75; episode [4, 5]: 5, 4 + 2.5; the cut tail [6]: bootstrapped with 0
    np.testing.assert_allclose(discounted_returns(rewards, dones, 0.5), [2.75, 3.5, 3.0, 6.5, 5.0, 6.0])
    np.testing.assert_array_equal(complete_episodes(dones), [True, True, True, True, True, False])
    np.testing.assert_allclose(discounted_returns(rewards, dones, 0.0), rewards)
    np.testing.assert_allclose(discounted_returns(rewards, dones, 1.0), [6, 5, 3, 9, 5, 6])
    assert discounted_returns(rewards, dones, 0.5).dtype == np.float32


def test_discounted_returns_episode_starts_cut_episodes():
    """An episode start without a done before it (a stream cut short, then the next one) ends the episode there."""
    rewards, dones = np.ones(5), np.array([False, False, False, True, False])
    starts = np.array([True, False, True, False, True])
    np.testing.assert_allclose(discounted_returns(rewards, dones, 1.0, starts), [2, 1, 2, 1, 1])
    np.testing.assert_array_equal(complete_episodes(dones, starts), [False, False, True, True, False])
    np.testing.assert_allclose(discounted_returns(rewards, dones, 1.0), [4, 3, 2, 1, 1])  # the dones alone
    assert discounted_returns(np.zeros(0), np.zeros(0, bool), 0.9).shape == (0,)


def test_discounted_returns_checks():
    with pytest.raises(ValueError, match="gamma must be in"):
        discounted_returns(np.ones(2), np.ones(2, bool), 1.5)
    with pytest.raises(ValueError, match="different lengths"):
        discounted_returns(np.ones(3), np.ones(2, bool), 0.9)
    with pytest.raises(ValueError, match="different lengths"):
        discounted_returns(np.ones(2), np.ones(2, bool), 0.9, np.ones(3, bool))


# --- the critic fit ------------------------------------------------------------------------------------------------------
def _value_mse(model: BPPO, demos: Demonstrations) -> float:
    returns = discounted_returns(demos.rewards, demos.dones, model.gamma, demos.episode_starts)
    obs, _ = model.policy.obs_to_tensor(demos.observations)
    with th.no_grad():
        values = model.policy.predict_values(obs).flatten().numpy()
    return float(np.mean((values - returns) ** 2))


def _state(model: BPPO) -> dict[str, th.Tensor]:
    return {k: v.detach().clone() for k, v in model.policy.named_parameters()}


@pytest.mark.parametrize("share", [True, False])
def test_value_trainer_moves_only_the_critic_and_fits_the_returns(share):
    demos = toy_demos(10)
    model = BPPO("MlpPolicy", make_toy(seed=0), gamma=0.9, seed=0, policy_kwargs=dict(share_features_extractor=share))
    before, mse_before = _state(model), _value_mse(model, demos)
    trainer = ValueTrainer(model.policy, demos, model.gamma, batch_size=32, learning_rate=1e-3, seed=0)
    stats = trainer.train(300)
    critic = {id(p) for p in critic_parameters(model.policy)}
    assert critic.isdisjoint(id(p) for p in actor_parameters(model.policy))
    for name, p in model.policy.named_parameters():
        assert th.equal(p, before[name]) != (id(p) in critic), name  # every critic parameter moved, nothing else
        assert (p.requires_grad and p.grad is None) or id(p) in critic, name  # no gradient reached the actor
    assert {name for name, p in model.policy.named_parameters() if id(p) in critic} == {
        "mlp_extractor.value_net.0.weight",
        "mlp_extractor.value_net.0.bias",
        "mlp_extractor.value_net.2.weight",
        "mlp_extractor.value_net.2.bias",
        "value_net.weight",
        "value_net.bias",
    }  # MlpPolicy's flatten extractor has no parameters, shared or not
    assert _value_mse(model, demos) < 0.05 * mse_before
    assert set(stats) == {"value_loss", "explained_variance"}
    # the predictions of the fitted critic (before each of 20 more steps) explain the returns
    assert value_stats(list(trainer.steps(20)))["explained_variance"] > 0.5 > stats["explained_variance"]


def test_pretrain_fit_value_leaves_the_actor_as_without_it():
    """Same seed, with and without the critic fit: the same BC steps (the fit draws its own mini-batches and the
    shared trunk's features are detached), so the same actor; only the critic differs."""
    demos = toy_demos(10)
    models = {}
    for fit_value in (False, True):
        model = BPPO("MlpPolicy", make_toy(seed=0), gamma=0.9, learning_rate=1e-3, seed=0)
        logger, writer = memory_logger()
        model.set_logger(logger)
        start, mse = _state(model), _value_mse(model, demos)
        model.pretrain(demos, gradient_steps=300, batch_size=32, log_interval=100, fit_value=fit_value)
        models[fit_value] = (model, writer, start, mse)
    (plain, plain_log, start, mse), (fitted, fitted_log, _, _) = models[False], models[True]
    fitted_params = dict(fitted.policy.named_parameters())
    critic = {id(p) for p in critic_parameters(plain.policy)}
    for name, p in plain.policy.named_parameters():
        if id(p) in critic:
            assert th.equal(p, start[name]), name  # fit_value=False: the critic is untouched
            assert not th.equal(fitted_params[name], start[name]), name
        else:
            assert th.equal(p, fitted_params[name]), name
    assert _value_mse(fitted, demos) < 0.05 * mse
    assert "pretrain/value_loss" not in plain_log.keys()
    losses = [d["pretrain/value_loss"] for d in fitted_log.dumps]
    variances = [d["pretrain/explained_variance"] for d in fitted_log.dumps]
    assert len(losses) == 3 and losses[-1] < 0.1 * losses[0] and variances[-1] > 0.9 > variances[0]


def test_value_targets_in_the_scale_of_vec_normalize():
    demos = toy_demos(2)
    venv = VecNormalize(DummyVecEnv([lambda: make_toy(seed=0)]), norm_obs=False, norm_reward=True, gamma=0.9)
    venv.ret_rms.var[...] = 4.0 - venv.epsilon  # rewards / 2
    model = BPPO("MlpPolicy", venv, gamma=0.9, seed=0)
    trainer = ValueTrainer(model.policy, demos, model.gamma, vec_normalize=model.get_vec_normalize_env())
    raw = discounted_returns(demos.rewards, demos.dones, 0.9, demos.episode_starts)
    np.testing.assert_allclose(trainer.returns, raw / 2, rtol=1e-5)
    logger, writer = memory_logger()
    model.set_logger(logger)
    model.pretrain(demos, gradient_steps=2, batch_size=4)
    assert "pretrain/value_loss" in writer.keys()


def test_fit_value_needs_a_complete_episode():
    demos = toy_demos(2)
    cut = Demonstrations(demos.observations, demos.actions, demos.rewards, demos.next_observations, np.zeros(len(demos), bool))
    model = BPPO("MlpPolicy", make_toy(seed=0), seed=0)
    with pytest.raises(ValueError, match="complete episode"):
        ValueTrainer(model.policy, cut, model.gamma)
    model.set_logger(memory_logger()[0])
    critic = [p.detach().clone() for p in critic_parameters(model.policy)]
    with pytest.warns(UserWarning, match="the critic is not fitted"):
        model.pretrain(cut, gradient_steps=3, batch_size=4)
    assert all(th.equal(a, b) for a, b in zip(critic, critic_parameters(model.policy)))
    # only the cut episode's transitions are left out
    trainer = ValueTrainer(model.policy, demos + cut[:5], model.gamma)
    np.testing.assert_array_equal(trainer.indices, np.arange(len(demos)))


@pytest.mark.parametrize("fit_value", [True, False])
def test_learn_from_demonstrations_passes_fit_value(tmp_path, fit_value):
    model, writer = random_toy_dataset(tmp_path)
    critic = [p.detach().clone() for p in critic_parameters(model.policy)]
    callback = LearnFromDemonstrations(
        str(tmp_path),
        "HybridTargetPixels-v0",
        pretrain_steps=3,
        batch_size=4,
        every_episodes=0,
        fit_value=fit_value,
        verbose=0,
    )
    callback.init_callback(model)
    callback.on_training_start(locals(), globals())  # loads and pretrains, before any RL update
    assert ("pretrain/value_loss" in writer.keys()) == fit_value
    assert all(th.equal(a, b) for a, b in zip(critic, critic_parameters(model.policy))) != fit_value


# --- (slow) RL after pretraining keeps the cloned policy, on the ViZDoom tasks ------------------------------------------
def _success(model: BPPO, env_id: str, n_episodes: int, deterministic: bool) -> np.ndarray:
    """Per episode from reset seeds ``10_000 + i``: navigation's success (0/1), chop's logs felled."""
    import gymnasium as gym

    from sb3_branching import HybridActionWrapper

    env = HybridActionWrapper(gym.make(env_id))
    out = []
    for i in range(n_episodes):
        obs, _ = env.reset(seed=10_000 + i)
        done, info = False, {}
        while not done:
            action, _ = model.predict(obs, deterministic=deterministic)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        out.append(float(info["logs"]) if "logs" in info else float(info["is_success"]))
    env.close()
    return np.asarray(out)


def _thesis_bppo(env_id: str, seed: int) -> BPPO:
    """BPPO as the ``:demo`` entry of ``bppo.yml`` builds it (the thesis' configuration), logging into memory."""
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor

    from sb3_branching import HybridActionWrapper
    from sb3_branching.zoo import registry

    _, entry = registry.resolve_hyperparams(str(registry.default_hyperparams_file("bppo")), env_id, "demo")
    skip = {"n_timesteps", "policy", "env_wrapper", "monitor_kwargs", "n_envs", "callback", registry.RAY_ENTRY_KEY}
    kwargs = {k: v for k, v in entry.items() if k not in skip}
    kwargs["policy_kwargs"] = registry.parse_literal(kwargs["policy_kwargs"])
    model = BPPO(entry["policy"], HybridActionWrapper(Monitor(gym.make(env_id))), seed=seed, **kwargs)
    model.set_logger(memory_logger()[0])
    return model


def _demo_callback(env_id: str) -> dict:
    """The keyword arguments of the ``:demo`` entry's LearnFromDemonstrations."""
    from sb3_branching.zoo import registry

    _, entry = registry.resolve_hyperparams(str(registry.default_hyperparams_file("bppo")), env_id, "demo")
    (kwargs,) = registry.demo_callback_kwargs(entry)
    return dict(kwargs)


@pytest.mark.slow
@pytest.mark.parametrize("task", ["DoomNavigateDense-v0", "DoomChop-v0"])
def test_rl_after_pretraining_keeps_what_bc_learned(tmp_path, task):
    """The issue-30 handover test: BPPO as the ``:demo`` entry configures it (the thesis' configuration, RL at the
    entry's learning rate after BC), pretrained on 30 expert episodes (5,000 BC steps at the callback's learning
    rate, with its ``fit_value``; the entries pretrain 50,000), evaluated on 30 episodes deterministic and 30 sampled
    before RL and after the first 10,240 RL env steps (10 updates, with the entry's interleaved BC): not worse beyond
    seed noise (two standard errors of the difference of the means). Measured: navigation success 0.63 -> 0.60
    deterministic, 0.63 -> 0.73 sampled; chop logs per episode 1.10 -> 1.43 deterministic, 0.10 -> 0.33 sampled."""
    pytest.importorskip("vizdoom")
    from sb3_branching import load_demonstrations
    from sb3_branching.envs import vizdoom

    env_id = f"sb3_branching/{task}"
    expert = {"DoomNavigateDense-v0": vizdoom.DoomNavigateExpert, "DoomChop-v0": vizdoom.DoomChopExpert}[task]
    model = _thesis_bppo(env_id, seed=0)
    record_demonstrations(model.env.envs[0], expert(seed=1234), 30, tmp_path, task, seed=1234)  # type: ignore[attr-defined]
    demos = load_demonstrations(tmp_path, task, env=model.env.envs[0])  # type: ignore[attr-defined]
    demo = _demo_callback(env_id)
    bc_lr, fit_value = demo.get("learning_rate"), bool(demo.get("fit_value", True))
    assert bc_lr is not None and model.learning_rate < bc_lr  # the entry's handover: RL after BC at a smaller rate
    model.pretrain(demos, gradient_steps=5000, batch_size=32, learning_rate=bc_lr, log_interval=10**9, fit_value=fit_value)
    before = {d: _success(model, env_id, 30, d) for d in (True, False)}
    settings = {**demo, "data_dir": str(tmp_path), "env_name": task, "pretrain_steps": 0, "verbose": 0}
    interleaved = LearnFromDemonstrations(**settings)
    assert interleaved.every_episodes == 2 and interleaved.gradient_steps == 500  # the thesis' c and m
    model.learn(10 * model.n_steps, callback=interleaved, reset_num_timesteps=False)
    after = {d: _success(model, env_id, 30, d) for d in (True, False)}
    for deterministic in (True, False):
        b, a = before[deterministic], after[deterministic]
        noise = 2 * np.sqrt(b.var(ddof=1) / len(b) + a.var(ddof=1) / len(a))
        mode = "deterministic" if deterministic else "sampled"
        print(f"{task} {mode}: before {b.mean():.3f}, after {a.mean():.3f} (noise {noise:.3f})")
        if deterministic:  # so that the test is not passed by a clone with nothing to lose; sampled, chop's clone
            # fells few logs (0.10 per episode: 8 hits in a row under the std-0.1 turns), navigation's succeeds 0.63
            assert b.mean() > 0.3, f"{task}: the pretrained policy is too weak to test the handover ({b.mean():.2f})"
        assert a.mean() >= b.mean() - max(noise, 0.05), f"{task} {mode}: {b.mean():.3f} before RL, {a.mean():.3f} after"
