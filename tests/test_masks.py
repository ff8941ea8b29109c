"""Discrete action masks (issue 31 item 3): the distribution, the wrappers, MaskablePPO, BPPO and BDQ."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib import MaskablePPO
from sb3_contrib.common.maskable.evaluation import evaluate_policy as maskable_evaluate
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy

from sb3_branching import BDQ, BPPO, DiscretizeActions, HybridActionWrapper, MaskableBranchingPolicy
from sb3_branching.bdq.masking import masked_q_values
from sb3_branching.common.distributions import HybridDistribution
from sb3_branching.common.masks import InvalidMaskError, random_valid_choices
from sb3_branching.envs.parameterised import SwitchesEnv

SWITCH_BIND = {f"0.{i}": [None, f"1.{i}"] for i in range(3)}


class InvalidCounter(gym.Wrapper):
    """Counts the switches turned on while their mask says they cannot be (the masks of the state acted in)."""

    def __init__(self, env):
        super().__init__(env)
        self.invalid = 0
        self.steps = 0

    def step(self, action):
        masks = self.env.unwrapped.action_masks()
        switches = np.asarray(action[0], dtype=np.int64)
        self.invalid += int(sum(not masks[2 * i + int(s)] for i, s in enumerate(switches)))
        self.steps += 1
        return self.env.step(action)


def switches(penalty=0.1, discretize=False):
    counter = InvalidCounter(SwitchesEnv(invalid_penalty=penalty))
    env = HybridActionWrapper(counter, bind=SWITCH_BIND)
    return (DiscretizeActions(env, bins=5) if discretize else env), counter


class MaskedChoiceEnv(gym.Env):
    """Discrete(4) x a Box parameter; the observation says which choices are valid, and gives masks of any form."""

    def __init__(self, masks_form="flat", empty_at=None):
        self.action_space = spaces.Dict({"pick": spaces.Discrete(4), "x": spaces.Box(-1, 1, (1,))})
        self.observation_space = spaces.Box(0, 1, (4,), dtype=np.float32)
        self.masks_form, self.empty_at, self.t = masks_form, empty_at, 0

    def _valid(self):
        valid = np.zeros(4, dtype=bool)
        valid[[self.t % 4, (self.t + 1) % 4]] = True
        if self.empty_at is not None and self.t >= self.empty_at:
            valid[:] = False
        return valid

    def action_masks(self):
        valid = self._valid()
        return {"pick": valid} if self.masks_form == "dict" else valid

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._valid().astype(np.float32), {}

    def step(self, action):
        reward = float(self._valid()[int(action["pick"])]) - 1.0
        self.t += 1
        return self._valid().astype(np.float32), reward, False, self.t >= 16, {}


# --- the distribution -------------------------------------------------------------------------------------------------
def test_masked_choices_get_probability_zero_and_the_rest_renormalise():
    dist = HybridDistribution([3, 2], 1, fixed_std=1.0)
    logits = th.tensor([[0.5, 1.0, -0.2, 0.3, 0.1]])
    dist.proba_distribution(th.cat([logits, th.zeros(1, 1)], dim=1))
    dist.apply_masking(th.tensor([[True, False, True, True, True]]))
    valid = th.tensor([0.5, -0.2])
    expected = th.log_softmax(valid, dim=0)
    actions = th.tensor([[0.0, 1.0, 0.0], [2.0, 1.0, 0.0]])
    th.testing.assert_close(dist.branch_log_prob(actions[:1])[0, 0], expected[0])
    th.testing.assert_close(dist.branch_log_prob(actions[1:])[0, 0], expected[1])
    p = expected.exp()
    th.testing.assert_close(dist.branch_entropy()[0, 0], -(p * p.log()).sum())
    dist.apply_masking(None)  # unmasked again
    th.testing.assert_close(dist.branch_log_prob(actions[:1])[0, 0], th.log_softmax(logits[0, :3], dim=0)[0])


def test_a_masked_choice_is_never_sampled_nor_the_mode():
    th.manual_seed(0)
    dist = HybridDistribution([4], 0)
    logits = th.tensor([[5.0, 0.0, 4.0, -1.0]]).expand(4000, 4)
    dist.proba_distribution(logits)
    dist.apply_masking(np.array([False, True, True, True]))  # one vector for every row
    samples = dist.sample()[:, 0]
    assert not (samples == 0).any() and (samples == 1).any() and (samples == 3).any()
    assert (dist.mode()[:, 0] == 2).all()
    _, log_prob = dist.sample_and_log_prob()
    assert th.isfinite(log_prob).all()


@pytest.mark.parametrize(
    "masks, match",
    [
        (np.ones(4, dtype=bool), r"expected \(2, 5\)"),
        (np.array([[True, True, True, False, False]] * 2), "leave discrete branch 1 no valid choice"),
    ],
)
def test_masks_that_cannot_apply_are_refused(masks, match):
    dist = HybridDistribution([3, 2], 0).proba_distribution(th.zeros(2, 5))
    with pytest.raises(InvalidMaskError, match=match):
        dist.apply_masking(masks)


def test_random_valid_choices_refuse_a_branch_without_a_valid_choice():
    with pytest.raises(InvalidMaskError, match="branch 1 no valid choice"):
        random_valid_choices(np.array([[True, False, False, False]]), np.array([2, 2]))


def test_random_valid_choices_are_valid_and_cover_every_valid_choice():
    masks = np.array([[True, False, True, False, True], [False, False, True, True, False]])
    draws = np.concatenate([random_valid_choices(masks, np.array([3, 2]), np.random.default_rng(i)) for i in range(200)])
    rows = np.tile([0, 1], 200)
    assert set(draws[rows == 0, 0]) == {0, 2} and set(draws[rows == 0, 1]) == {1}
    assert set(draws[rows == 1, 0]) == {2} and set(draws[rows == 1, 1]) == {0}


# --- the wrappers ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("form", ["flat", "dict"])
def test_the_hybrid_wrapper_gives_flat_masks_from_flat_or_per_leaf_masks(form):
    env = HybridActionWrapper(MaskedChoiceEnv(form))
    env.reset(seed=0)
    np.testing.assert_array_equal(env.action_masks(), [True, True, False, False])
    env.step(env.action_space.sample())
    np.testing.assert_array_equal(env.get_wrapper_attr("action_masks")(), [False, True, True, False])


def test_envs_without_masks_have_none_through_the_wrappers():
    env = HybridActionWrapper(gym.make("sb3_branching/ParameterisedTarget-v0"))
    assert not hasattr(env, "action_masks")
    assert not hasattr(DiscretizeActions(env, bins=3), "action_masks")
    with pytest.raises(AttributeError):
        env.get_wrapper_attr("action_masks")


def test_discretize_actions_extends_the_masks_with_every_point():
    env = DiscretizeActions(HybridActionWrapper(MaskedChoiceEnv()), bins=5)
    env.reset(seed=0)
    np.testing.assert_array_equal(env.action_masks(), [True, True, False, False] + [True] * 5)


@pytest.mark.parametrize(
    "masks, match",
    [
        (np.ones(3, dtype=bool), r"shape \(3,\); expected 4 booleans"),
        (np.array([0, 2, 1, 1]), "not booleans"),
        ({"jump": np.ones(2, dtype=bool)}, "unknown discrete leaves"),
    ],
)
def test_bad_env_masks_are_refused_naming_the_env(masks, match):
    inner = MaskedChoiceEnv()
    inner.action_masks = lambda: masks
    with pytest.raises(InvalidMaskError, match=match):
        HybridActionWrapper(inner).action_masks()


# --- stock MaskablePPO ------------------------------------------------------------------------------------------------
def test_stock_maskable_ppo_trains_evaluates_saves_and_loads_the_maskable_branching_policy(tmp_path):
    env, counter = switches(discretize=True)
    model = MaskablePPO(MaskableBranchingPolicy, env, n_steps=128, batch_size=64, seed=0)
    assert isinstance(model.policy, MaskableActorCriticPolicy)
    assert model.policy.action_dist.bindings == {3: (0, 1), 4: (1, 1), 5: (2, 1)}  # the levels, bound to "on"
    model.learn(1024)
    assert counter.steps >= 1024 and counter.invalid == 0
    mean, _ = maskable_evaluate(model, env, n_eval_episodes=3)
    assert counter.invalid == 0 and np.isfinite(mean)
    model.save(tmp_path / "maskable.zip")
    loaded = MaskablePPO.load(tmp_path / "maskable.zip", env=env)
    assert type(loaded.policy) is MaskableBranchingPolicy
    obs, _ = env.reset(seed=5)
    for _ in range(10):
        masks = env.action_masks()
        action, _ = loaded.predict(obs, action_masks=masks, deterministic=True)
        np.testing.assert_array_equal(action, model.predict(obs, action_masks=masks, deterministic=True)[0])
        obs, *_ = env.step(action)
    assert counter.invalid == 0


# --- BPPO -------------------------------------------------------------------------------------------------------------
def test_bppo_samples_only_valid_choices_and_updates_with_the_masks_it_acted_under():
    env, counter = switches()
    model = BPPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=1, seed=0)
    model.learn(768)
    assert counter.steps >= 768 and counter.invalid == 0
    buffer = model.rollout_buffer
    assert buffer.action_masks is not None and not buffer.action_masks.all()  # some choices were masked
    # the old log-probabilities the update's ratios use are the masked ones of the rollout (a fresh rollout, no update)
    model.collect_rollouts(model.env, model._init_callback(None), buffer, 256)
    assert buffer.n_recorded == 256  # recorded as the rollout drew the actions, under its masks
    recorded = buffer.old_branch_log_prob.copy()
    buffer.store_old_branch_log_prob(model.policy)
    np.testing.assert_allclose(buffer.old_branch_log_prob, recorded, atol=1e-4)
    np.testing.assert_allclose(buffer.old_branch_log_prob.sum(axis=-1), buffer.log_probs, atol=1e-4)
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, action_masks=np.array([True, False] * 3), deterministic=True)
    assert (action[:3] == 0).all()


def test_bppo_without_masking_ignores_the_masks():
    env, counter = switches()
    model = BPPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=1, seed=0, use_masking=False).learn(512)
    assert counter.invalid > 0 and model.rollout_buffer.action_masks is None


def test_masks_that_leave_a_branch_no_choice_stop_bppo_naming_the_branch():
    env = HybridActionWrapper(MaskedChoiceEnv(empty_at=5))
    model = BPPO("MlpPolicy", env, n_steps=32, batch_size=32, seed=0)
    with pytest.raises(InvalidMaskError, match="discrete branch 0 no valid choice"):
        model.learn(64)


# --- BDQ --------------------------------------------------------------------------------------------------------------
def test_bdq_acts_explores_and_warms_up_only_with_valid_choices():
    env, counter = switches(discretize=True)
    model = BDQ("MlpPolicy", env, learning_starts=100, buffer_size=1000, exploration_fraction=0.9, seed=0)
    model.learn(600)
    assert counter.steps >= 600 and counter.invalid == 0
    stored = model.replay_buffer.next_action_masks
    assert stored is not None and not stored[:600].all()
    batch = model.replay_buffer.sample(16)
    assert batch.next_action_masks is not None and batch.next_action_masks.shape == (16, 21)


def test_bdq_target_argmax_keeps_to_the_next_states_valid_choices():
    q = th.tensor([[[1.0, 5.0, 2.0], [0.5, 0.1, -float("inf")]]])  # branch 1 has 2 choices (padding at -inf)
    masks = th.tensor([[True, False, True, False, True]])
    masked = masked_q_values(q, masks, np.array([3, 2]))
    assert masked.argmax(dim=-1).tolist() == [[2, 1]]
    env, _ = switches(discretize=True)
    model = BDQ("MlpPolicy", env, learning_starts=0, buffer_size=200, seed=0)
    obs = th.as_tensor(np.stack([env.observation_space.sample() for _ in range(4)]))
    rewards, dones = th.zeros(4, 1), th.zeros(4, 1)
    online = model.q_net.q_values(obs)
    # mask out every branch's online argmax but one other choice: the target must use the best valid choice
    best = online.argmax(dim=-1)
    masks = th.ones(4, 21, dtype=th.bool)
    offsets = np.concatenate([[0], np.cumsum(model._nvec)[:-1]])
    for b, offset in enumerate(offsets):
        masks[th.arange(4), offset + best[:, b]] = False
    targets = model._td_targets(obs, rewards, dones, 0.99, masks)
    target_q = model.q_net_target.q_values(obs)
    choice = masked_q_values(online, masks, model._nvec).argmax(dim=-1)
    expected = 0.99 * target_q.gather(-1, choice.unsqueeze(-1)).squeeze(-1).mean(dim=1, keepdim=True)
    th.testing.assert_close(targets, expected.expand(-1, len(model._nvec)))
    assert not th.equal(choice, best)


class EveryLeafMaskEnv(gym.Env):
    """Every discrete leaf kind, masked per leaf: the masks forbid one value of each leaf (checked on every step)."""

    def __init__(self):
        self.action_space = spaces.Dict(
            {
                "pick": spaces.Discrete(3, start=1),
                "pair": spaces.MultiDiscrete([2, 3]),
                "flags": spaces.MultiBinary(2),
                "level": spaces.Box(0, 2, (1,), dtype=np.int64),
                "x": spaces.Box(-1, 1, (1,)),
            }
        )
        self.observation_space = spaces.Box(0, 1, (2,), dtype=np.float32)
        self.forbidden_taken = 0
        self.steps = 0
        self.t = 0

    def action_masks(self):
        return {
            "pick": np.array([True, False, True]),  # value 2 (choice 1) is invalid
            "pair": np.array([False, True, True, True, False]),  # pair[0] = 0 and pair[1] = 2 are invalid
            "flags": np.array([True, False, True, True]),  # flags[0] = 1 is invalid
            "level": np.array([True, True, False]),  # level 2 is invalid
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, dtype=np.float32), {}

    def step(self, action):
        assert self.action_space.contains(action), action
        self.forbidden_taken += int(action["pick"] == 2) + int(action["pair"][0] == 0) + int(action["pair"][1] == 2)
        self.forbidden_taken += int(action["flags"][0] == 1) + int(action["level"][0] == 2)
        self.t += 1
        self.steps += 1
        return np.zeros(2, dtype=np.float32), 0.0, False, self.t >= 10, {}


def test_per_leaf_masks_of_every_discrete_leaf_kind_are_laid_out_in_branch_order_and_never_taken():
    inner = EveryLeafMaskEnv()
    env = HybridActionWrapper(inner)
    names = env.branch_names
    flat = env.action_masks()
    # the flat vector follows the discrete branches: each branch's choices, in branch order
    nvec = env.action_space.nvec
    per_branch = dict(zip(names, np.split(flat, np.cumsum(nvec)[:-1])))
    np.testing.assert_array_equal(per_branch["pick"], [True, False, True])
    np.testing.assert_array_equal(per_branch["pair[0]"], [False, True])
    np.testing.assert_array_equal(per_branch["pair[1]"], [True, True, False])
    np.testing.assert_array_equal(per_branch["flags[0]"], [True, False])
    np.testing.assert_array_equal(per_branch["level[0]"], [True, True, False])
    model = BPPO("MlpPolicy", env, n_steps=500, batch_size=100, n_epochs=1, seed=0).learn(1000)
    assert inner.steps >= 1000 and inner.forbidden_taken == 0
    with th.no_grad():
        samples = model.policy.get_distribution(th.zeros(2000, 2), th.as_tensor(flat)).sample()
    for row in samples[:200]:
        native = env.decode(row.numpy())
        assert native["pick"] != 2 and native["pair"][0] != 0 and native["pair"][1] != 2
        assert native["flags"][0] != 1 and native["level"][0] != 2
