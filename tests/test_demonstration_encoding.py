"""Demonstrations record their action encoding; a model refuses demonstrations recorded in another one."""

import warnings
import zipfile

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from toy_helpers import ActionSpaceEnv, make_toy, record_random_toy_episodes

from sb3_branching import BDQ, BPPO, DatasetError, Demonstrations, DiscretizeActions, HybridActionWrapper
from sb3_branching.bppo.callbacks import InterleavedBC
from sb3_branching.envs.minerl import load_demonstrations

STEER = spaces.Dict({"fire": spaces.Discrete(2), "steer": spaces.Box(-7.5, 7.5, (1,))})


def steer_env(normalize: bool) -> HybridActionWrapper:
    return HybridActionWrapper(ActionSpaceEnv(STEER), normalize=normalize)


def expert_demos(normalize: bool, n: int = 16) -> Demonstrations:
    """An expert that fires and steers 7.5 units to the right, encoded by a ``normalize`` wrapper."""
    env = steer_env(normalize)
    flat = env.encode({"fire": np.ones(n, np.int64), "steer": np.full((n, 1), 7.5)})
    obs = np.random.default_rng(0).uniform(-1, 1, (n + 1, 2)).astype(np.float32)
    dones = np.zeros(n, dtype=bool)
    dones[-1] = True
    return Demonstrations(obs[:-1], flat, np.ones(n), obs[1:], dones, encoding=env.action_space)


def steer_model(normalize: bool) -> BPPO:
    return BPPO("MlpPolicy", steer_env(normalize), n_steps=16, batch_size=8, seed=0)


def parameters(model: BPPO) -> list[th.Tensor]:
    return [p.detach().clone() for p in model.policy.parameters()]


# --- the file records the encoding ------------------------------------------------------------------------------------
@pytest.mark.parametrize("normalize", [True, False], ids=["normalized", "raw"])
def test_save_and_load_keep_the_encoding(tmp_path, normalize):
    demos = expert_demos(normalize)
    path = str(tmp_path / "expert.npz")
    demos.save(path)
    with zipfile.ZipFile(path) as archive:
        assert {"encoding/nvec.npy", "encoding/native_low.npy", "encoding/native_high.npy"} <= set(archive.namelist())
    loaded = Demonstrations.load(path)
    assert loaded.encoding == steer_env(normalize).action_space
    assert loaded.encoding != steer_env(not normalize).action_space
    assert loaded.encoding.normalized is normalize and loaded.source == path
    assert loaded[3:5].encoding == loaded.encoding and loaded.sample(4, rng=0).source == path


def test_bindings_are_part_of_the_recorded_encoding(tmp_path):
    native = spaces.Tuple((spaces.Discrete(2), spaces.Tuple((spaces.Box(-1, 1, (1,)), spaces.Box(0, 3, (1,))))))
    box = HybridActionWrapper(ActionSpaceEnv(native), bind={"0": "1"}).action_space
    assert box.bindings  # (the parameters are bound to the choices)
    demos = Demonstrations(np.zeros((2, 2)), np.zeros((2, 3)), np.zeros(2), np.zeros((2, 2)), [False, True], encoding=box)
    demos.save(tmp_path / "bound.npz")
    loaded = Demonstrations.load(tmp_path / "bound.npz")
    assert loaded.encoding == box and loaded.encoding.bindings == box.bindings


def test_an_incomplete_encoding_is_a_dataset_error_naming_the_file(tmp_path):
    expert_demos(True).save(tmp_path / "expert.npz")
    with np.load(tmp_path / "expert.npz") as data:
        arrays = {k: data[k] for k in data.files if k != "encoding/native_high"}
    np.savez_compressed(tmp_path / "damaged.npz", **arrays)
    with pytest.raises(DatasetError, match=r"damaged.npz has an incomplete action encoding: no encoding/native_high"):
        Demonstrations.load(tmp_path / "damaged.npz")


def test_encoding_must_be_a_hybrid_box():
    with pytest.raises(TypeError, match="encoding must be the HybridBox"):
        Demonstrations(np.zeros((1, 2)), np.zeros((1, 2)), [0], np.zeros((1, 2)), [True], encoding=spaces.Discrete(2))


def test_concatenate_keeps_one_encoding_and_refuses_two():
    normalized, raw = expert_demos(True), expert_demos(False)
    assert (normalized + normalized[:4]).encoding == normalized.encoding
    with pytest.raises(ValueError, match="Cannot concatenate Demonstrations in the action encodings"):
        normalized + raw
    unknown = Demonstrations(raw.observations, raw.actions, raw.rewards, raw.next_observations, raw.dones)
    assert (raw + unknown).encoding is None  # a part of unknown encoding makes the whole unknown


