"""
The MineRL adapters against the real ``minerl`` 0.4.4 package (its spaces, its fake env, its old-gym API).

These run in the minerl virtualenv (``make test-minerl`` builds ``.venv-minerl`` and runs them there); anywhere
without ``minerl`` the whole module is skipped.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

# (importing a submodule: without minerl, `import minerl` can find this very directory as a namespace package)
pytest.importorskip("minerl.herobraine", reason="needs the minerl package: run `make test-minerl`")
old_gym = pytest.importorskip("gym")

import gymnasium  # noqa: E402
from gymnasium.utils.env_checker import check_env as gym_check_env  # noqa: E402
from minerl.herobraine import envs as minerl_envs  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_checker import check_env as sb3_check_env  # noqa: E402

from sb3_branching import BranchingPolicy, HybridActionWrapper  # noqa: E402
from sb3_branching.common.vec_env.restart import RestartOnCrash  # noqa: E402
from sb3_branching.common.wrappers import DiscretizeActions  # noqa: E402
from sb3_branching.envs import MineRLAdapter, ReduceActionDims, make_minerl  # noqa: E402
from sb3_branching.envs.minerl import ACTION_KEYS, MINERL_ENV_IDS, MineRLEnvError  # noqa: E402

pytestmark = [pytest.mark.minerl, pytest.mark.filterwarnings("ignore::UserWarning")]


class Spy(old_gym.Wrapper):
    """An old-gym wrapper that checks every action with MineRL's own ``action_space.contains`` and records calls."""

    def __init__(self, env, fail_at=None, error_at=None):
        super().__init__(env)
        self.actions, self.seeds, self.last_obs = [], [], None
        self.fail_at, self.error_at, self.n = fail_at, error_at, 0

    def seed(self, seed=None):
        self.seeds.append(seed)
        return self.env.seed(seed)

    def reset(self, **kwargs):
        self.last_obs = self.env.reset(**kwargs)
        return self.last_obs

    def step(self, action):
        assert self.env.action_space.contains(action), f"MineRL rejects {action}"
        self.actions.append(action)
        self.n += 1
        if self.fail_at is not None and self.n == self.fail_at:
            raise ConnectionResetError("Minecraft went away")
        obs, reward, done, info = self.env.step(action)
        if self.error_at is not None and self.n == self.error_at:
            info = {"error": "Connection timed out!"}
        self.last_obs = obs
        return obs, reward, done, info


def fake_navigate_dense(**kwargs) -> Spy:
    return Spy(minerl_envs.MINERL_NAVIGATE_DENSE_V0.make(fake=True), **kwargs)


@pytest.fixture
def spy():
    return fake_navigate_dense()  # (MineRL's fake env has no game to close: its close() fails)


def test_spaces(spy):
    assert list(spy.action_space.spaces["place"].values) == ["dirt", "none"]
    env = MineRLAdapter(spy)
    assert env.version == "0.4" and env.task == "navigate" and env.max_episode_steps == 6000
    assert list(env.action_space.spaces) == list(ACTION_KEYS)
    assert env.observation_space["pov"] == gymnasium.spaces.Box(0, 255, (64, 64, 3), np.uint8)
    assert env.observation_space["vector"].dtype == np.float32
    np.testing.assert_array_equal(env.observation_space["vector"].high, [1.0, 2304 / 64])
    hybrid = HybridActionWrapper(env)
    assert len(hybrid.branch_names) == 11 and list(hybrid.action_space.nvec) == [2] * 9
    reduced = HybridActionWrapper(ReduceActionDims(env))
    assert list(reduced.action_space.nvec) == [3, 3, 3, 2, 2, 2] and len(reduced.branch_names) == 8


@pytest.mark.parametrize("env_id", MINERL_ENV_IDS)
def test_registered_ids_build_the_real_envs(env_id):
    env = gymnasium.make(f"sb3_branching/{env_id}")  # constructs the real env; only reset() would need the game
    adapter = env.unwrapped
    assert isinstance(adapter, MineRLAdapter)
    inner = adapter.minerl_env
    assert inner.spec.id == env_id
    navigate = env_id.startswith("MineRLNavigate")
    assert adapter.max_episode_steps == (6000 if navigate else 8000) == inner.spec.max_episode_steps
    assert list(env.observation_space.spaces) == (["pov", "vector"] if navigate else ["pov"])
    assert len(HybridActionWrapper(env).branch_names) == (11 if navigate else 10)
    assert len(HybridActionWrapper(ReduceActionDims(env)).branch_names) == 8
    env.close()


def test_observations(spy):
    env = MineRLAdapter(spy)
    obs, info = env.reset(seed=7)
    assert spy.seeds == [7] and info == {}
    raw = spy.last_obs
    assert isinstance(raw["compass"]["angle"], np.ndarray) and raw["compass"]["angle"].ndim == 0  # 0-d float64
    assert obs["pov"].dtype == np.uint8 and obs["pov"].shape == (64, 64, 3)
    np.testing.assert_array_equal(obs["pov"], raw["pov"])
    assert obs["vector"].dtype == np.float32
    np.testing.assert_allclose(obs["vector"], [raw["compass"]["angle"] / 180.0, raw["inventory"]["dirt"] / 64.0], rtol=1e-6)
    assert env.observation_space.contains(obs)
    env.reset()
    assert spy.seeds == [7]  # no seed: MineRL picks a new world


def test_env_checkers(spy):
    gym_check_env(MineRLAdapter(spy), skip_render_check=True)
    sb3_check_env(HybridActionWrapper(MineRLAdapter(spy)), warn=False)
    sb3_check_env(HybridActionWrapper(ReduceActionDims(MineRLAdapter(spy))), warn=False)


