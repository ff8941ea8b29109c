"""Decoded actions are elements of the env's own action space, for float16, float32 and float64 Box leaves."""

import warnings

import numpy as np
import pytest
from gymnasium import spaces
from toy_helpers import ActionSpaceEnv

from sb3_branching import DiscretizeActions, HybridActionWrapper, HybridBox
from sb3_branching.common.action_codec import ActionCodec

FLOAT_DTYPES = [np.float16, np.float32, np.float64]


def awkward_space(dtype: type) -> spaces.Dict:
    """Bounds that float32 does not hold exactly (0.1, 0.7, 1/3), a tiny positive low, a near-zero width, a point."""
    return spaces.Dict(
        {
            "steer": spaces.Box(-0.1, 0.1, (2,), dtype),
            "fire": spaces.Discrete(3),
            "mixed": spaces.Box(np.array([1e-3, -7.3, 0.3, 0.25]), np.array([0.7, 1 / 3, 0.30000001, 0.25]), dtype=dtype),
        }
    )


def random_flat_actions(box: HybridBox, n: int, seed: int) -> np.ndarray:
    """Uniform values over 1.5 times each coordinate's range, with the bounds themselves, +-1, zero and far beyond."""
    rng = np.random.default_rng(seed)
    middle = (box.low.astype(np.float64) + box.high) / 2
    half = np.maximum((box.high.astype(np.float64) - box.low) / 2, 1e-3)
    flat = rng.uniform(middle - 1.5 * half, middle + 1.5 * half, (n, box.shape[0]))
    special = np.array([box.low, box.high, -np.ones(box.shape), np.ones(box.shape), np.zeros(box.shape)])
    flat[: len(special)] = special
    flat[len(special) : len(special) + 2] = [[-1e30] * box.shape[0], [1e30] * box.shape[0]]
    pick = rng.random(flat.shape) < 0.3  # mix in exact bounds coordinate-wise
    flat = np.where(pick, np.where(rng.random(flat.shape) < 0.5, box.low, box.high), flat)
    return flat.astype(np.float32)


@pytest.mark.parametrize("normalize", [True, False], ids=["normalized", "raw"])
@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=lambda d: d.__name__)
def test_every_decoded_action_is_in_the_env_action_space(dtype, normalize):
    native = awkward_space(dtype)
    env = HybridActionWrapper(ActionSpaceEnv(native), normalize=normalize)
    flat = random_flat_actions(env.action_space, 4000, seed=1)
    batch = env.decode(flat)  # the batched decoder, row by row
    for i in range(len(flat)):
        row = {"steer": batch["steer"][i], "fire": batch["fire"][i], "mixed": batch["mixed"][i]}
        assert native.contains(row), (flat[i], row)
    env.reset(seed=0)
    for action in flat[:300]:  # through the wrapper into an env that asserts action_space.contains
        env.step(action)
    assert len(env.unwrapped.received) == 300


@pytest.mark.parametrize("normalize", [True, False], ids=["normalized", "raw"])
def test_float64_extremes_decode_to_the_exact_bounds(normalize):
    env = HybridActionWrapper(ActionSpaceEnv(spaces.Box(-0.1, 0.1, (1,), np.float64)), normalize=normalize)
    box = env.action_space
    for flat, bound in ((box.high, 0.1), (box.low, -0.1), (box.high + 1, 0.1)):
        decoded = env.decode(flat.astype(np.float32))
        assert decoded.dtype == np.float64 and decoded[0] == bound  # not 0.10000000149 (float32's 0.1)
    np.testing.assert_array_equal(env.decode(np.zeros(1, np.float32)), [0.0])


@pytest.mark.parametrize("dtype", FLOAT_DTYPES, ids=lambda d: d.__name__)
def test_encoded_native_bounds_are_in_the_hybrid_box(dtype):
    native = awkward_space(dtype)
    for normalize in (True, False):
        codec = ActionCodec(native, normalize=normalize)
        for pick in (native["steer"].low, native["steer"].high):
            action = {"steer": pick, "fire": 2, "mixed": native["mixed"].high}
            flat = codec.encode(action)
            assert codec.space.contains(flat), (normalize, flat)
            assert native.contains(codec.decode(flat))


def test_narrowed_float64_bounds_are_kept_exactly():
    native = spaces.Dict({"x": spaces.Box(-1.0, 1.0, (1,), np.float64)})
    env = HybridActionWrapper(ActionSpaceEnv(native), continuous_bounds={"x": (0.1, 0.7)})
    assert env.decode(np.array([-1.0], np.float32))["x"][0] == 0.1
    assert env.decode(np.array([1.0], np.float32))["x"][0] == 0.7


def test_discretized_float64_box_points_stay_in_its_bounds():
    env = DiscretizeActions(ActionSpaceEnv(spaces.Box(-0.1, 0.7, (2,), np.float64)), bins=5)
    env.reset(seed=0)
    for i in range(5):
        env.step(np.array([i, 4 - i]))  # the env asserts action_space.contains
    assert env.unwrapped.received[0][0] == -0.1  # float32(-0.1) < -0.1, clipped to the bound


HUGE = spaces.Dict({"fine": spaces.Box(-1, 1, (1,)), "huge": spaces.Box(-1e300, 1e300, (2,), np.float64)})


@pytest.mark.parametrize("normalize", [True, False], ids=["normalized", "raw"])
def test_bounds_beyond_float32_are_refused_naming_the_leaf(normalize):
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no "overflow encountered in cast"
        with pytest.raises(ValueError, match=r"'huge' .*beyond float32's range.*continuous_bounds=\{'huge'") as info:
            HybridActionWrapper(ActionSpaceEnv(HUGE), normalize=normalize)
    assert "unbounded" not in str(info.value)  # finite bounds are finite


def test_bounds_beyond_float32_can_be_narrowed_with_continuous_bounds():
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        env = HybridActionWrapper(ActionSpaceEnv(HUGE), continuous_bounds={"huge": (-5.0, 1e30)})
    np.testing.assert_array_equal(env.action_space.native_low, [-1, -5, -5])
    decoded = env.decode(np.array([0.0, -1.0, 1.0], np.float32))
    np.testing.assert_array_equal(decoded["huge"], [-5.0, 1e30])
    # the pair for every unbounded leaf fills only infinite sides: a finite huge bound is still refused
    with pytest.raises(ValueError, match="'huge' .*beyond float32's range"):
        HybridActionWrapper(ActionSpaceEnv(HUGE), continuous_bounds=(-5.0, 5.0))


def test_hybrid_box_refuses_bounds_beyond_float32():
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(ValueError, match=r"HybridBox: low/high has bounds beyond float32's range .*coordinate 1"):
            HybridBox([2], [-1.0, -1e300], [1.0, 1e300])
        with pytest.raises(ValueError, match=r"HybridBox: native_low/native_high .*beyond float32's range"):
            HybridBox([], -1.0, 1.0, n_continuous=1, native_low=-1e39, native_high=0.0)


def test_a_pickled_hybrid_box_rebuilds_its_affine_map():
    import copy
    import pickle

    box = HybridBox([2], -1.0, 1.0, n_continuous=1, native_low=-5.0, native_high=1e30)
    data = pickle.dumps(box)
    assert b"AffineMap" not in data  # derived state: not written into model zips
    for loaded in (pickle.loads(data), copy.deepcopy(box)):
        assert loaded == box
        np.testing.assert_array_equal(loaded.to_native(np.array([-1.0, 1.0])), [-5.0, np.float32(1e30)])