# --- where demonstrations meet a model --------------------------------------------------------------------------------
def test_pretrain_refuses_normalized_demonstrations_for_a_raw_model(tmp_path):
    """The issue's case: normalised 1.0 (7.5 units) fits every bound of a raw model, which would clone 1.0 units."""
    path = str(tmp_path / "expert.npz")
    expert_demos(True).save(path)
    demos = Demonstrations.load(path)
    model = steer_model(False)
    before = parameters(model)
    with pytest.raises(ValueError, match=r"from .*expert\.npz were recorded in the action encoding") as info:
        model.pretrain(demos, gradient_steps=2, batch_size=4)
    message = str(info.value)
    assert str(demos.encoding) in message and str(model.action_space) in message
    assert "differ only in normalize" in message and "to_encoding" in message
    assert all(th.equal(a, b) for a, b in zip(before, parameters(model)))  # nothing trained
    model.pretrain(demos.to_encoding(model.action_space), gradient_steps=2, batch_size=4)  # the fix it names


def test_interleaved_bc_refuses_another_encoding():
    model = steer_model(True)
    with pytest.raises(ValueError, match="were recorded in the action encoding"):
        InterleavedBC(expert_demos(False)).init_callback(model)
    InterleavedBC(expert_demos(True)).init_callback(model)


def test_bdq_refuses_hybrid_vectors_of_an_env_without_its_discretisation():
    env = make_toy(seed=0)
    flat = np.tile(np.array([[1, 1, 0.0]], np.float32), (4, 1))  # a HybridBox vector: button 1, sign 1, steer 0
    obs = np.zeros((4, *env.observation_space.shape), np.float32)
    demos = Demonstrations(obs, flat, np.zeros(4), obs, [False] * 3 + [True], encoding=env.action_space)
    model = BDQ("MlpPolicy", DiscretizeActions(env, bins=3), buffer_size=64, learning_starts=0)
    with pytest.raises(ValueError, match=r"recorded in the action encoding HybridBox.*the model acts in MultiDiscrete"):
        model.set_demonstrations(demos)
    assert not model.has_demonstrations


def test_a_file_saved_without_an_encoding_loads_and_warns_once(tmp_path):
    """A file in the format of earlier releases: no encoding arrays. Unknown: trusted, with one warning."""
    demos = expert_demos(False)
    path = str(tmp_path / "old.npz")
    np.savez_compressed(
        path,
        actions=demos.actions,
        rewards=demos.rewards,
        dones=demos.dones,
        episode_starts=demos.episode_starts,
        observations=demos.observations,
        next_observations=demos.next_observations,
    )
    old = Demonstrations.load(path)
    assert old.encoding is None and old.source == path
    model = steer_model(False)
    with pytest.warns(UserWarning, match=r"old\.npz records no action encoding") as record:
        model.pretrain(old, gradient_steps=1, batch_size=4)
        InterleavedBC(old).init_callback(model)
    assert sum("records no action encoding" in str(w.message) for w in record) == 1


def test_demonstrations_built_in_memory_without_an_encoding_pass_silently():
    demos = expert_demos(False)
    unknown = Demonstrations(demos.observations, demos.actions, demos.rewards, demos.next_observations, demos.dones)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        steer_model(False).pretrain(unknown, gradient_steps=1, batch_size=4)


def test_to_encoding_converts_between_normalized_and_raw_units():
    normalized = expert_demos(True)
    np.testing.assert_array_equal(normalized.actions[:, 1], 1.0)
    raw = normalized.to_encoding(steer_env(False).action_space)
    np.testing.assert_array_equal(raw.actions, expert_demos(False).actions)  # 7.5 units, fire kept
    assert raw.encoding == steer_env(False).action_space
    np.testing.assert_array_equal(raw.to_encoding(normalized.encoding).actions, normalized.actions)
    other = HybridActionWrapper(ActionSpaceEnv(spaces.Dict({"fire": spaces.Discrete(2), "steer": spaces.Box(-1, 1, (1,))})))
    with pytest.raises(ValueError, match="cannot be converted .*same native action space"):
        normalized.to_encoding(other.action_space)


# --- the MineRL-format loader -----------------------------------------------------------------------------------------
def test_load_demonstrations_records_the_env_encoding(tmp_path):
    env = record_random_toy_episodes(tmp_path, 1)
    demos = load_demonstrations(tmp_path, "HybridTargetPixels-v0", env=env)
    assert demos.encoding == env.action_space
    discretized = load_demonstrations(tmp_path, "HybridTargetPixels-v0", env=DiscretizeActions(env, bins=3))
    assert discretized.encoding is None  # bin indices: no HybridBox encoding
    demos.save(tmp_path / "saved.npz")
    assert Demonstrations.load(tmp_path / "saved.npz").encoding == env.action_space