@pytest.mark.parametrize("reduced", [False, True])
def test_random_rollout_actions_accepted_by_minerl(spy, reduced):
    env = MineRLAdapter(spy, camera_limit=10.0)
    hybrid = HybridActionWrapper(ReduceActionDims(env) if reduced else env)
    obs, _ = hybrid.reset(seed=0)
    rng = np.random.default_rng(0)
    for i in range(200):
        flat = hybrid.action_space.sample()
        if i % 3 == 0:
            flat[-2:] = rng.normal(0.0, 100.0, 2)  # out of range: clipped to +-10
            flat[0] = 7.4  # out of range: clipped to the last category
        obs, reward, terminated, truncated, _ = hybrid.step(flat)
        assert hybrid.observation_space.contains(obs) and isinstance(reward, float)
        assert not (terminated or truncated)
    assert len(spy.actions) == 200
    cameras = np.stack([a["camera"] for a in spy.actions])
    assert np.abs(cameras).max() <= 10.0 and {a["place"] for a in spy.actions} == {"none", "dirt"}
    for _ in range(20):  # native actions too
        env.step(env.action_space.sample())


def test_conversions_agree_with_minerl(spy):
    env = MineRLAdapter(spy)
    noop = env.from_minerl_action(spy.action_space.no_op())
    assert all(np.all(np.asarray(v) == 0) for v in noop.values())  # the all-zero native action is MineRL's noop
    assert env.to_minerl_action(noop)["place"] == "none"
    spy.action_space.seed(0)
    for _ in range(100):
        sample = spy.action_space.sample()  # 0-d arrays, np.str_, float32 [pitch, yaw]
        native = env.from_minerl_action(sample)
        assert env.action_space.contains(native)
        back = env.to_minerl_action(native)
        assert spy.action_space.contains(back)
        for key, value in sample.items():
            if key == "camera":
                np.testing.assert_array_equal(back["camera"], value)
            else:
                assert back[key] == value, key
        assert native["direction"][0] == sample["camera"][1] and native["sightline"][0] == sample["camera"][0]


def test_branching_ppo_rollout(spy):
    env = HybridActionWrapper(MineRLAdapter(spy))
    model = PPO(BranchingPolicy, env, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(32)
    assert model.num_timesteps == 32 and len(spy.actions) >= 32
    obs, _ = env.reset()
    action, _ = model.predict(obs)
    env.step(action)
    reduced = HybridActionWrapper(ReduceActionDims(MineRLAdapter(fake_navigate_dense())))
    PPO(BranchingPolicy, reduced, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu").learn(16)


def test_restart_on_crash_with_minerl():
    spies = []

    def make():
        spies.append(fake_navigate_dense(fail_at=3 if len(spies) == 0 else None, error_at=2 if len(spies) == 1 else None))
        return MineRLAdapter(spies[-1])

    env = HybridActionWrapper(RestartOnCrash(make, max_restarts=2))
    env.reset(seed=0)
    flags = []
    for _ in range(6):
        *_, truncated, info = env.step(env.action_space.sample())
        flags.append(bool(info.get("env_restarted")))
        if truncated:
            env.reset()
    # the first game dies on its 3rd step (an exception), the second reports info["error"] on its 2nd (MineRLEnvError)
    assert flags == [False, False, True, False, True, False] and len(spies) == 3
    env.close()
    with pytest.raises(MineRLEnvError):
        bad = MineRLAdapter(fake_navigate_dense(error_at=1))
        bad.reset()
        bad.step(bad.action_space.sample())


def test_make_minerl():
    env = make_minerl("sb3_branching/MineRLNavigateDense-v0", fake=True, camera_limit=10.0)
    assert isinstance(env, MineRLAdapter) and env.camera_limit == 10.0
    env.reset(seed=1)
    env.close()
    wrapped = gymnasium.make("sb3_branching/MineRLNavigate-v0", fake=True, max_restarts=2)
    assert isinstance(wrapped.unwrapped, MineRLAdapter)
    assert any(isinstance(w, RestartOnCrash) for w in _wrapper_chain(wrapped))
    wrapped.reset(seed=0)
    wrapped.step(wrapped.action_space.sample())
    wrapped.close()
    with pytest.raises(ValueError, match="Navigate"):
        make_minerl("MineRLTreechop-v0", fake=True)


def _wrapper_chain(env):
    while True:
        yield env
        if not hasattr(env, "env"):
            return
        env = env.env


def test_importing_the_package_does_not_import_minerl():
    # (stable-baselines3 itself imports old gym when it is installed, for its compatibility shim: only minerl matters)
    code = "import sys, sb3_branching; assert not [m for m in sys.modules if m.split('.')[0] == 'minerl']"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.parametrize("reduced", [False, True])
def test_discretized_actions_accepted_by_minerl(spy, reduced):
    """BDQ's view (thesis 4.3: 36-point camera grid over [-180, 180]) decodes to valid MineRL actions."""
    env = MineRLAdapter(spy)
    hybrid = HybridActionWrapper(ReduceActionDims(env) if reduced else env)
    disc = DiscretizeActions(hybrid, bins=36)
    assert list(disc.action_space.nvec[-2:]) == [36, 36]
    disc.reset(seed=0)
    disc.action_space.seed(0)
    for _ in range(50):
        disc.step(disc.action_space.sample())
    cameras = np.stack([a["camera"] for a in spy.actions])
    grid = np.linspace(-180.0, 180.0, 36)
    assert np.all(np.isclose(cameras[..., None], grid).any(-1))  # every camera value is a grid point
