"""Behaviour cloning: the loss (eq. 4.2.6 - 4.2.8), BPPO.pretrain, InterleavedBC, and what the model zip keeps."""

from __future__ import annotations

import math
import zipfile

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.logger import KVWriter, Logger
from toy_helpers import evaluated_return, make_toy, random_return, record_random_toy_episodes

from sb3_branching import BPPO, BranchingPolicy
from sb3_branching.bppo.bc import BCTrainer, actor_parameters, branch_bc_loss
from sb3_branching.bppo.callbacks import InterleavedBC
from sb3_branching.callbacks import LearnFromDemonstrations
from sb3_branching.common.demonstrations import Demonstrations
from sb3_branching.envs.minerl import load_demonstrations, record_demonstrations


class MemoryWriter(KVWriter):
    """Keeps every dumped key/value (for checking what is logged)."""

    def __init__(self):
        self.dumps: list[dict] = []

    def write(self, key_values, key_excluded, step=0):
        self.dumps.append(dict(key_values))

    def close(self):
        pass

    def keys(self) -> set[str]:
        return {k for d in self.dumps for k in d}


def memory_logger() -> tuple[Logger, MemoryWriter]:
    writer = MemoryWriter()
    return Logger(folder=None, output_formats=[writer]), writer


def toy_expert(obs: np.ndarray) -> np.ndarray:
    """The optimal flat action of the vector toy task: [button, sign, steer]."""
    obs = np.atleast_2d(obs)
    target = obs[:, -2]
    return np.stack([obs[:, :3].argmax(1), (target > 0).astype(np.float32), target], axis=1).astype(np.float32)


def toy_demos(n_episodes: int = 20, seed: int = 0) -> Demonstrations:
    env = make_toy(seed=seed)
    obs_l, act_l, rew_l, next_l, done_l = [], [], [], [], []
    for _ in range(n_episodes):
        obs, _ = env.reset()
        while True:
            a = toy_expert(obs)[0]
            nxt, r, term, trunc, _ = env.step(a)
            obs_l.append(obs), act_l.append(a), rew_l.append(r), next_l.append(nxt), done_l.append(term or trunc)
            obs = nxt
            if term or trunc:
                break
    return Demonstrations(np.stack(obs_l), np.stack(act_l), np.array(rew_l), np.stack(next_l), np.array(done_l))


# --- the loss ---------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("bc_loss", ["thesis", "nll"])
def test_bc_loss_by_hand(bc_loss):
    model = BPPO("MlpPolicy", make_toy(seed=0), seed=0, policy_kwargs=dict(log_std_init=-0.5))
    obs = th.tensor(np.random.default_rng(0).uniform(-1, 1, (3, 5)), dtype=th.float32)
    actions = th.tensor([[0, 1, 0.5], [2, 0, -0.25], [1, 1, 0.0]], dtype=th.float32)
    dist = model.policy.get_distribution(obs)
    loss, per_branch = branch_bc_loss(dist, actions, bc_loss)
    logp = dist.log_probs_table.detach().numpy()  # (3, 2, 3) log-softmax, branch 1 padded
    mu = dist.mean.detach().numpy()[:, 0]
    std = math.exp(-0.5)
    button = -np.mean([logp[i, 0, int(actions[i, 0])] for i in range(3)])
    sign = -np.mean([logp[i, 1, int(actions[i, 1])] for i in range(3)])
    a = actions[:, 2].numpy()
    if bc_loss == "thesis":
        steer = np.mean((a - mu) ** 2)
    else:
        steer = np.mean(0.5 * ((a - mu) / std) ** 2 + math.log(std) + 0.5 * math.log(2 * math.pi))
    np.testing.assert_allclose(per_branch.detach().numpy(), [button, sign, steer], rtol=1e-5)
    assert loss.item() == pytest.approx((button + sign + steer) / 3, rel=1e-5)
    # the softmax itself, from the raw head output
    padded = model.policy.action_net.forward_padded(model.policy.mlp_extractor.forward_actor(obs)).detach()
    np.testing.assert_allclose(th.log_softmax(padded[:, 0, :3], -1).numpy(), logp[:, 0, :], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(th.log_softmax(padded[:, 1, :2], -1).numpy(), logp[:, 1, :2], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(padded[:, 2, 0].numpy(), mu, rtol=1e-5)
    with pytest.raises(ValueError, match="bc_loss"):
        branch_bc_loss(dist, actions, "mse")


def test_actor_parameters_exclude_critic():
    policy = BPPO("MlpPolicy", make_toy(seed=0), seed=0).policy
    ids = {id(p) for p in actor_parameters(policy)}
    critic = [*policy.value_net.parameters(), *policy.mlp_extractor.value_net.parameters()]
    assert ids and not ids & {id(p) for p in critic}
    assert {id(p) for p in policy.action_net.parameters()} <= ids
    assert {id(p) for p in policy.mlp_extractor.policy_net.parameters()} <= ids


# --- pretrain -----------------------------------------------------------------------------------------------------------
def test_pretrain_actor_only_and_logging():
    env = make_toy(seed=0)
    model = BPPO("MlpPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0)
    logger, writer = memory_logger()
    model.set_logger(logger)
    model.learn(32)  # the policy optimizer now has state
    critic = {k: v.clone() for k, v in model.policy.state_dict().items() if "value_net" in k}
    opt_state = {k: {n: t.clone() for n, t in s.items() if th.is_tensor(t)} for k, s in model.policy.optimizer.state.items()}
    actor_before = [p.detach().clone() for p in model.policy.action_net.parameters()]
    demos = toy_demos(5)
    # fit_value=False: behaviour cloning alone (the critic fit is tests/test_handover.py's)
    assert model.pretrain(demos, gradient_steps=20, batch_size=16, log_interval=10, seed=0, fit_value=False) is model
    for k, v in model.policy.state_dict().items():
        if "value_net" in k:
            assert th.equal(v, critic[k]), k
    for k, s in model.policy.optimizer.state.items():
        for n, t in s.items():
            if th.is_tensor(t):
                assert th.equal(t, opt_state[k][n])
    assert any(not th.equal(a, b) for a, b in zip(actor_before, model.policy.action_net.parameters()))
    keys = writer.keys()
    assert {"pretrain/loss", "pretrain/accuracy/button", "pretrain/accuracy/sign", "pretrain/mse/steer[0]"} <= keys
    assert sum("pretrain/loss" in d for d in writer.dumps) == 2


def test_pretrain_clones_the_expert():
    env = make_toy(seed=1)
    model = BPPO("MlpPolicy", env, learning_rate=3e-3, seed=0)
    model.set_logger(memory_logger()[0])
    before = evaluated_return(model, env, n_episodes=10)
    model.pretrain(toy_demos(30), gradient_steps=400, batch_size=64, seed=0)
    after = evaluated_return(model, env, n_episodes=10)
    assert after > 2.5 * 8 > before  # the expert earns about 3 per step, random about 1.2
    assert after > random_return(env) + 8


def test_pretrain_pixels_and_checks(tmp_path):
    env = make_toy(obs_mode="dict", seed=0)
    model = BPPO("MultiInputPolicy", env, n_steps=16, batch_size=8, seed=0)  # images transposed by SB3
    model.set_logger(memory_logger()[0])
    env.action_space.seed(0)

    class Random:
        def predict(self, obs, deterministic=True):
            return env.action_space.sample(), None

    record_demonstrations(env, Random(), 1, tmp_path, "HybridTargetPixels-v0", seed=0)
    demos = load_demonstrations(tmp_path, "HybridTargetPixels-v0", env=env)
    model.pretrain(demos, gradient_steps=2, batch_size=4)
    bad = Demonstrations(demos.observations, demos.actions[:, :2], demos.rewards, demos.next_observations, demos.dones)
    with pytest.raises(ValueError, match="branches"):
        model.pretrain(bad, gradient_steps=1)


# --- reproducibility from the model's seed, and VecNormalize ------------------------------------------------------------
def _bc_then_learn(seed: int, demos: Demonstrations) -> BPPO:
    """A seeded BPPO: 50 pretraining steps, then a short learn() with interleaved phases (no BC seed given)."""
    model = BPPO("MlpPolicy", make_toy(seed=0), n_steps=16, batch_size=16, n_epochs=1, seed=seed)
    model.set_logger(memory_logger()[0])
    model.pretrain(demos, gradient_steps=50, batch_size=8)
    callback = InterleavedBC(demos, every_episodes=1, gradient_steps=5, batch_size=8)
    model.learn(48, callback=callback)
    assert callback.phases == 2
    return model


def _same_parameters(a, b) -> bool:
    return all(th.equal(x, y) for x, y in zip(a.policy.state_dict().values(), b.policy.state_dict().values()))


def test_bc_is_reproducible_from_the_model_seed():
    demos = toy_demos(4)
    first, second = _bc_then_learn(0, demos), _bc_then_learn(0, demos)
    assert _same_parameters(first, second)
    assert not _same_parameters(first, _bc_then_learn(1, demos))


def test_bc_rng_derives_independent_streams_from_the_model_seed():
    from types import SimpleNamespace

    from sb3_branching.bppo.bc import bc_rng

    def draws(seed, model_seed, stream, num_timesteps=0):
        return bc_rng(seed, SimpleNamespace(seed=model_seed, num_timesteps=num_timesteps), stream).integers(1 << 30, size=4)

    np.testing.assert_array_equal(draws(None, 3, "pretrain"), draws(None, 3, "pretrain"))
    assert not np.array_equal(draws(None, 3, "pretrain"), draws(None, 4, "pretrain"))
    assert not np.array_equal(draws(None, 3, "pretrain"), draws(None, 3, "interleaved"))
    assert not np.array_equal(draws(None, 3, "interleaved"), draws(None, 3, "interleaved", num_timesteps=1024))
    np.testing.assert_array_equal(draws(7, 3, "pretrain"), np.random.default_rng(7).integers(1 << 30, size=4))
    assert not np.array_equal(draws(None, None, "pretrain"), draws(None, None, "pretrain"))  # no seed: unseeded
    with pytest.raises(ValueError, match="stream must be one of"):
        draws(None, 3, "finetune")


def _far_normalizer():
    """A VecNormalize over the vector toy whose observation statistics are far from the identity."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: make_toy(seed=0)]), norm_obs=True, norm_reward=False, clip_obs=50.0)
    venv.obs_rms.mean = np.linspace(3.0, -4.0, 5)
    venv.obs_rms.var = np.linspace(4.0, 25.0, 5)
    return venv


def test_bc_sees_observations_normalised_like_rl():
    demos = toy_demos(4)
    venv = _far_normalizer()
    normalised = venv.normalize_obs(demos.observations)
    assert np.abs(normalised - demos.observations).max() > 1.0
    by_hand = Demonstrations(normalised, demos.actions, demos.rewards, venv.normalize_obs(demos.next_observations),
                             demos.dones)  # fmt: skip
    # pretrain: a model on the VecNormalize env cloning raw demonstrations == a model on the raw env cloning them
    # normalised by hand (same seed: same initial weights and BC batches)
    with_normalize = BPPO("MlpPolicy", venv, seed=0)
    with_normalize.set_logger(memory_logger()[0])
    with_normalize.pretrain(demos, gradient_steps=20, batch_size=8)
    reference = BPPO("MlpPolicy", make_toy(seed=0), seed=0)
    reference.set_logger(memory_logger()[0])
    reference.pretrain(by_hand, gradient_steps=20, batch_size=8)
    assert _same_parameters(with_normalize, reference)
    raw = BPPO("MlpPolicy", make_toy(seed=0), seed=0)
    raw.set_logger(memory_logger()[0])
    raw.pretrain(demos, gradient_steps=20, batch_size=8)
    assert not _same_parameters(with_normalize, raw)  # the bug: BC on raw observations
    # InterleavedBC: its phases normalise with the model's VecNormalize too
    phases = []
    for model, data in ((with_normalize, demos), (reference, by_hand)):
        callback = InterleavedBC(data, every_episodes=1, gradient_steps=10, batch_size=8, seed=5)
        callback.init_callback(model)
        assert (callback.trainer.vec_normalize is not None) == (model is with_normalize)
        phases.append(callback.run_phase()["loss"])
    assert phases[0] == pytest.approx(phases[1], rel=1e-6)
    assert _same_parameters(with_normalize, reference)


# --- InterleavedBC ------------------------------------------------------------------------------------------------------
class Spy(InterleavedBC):
    """Records when phases run (timesteps, and whether a rollout is being collected)."""

    def _init_callback(self):
        super()._init_callback()
        self.in_rollout = False
        self.phase_at: list[tuple[int, bool]] = []
        self.steps_per_phase: list[int] = []
        original = self.trainer.steps

        def counting(n):
            self.steps_per_phase.append(n)
            return original(n)

        self.trainer.steps = counting

    def _on_rollout_start(self):
        super()._on_rollout_start()
        self.in_rollout = True

    def _on_rollout_end(self):
        self.in_rollout = False

    def run_phase(self):
        self.phase_at.append((self.num_timesteps, self.in_rollout))
        return super().run_phase()


@pytest.mark.parametrize("algo", ["ppo", "bppo"])
def test_interleaved_bc_schedule(algo, tmp_path):
    env = make_toy(seed=0)  # episodes of 8 steps: each 16-step rollout finishes 2 episodes
    kwargs = dict(n_steps=16, batch_size=16, n_epochs=1, seed=0)
    model = PPO(BranchingPolicy, env, **kwargs) if algo == "ppo" else BPPO("MlpPolicy", env, **kwargs)
    logger, writer = memory_logger()
    model.set_logger(logger)
    demos = toy_demos(3)
    callback = Spy(demos, every_episodes=3, gradient_steps=7, batch_size=8, seed=0)
    critic = {k: v.clone() for k, v in model.policy.state_dict().items() if "value_net" in k}
    model.learn(96, callback=callback)  # 6 rollouts; the count reaches 3 after rollouts 2 and 4
    assert callback.phase_at == [(32, False), (64, False)]
    assert callback.steps_per_phase == [7, 7] and callback.phases == 2
    assert {"bc/loss", "bc/phases", "bc/accuracy/button", "bc/mse/steer[0]"} <= writer.keys()
    assert max(d.get("bc/phases", 0) for d in writer.dumps) == 2
    del critic  # the critic changes through RL updates: actor-only BC is checked below

    # a phase alone leaves the critic and the policy optimizer untouched
    critic = {k: v.clone() for k, v in model.policy.state_dict().items() if "value_net" in k}
    opt = [t.clone() for s in model.policy.optimizer.state.values() for t in s.values() if th.is_tensor(t)]
    callback.run_phase()
    assert all(th.equal(v, critic[k]) for k, v in model.policy.state_dict().items() if "value_net" in k)
    assert all(
        th.equal(a, b)
        for a, b in zip(opt, [t for s in model.policy.optimizer.state.values() for t in s.values() if th.is_tensor(t)])
    )

    # the demonstrations are not saved with the model
    path = tmp_path / "model.zip"
    model.save(path)
    with zipfile.ZipFile(path) as z:
        data = z.read("data").decode()
        total = sum(i.file_size for i in z.infolist())
    assert "Demonstrations" not in data and "demonstrations" not in data and "InterleavedBC" not in data
    assert total < 200_000
    loaded = type(model).load(path, env=env)
    assert not any(isinstance(v, (Demonstrations, BCTrainer, InterleavedBC)) for v in vars(loaded).values())


def test_pretrain_zip_has_no_demonstrations(tmp_path):
    model = BPPO("MlpPolicy", make_toy(seed=0), seed=0)
    model.set_logger(memory_logger()[0])
    big = toy_demos(2)
    big = Demonstrations.concatenate([big] * 200)  # 3200 transitions
    model.pretrain(big, gradient_steps=2)
    model.save(tmp_path / "m.zip")
    plain = BPPO("MlpPolicy", make_toy(seed=0), seed=0)
    plain.save(tmp_path / "p.zip")
    with zipfile.ZipFile(tmp_path / "m.zip") as a, zipfile.ZipFile(tmp_path / "p.zip") as b:
        assert a.namelist() == b.namelist()
        assert abs(a.getinfo("data").file_size - b.getinfo("data").file_size) < 2_000
    assert not any(isinstance(v, (Demonstrations, BCTrainer)) for v in vars(model).values())


def test_interleaved_bc_checks():
    with pytest.raises(ValueError):
        InterleavedBC(toy_demos(1), every_episodes=0)
    with pytest.raises(ValueError, match="bc_loss"):
        InterleavedBC(toy_demos(1), bc_loss="l1")
    from sb3_branching import BDQ, DiscretizeActions

    bdq = BDQ("MlpPolicy", DiscretizeActions(make_toy(seed=0), 3), buffer_size=64, learning_starts=0)
    with pytest.raises(TypeError, match="InterleavedBC trains an actor-critic policy .* not a BranchingQPolicy of BDQ"):
        InterleavedBC(toy_demos(1)).init_callback(bdq)


def random_toy_dataset(tmp_path) -> tuple[BPPO, MemoryWriter]:
    """Two random episodes of the dict-observation toy task (8 steps each) recorded under ``tmp_path`` as
    ``HybridTargetPixels-v0``, and a small BPPO on that env logging into memory."""
    env = record_random_toy_episodes(tmp_path, 2)
    model = BPPO("MultiInputPolicy", env, n_steps=16, batch_size=8, n_epochs=1, seed=0)
    logger, writer = memory_logger()
    model.set_logger(logger)
    return model, writer


# --- LearnFromDemonstrations (the hyperparameter files' demonstration callback) -----------------------------------------
def test_learn_from_demonstrations_pretrains_then_interleaves(tmp_path):
    """Loads the dataset, pretrains, and runs InterleavedBC as a child of its CallbackList (SB3 delivers the events)."""
    model, writer = random_toy_dataset(tmp_path)
    callback = LearnFromDemonstrations(
        str(tmp_path), "HybridTargetPixels-v0", pretrain_steps=3, batch_size=4, every_episodes=1, gradient_steps=2, verbose=0
    )
    model.learn(32, callback=callback)  # 2 rollouts of 16 steps: 2 episodes in the first, one BC phase before the second
    assert len(callback.demonstrations) == 16
    (child,) = callback.callbacks
    assert isinstance(child, InterleavedBC) and child.phases == 1 and child.gradient_steps == 2
    assert child.episodes_since_phase == 2  # the second rollout's episodes were counted through the CallbackList
    assert {"pretrain/loss", "pretrain/gradient_steps", "bc/loss", "bc/phases"} <= writer.keys()

    pretrain_only = LearnFromDemonstrations(str(tmp_path), "HybridTargetPixels-v0", pretrain_steps=2, every_episodes=0)
    model.learn(16, callback=pretrain_only)
    assert pretrain_only.callbacks == []


def test_learn_from_demonstrations_learning_rate_is_the_supervised_steps_own(tmp_path):
    """``learning_rate`` sets the BC steps' rate (pretraining and the interleaved phases); RL keeps the model's."""
    from sb3_branching.bppo.bc import actor_parameters

    moves = {}
    for lr in (1e-12, 1e-2):
        model, _ = random_toy_dataset(tmp_path / str(lr))
        start = [p.detach().clone() for p in actor_parameters(model.policy)]
        callback = LearnFromDemonstrations(
            str(tmp_path / str(lr)), "HybridTargetPixels-v0", pretrain_steps=5, batch_size=4, every_episodes=1,
            gradient_steps=2, learning_rate=lr, verbose=0,
        )  # fmt: skip
        callback.init_callback(model)
        callback.on_training_start(locals(), globals())  # pretrains, before any RL update
        moves[lr] = max(float((p.detach() - q).abs().max()) for p, q in zip(actor_parameters(model.policy), start))
        (child,) = callback.callbacks
        assert child.learning_rate == lr and model.learning_rate == 3e-4  # the RL rate is the model's own
    assert moves[1e-12] < 1e-9 < 1e-4 < moves[1e-2]
    with pytest.raises(ValueError, match="learning_rate must be > 0 or None, got 0"):
        LearnFromDemonstrations(learning_rate=0)


def test_learn_from_demonstrations_checks_the_algorithm():
    from stable_baselines3 import A2C

    from sb3_branching import BDQ

    with pytest.raises(ValueError, match="set every_episodes: 0"):
        LearnFromDemonstrations(every_episodes=2).check_algorithm(BDQ)
    LearnFromDemonstrations(every_episodes=0).check_algorithm(BDQ)
    with pytest.raises(ValueError, match="BDQ pretrains with its own learning_rate"):
        LearnFromDemonstrations(every_episodes=0, learning_rate=1e-4).check_algorithm(BDQ)
    with pytest.raises(ValueError, match="A2C has no pretrain"):
        LearnFromDemonstrations(pretrain_steps=1).check_algorithm(A2C)
    LearnFromDemonstrations(pretrain_steps=0).check_algorithm(A2C)  # InterleavedBC alone works with stock A2C
    LearnFromDemonstrations().check_algorithm(BPPO)
    with pytest.raises(ValueError, match="gradient_steps must be >= 0"):
        LearnFromDemonstrations(gradient_steps=-1)


# --- learning check on ViZDoom (slow) ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_doom_pretrain_beats_random_and_demo_beats_plain(tmp_path):
    """Thesis 4.2.3 on DoomNavigateDense: BC from the scripted expert's demonstrations (recorded in the MineRL format
    and loaded back) beats a random policy; BPPO_DEMO beats plain BPPO at the same number of env steps."""
    pytest.importorskip("vizdoom")
    import gymnasium as gym
    from stable_baselines3.common.monitor import Monitor

    from sb3_branching import HybridActionWrapper
    from sb3_branching.envs.vizdoom import DoomNavigateExpert

    def make():
        return HybridActionWrapper(Monitor(gym.make("sb3_branching/DoomNavigateDense-v0")))

    def evaluate(act, n=10, seed=777):
        env = make()
        env.action_space.seed(seed)
        total, (obs, _) = 0.0, env.reset(seed=seed)
        for i in range(n):
            if i:
                obs, _ = env.reset()
            while True:
                obs, r, term, trunc, _ = env.step(act(obs, env))
                total += r
                if term or trunc:
                    break
        env.close()
        return total / n

    env = make()
    record_demonstrations(env, DoomNavigateExpert(seed=0), 30, tmp_path, "DoomNavigateDense-v0", seed=0)
    demos = load_demonstrations(tmp_path, "DoomNavigateDense-v0", env=env)
    assert demos.n_episodes == 30 and demos.action_dim == 10
    kwargs = dict(n_steps=512, batch_size=64, n_epochs=4, seed=0, policy_kwargs=dict(preset="thesis"))  # thesis 4.3
    model = BPPO("MultiInputPolicy", env, **kwargs)
    model.set_logger(memory_logger()[0])
    model.pretrain(demos, gradient_steps=1000, learning_rate=1e-3, seed=0)
    greedy = lambda m: lambda obs, _: m.predict(obs, deterministic=True)[0]
    random = evaluate(lambda obs, e: e.action_space.sample())
    pretrained = evaluate(greedy(model))
    assert pretrained > random + 10, (pretrained, random)
    model.learn(2048, callback=InterleavedBC(demos, every_episodes=2, gradient_steps=50, learning_rate=1e-3, seed=0))
    plain = BPPO("MultiInputPolicy", make(), **kwargs)
    plain.learn(2048)
    demo_return, plain_return = evaluate(greedy(model)), evaluate(greedy(plain))
    assert demo_return > plain_return + 10, (demo_return, plain_return)


def test_bc_and_value_optimizers_use_fused_adam_and_take_the_same_steps():
    """Adam's fused kernel (one op for every parameter, as BDQ's optimizer) unless the user picks an implementation;
    it is the same algorithm: a few BC and critic steps end where the per-tensor loop ends, within float rounding."""
    from sb3_branching.bppo.bc import ValueTrainer

    demos = toy_demos(4)
    ends = {}
    for fused in (True, False):
        # SB3's own optimizer_kwargs for PPO are {"eps": 1e-5}: kept when choosing the per-tensor loop
        kwargs = {} if fused else dict(policy_kwargs=dict(optimizer_kwargs=dict(fused=False, eps=1e-5)))
        model = BPPO("MlpPolicy", make_toy(seed=0), seed=0, **kwargs)
        bc = BCTrainer(model.policy, demos, batch_size=16, seed=0)
        value = ValueTrainer(model.policy, demos, gamma=0.99, batch_size=16, seed=0)
        assert bool(bc.optimizer.defaults["fused"]) is fused and bool(value.optimizer.defaults["fused"]) is fused
        for _ in bc.steps(5):
            pass
        for _ in value.steps(5):
            pass
        ends[fused] = th.nn.utils.parameters_to_vector(model.policy.parameters()).detach().clone()
    start = th.nn.utils.parameters_to_vector(BPPO("MlpPolicy", make_toy(seed=0), seed=0).policy.parameters()).detach()
    assert not th.allclose(ends[True], start)  # the steps moved the weights
    th.testing.assert_close(ends[True], ends[False], rtol=0, atol=1e-5)
