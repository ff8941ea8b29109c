"""Checkpoints survive a save that fails mid-write, and damaged model zips and replay buffers raise ModelLoadError.

The failed saves are real: a child process lowers its file-size limit (``RLIMIT_FSIZE``) below the file's size and
ignores ``SIGXFSZ``, so the write that crosses the limit raises ``OSError(EFBIG)`` part-way through the file.
"""

from __future__ import annotations

import errno
import io
import os
import pickle
import struct
import subprocess
import sys
import warnings
import zipfile

import numpy as np
import pytest
import torch as th
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from toy_helpers import make_toy

import sb3_branching
from sb3_branching import BDQ, BPPO, BranchingPolicy, DiscretizeActions, ModelLoadError
from sb3_branching.common.save_util import AtomicSaveVecNormalize, atomic_path
from sb3_branching.zoo.registry import AtomicSaveA2C, AtomicSavePPO, register_algorithms

resource = pytest.importorskip("resource")  # POSIX only (file-size limits)

TESTS = os.path.dirname(os.path.abspath(__file__))
KINDS = ("bppo", "bdq", "ppo", "a2c")


def build(kind: str, seed: int = 0, normalize: bool = False):
    """A small model of ``kind`` (``ppo``/``a2c``: the classes ``--algo ppo``/``a2c`` train; ``stock-ppo``: SB3's)."""
    if kind == "bdq":
        return BDQ("MlpPolicy", DiscretizeActions(make_toy(seed=seed), bins=5), buffer_size=300, learning_starts=10_000,
                   seed=seed)  # fmt: skip
    env = DummyVecEnv([lambda: make_toy(seed=seed)])
    if normalize:
        env = VecNormalize(env)
    if kind == "bppo":
        return BPPO("MlpPolicy", env, n_steps=32, batch_size=32, seed=seed)
    cls = {"ppo": register_algorithms()["ppo"], "a2c": register_algorithms()["a2c"], "stock-ppo": PPO}[kind]
    return cls(BranchingPolicy, env, n_steps=32, seed=seed, **({"batch_size": 32} if issubclass(cls, PPO) else {}))


def _state(model) -> dict[str, th.Tensor]:
    return {k: v.clone() for k, v in model.policy.state_dict().items()}


def _assert_same_state(model, state: dict[str, th.Tensor]) -> None:
    loaded = model.policy.state_dict()
    assert loaded.keys() == state.keys()
    for key, value in state.items():
        th.testing.assert_close(loaded[key], value, rtol=0, atol=0, msg=key)


def _save_in_child(kind: str, what: str, path: str, limit: int) -> None:
    """Build a different model (seed 1) in a child process and save it to ``path`` with a file-size limit of
    ``limit`` bytes; assert that the save failed with ``EFBIG``."""
    code = (
        "import resource, signal, sys\n"
        f"sys.path.insert(0, {TESTS!r})\n"
        "from test_saving import build\n"
        "kind, what, path, limit = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])\n"
        "model = build(kind, seed=1, normalize=what == 'vecnormalize')\n"
        "model.learn(64)\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))\n"
        "try:\n"
        "    if what == 'model':\n"
        "        model.save(path)\n"
        "    elif what == 'replay_buffer':\n"
        "        model.save_replay_buffer(path)\n"
        "    else:\n"
        "        model.get_vec_normalize_env().save(path)\n"
        "except OSError as exc:\n"
        "    print('errno', exc.errno)\n"
        "    sys.exit(0)\n"
        "sys.exit('the save did not fail')\n"
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", code, kind, what, path, str(limit)], capture_output=True, text=True,
                         timeout=300, env=env)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"errno {errno.EFBIG}" in out.stdout


# --- a failed save keeps the previous file --------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_failed_save_keeps_the_previous_checkpoint(kind, tmp_path):
    model = build(kind)
    model.learn(64)
    path = tmp_path / "model.zip"
    model.save(path)
    size, state = path.stat().st_size, _state(model)
    _save_in_child(kind, "model", str(path), limit=size // 2)
    assert os.listdir(tmp_path) == ["model.zip"]  # no temporary file left
    assert path.stat().st_size == size
    loaded = type(model).load(path)
    _assert_same_state(loaded, state)
    assert not th.equal(loaded.policy.state_dict()[next(iter(state))], _state(build(kind, seed=1))[next(iter(state))])


def test_stock_sb3_save_destroys_the_checkpoint_under_the_same_limit(tmp_path):
    """The failure above is real and mid-write: SB3's own save, under the same limit, truncates the old zip."""
    model = build("stock-ppo")
    path = tmp_path / "model.zip"
    model.save(path)
    limit = path.stat().st_size // 2
    _save_in_child("stock-ppo", "model", str(path), limit=limit)
    assert path.stat().st_size == limit
    with pytest.raises(AssertionError, match="No data found"):  # the torch zip stored inside is found instead
        PPO.load(path)
    with pytest.raises(ModelLoadError, match=f"{limit} bytes not ending with a zip directory"):
        AtomicSavePPO.load(path)


def test_failed_replay_buffer_save_keeps_the_previous_file(tmp_path):
    model = build("bdq")
    model.learn(64)
    path = tmp_path / "replay_buffer.pkl"
    model.save_replay_buffer(path)
    observations = model.replay_buffer.observations.copy()
    _save_in_child("bdq", "replay_buffer", str(path), limit=path.stat().st_size // 2)
    assert os.listdir(tmp_path) == ["replay_buffer.pkl"]
    other = build("bdq", seed=1)
    other.load_replay_buffer(path)
    np.testing.assert_array_equal(other.replay_buffer.observations, observations)
    assert other.replay_buffer.pos == 64


def test_failed_vecnormalize_save_keeps_the_previous_statistics(tmp_path):
    model = build("bppo", normalize=True)
    model.learn(64)
    stats = model.get_vec_normalize_env()
    assert isinstance(stats, AtomicSaveVecNormalize) and isinstance(stats, VecNormalize)
    path = tmp_path / "vecnormalize.pkl"
    stats.save(path)  # what rl-zoo3 and SB3's CheckpointCallback call
    mean = stats.obs_rms.mean.copy()
    _save_in_child("bppo", "vecnormalize", str(path), limit=path.stat().st_size // 2)
    assert os.listdir(tmp_path) == ["vecnormalize.pkl"]
    loaded = VecNormalize.load(str(path), DummyVecEnv([make_toy]))
    assert type(loaded) is VecNormalize  # the file is VecNormalize's own pickle
    np.testing.assert_array_equal(loaded.obs_rms.mean, mean)
    assert not np.allclose(mean, 0.0)


def test_vecnormalize_view_is_the_wrapper():
    model = build("bppo", normalize=True)
    view, wrapper = model.get_vec_normalize_env(), model.env
    assert view.obs_rms is wrapper.obs_rms
    view.training = False  # writes go to the wrapper
    assert wrapper.training is False
    assert type(pickle.loads(pickle.dumps(view))) is VecNormalize
    assert build("bppo").get_vec_normalize_env() is None


def test_checkpoint_callback_writes_whole_files(tmp_path):
    model = build("ppo", normalize=True)
    callback = CheckpointCallback(32, str(tmp_path), save_vecnormalize=True)
    model.learn(64, callback=callback)
    assert sorted(os.listdir(tmp_path)) == [
        "rl_model_32_steps.zip",
        "rl_model_64_steps.zip",
        "rl_model_vecnormalize_32_steps.pkl",
        "rl_model_vecnormalize_64_steps.pkl",
    ]
    assert PPO.load(tmp_path / "rl_model_64_steps.zip").num_timesteps == 64  # stock PPO reads them
    VecNormalize.load(str(tmp_path / "rl_model_vecnormalize_64_steps.pkl"), DummyVecEnv([make_toy]))


def test_atomic_path_removes_the_temporary_file_on_any_error(tmp_path):
    target = tmp_path / "f.bin"
    target.write_bytes(b"old")
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as tmp:
        assert os.path.dirname(tmp) == str(tmp_path) and os.path.basename(tmp).startswith(".f.bin.")
        with open(tmp, "wb") as fh:
            fh.write(b"new, half written")
        raise KeyboardInterrupt
    assert os.listdir(tmp_path) == ["f.bin"] and target.read_bytes() == b"old"
    with atomic_path(target) as tmp, open(tmp, "wb") as fh:
        fh.write(b"new")
    assert os.listdir(tmp_path) == ["f.bin"] and target.read_bytes() == b"new"


def test_save_paths_follow_sb3(tmp_path):
    """Paths as SB3's savers resolve them: ``.zip``/``.pkl`` added, missing folders created, the umask respected."""
    model = build("bdq")
    with pytest.warns(UserWarning, match="does not exist"):
        model.save(tmp_path / "new" / "model")
    model.save_replay_buffer(str(tmp_path / "new" / "buffer"))
    assert sorted(os.listdir(tmp_path / "new")) == ["buffer.pkl", "model.zip"]
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "new" / "model.zip").stat().st_mode & 0o777 == 0o666 & ~umask
    BDQ.load(tmp_path / "new" / "model")  # found as model.zip, as SB3 does
    model.load_replay_buffer(tmp_path / "new" / "buffer")
    file = io.BytesIO()
    model.save(file)  # a file object is written as SB3 writes it
    file.seek(0)
    _assert_same_state(BDQ.load(file), _state(model))


def test_stock_classes_for_the_cli():
    algos = register_algorithms()
    assert algos["ppo"] is AtomicSavePPO and algos["a2c"] is AtomicSaveA2C
    assert issubclass(AtomicSavePPO, PPO) and issubclass(AtomicSaveA2C, A2C)
    import rl_zoo3

    assert rl_zoo3.ALGOS["ppo"] is AtomicSavePPO and rl_zoo3.ALGOS["bppo"] is BPPO


# --- damaged zips ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module", params=["bppo", "bdq"])
def saved(request, tmp_path_factory):
    """(algorithm class, the bytes of one of its zips)."""
    model = build(request.param)
    path = tmp_path_factory.mktemp(request.param) / "model.zip"
    model.save(path)
    return type(model), path.read_bytes()


def _without(raw: bytes, member: str) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(raw)) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            if info.filename != member:
                dst.writestr(info, src.read(info))
    return out.getvalue()


def _replaced(raw: bytes, member: str, content: bytes) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(raw)) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            dst.writestr(info, content if info.filename == member else src.read(info))
    return out.getvalue()


def _bit_flipped(raw: bytes, member: str) -> bytes:
    """Flip one bit in the middle of ``member``'s stored bytes (SB3 stores members uncompressed)."""
    info = zipfile.ZipFile(io.BytesIO(raw)).getinfo(member)
    name_length, extra_length = struct.unpack("<HH", raw[info.header_offset + 26 : info.header_offset + 30])
    position = info.header_offset + 30 + name_length + extra_length + info.compress_size // 2
    out = bytearray(raw)
    out[position] ^= 0x04
    return bytes(out)


def _load_error(cls, tmp_path, content: bytes) -> ModelLoadError:
    path = tmp_path / "damaged.zip"
    path.write_bytes(content)
    with pytest.raises(ModelLoadError) as info:
        cls.load(path)
    assert info.value.path == str(path) and str(info.value).startswith(f"{path}: ")
    return info.value


@pytest.mark.parametrize("keep", [0.0, 0.01, 0.5, 0.999])
def test_truncated_zip(saved, keep, tmp_path):
    cls, raw = saved
    error = _load_error(cls, tmp_path, raw[: int(len(raw) * keep)])
    if keep == 0.0:
        assert error.reason == "is empty (0 bytes), not a model zip"
    else:
        size = int(len(raw) * keep)
        assert error.reason == f"is not a complete zip archive: {size} bytes not ending with a zip directory (truncated?)"


@pytest.mark.parametrize(
    ("member", "role"),
    [("data", "the model's class parameters (JSON)"), ("policy.pth", "the policy weights"),
     ("policy.optimizer.pth", "the policy.optimizer state")],
)  # fmt: skip
def test_zip_with_a_member_removed(saved, member, role, tmp_path):
    cls, raw = saved
    error = _load_error(cls, tmp_path, _without(raw, member))
    assert error.reason.startswith(f"no {member!r} member ({role}); the zip has [")


@pytest.mark.parametrize("member", ["data", "policy.pth", "policy.optimizer.pth"])
def test_zip_with_a_flipped_bit(saved, member, tmp_path):
    cls, raw = saved
    error = _load_error(cls, tmp_path, _bit_flipped(raw, member))
    assert error.reason == f"member {member!r} is corrupt (Bad CRC-32 for file {member!r})"


def test_zip_with_a_damaged_directory(saved, tmp_path):
    cls, raw = saved
    directory = zipfile.ZipFile(io.BytesIO(raw)).start_dir
    damaged = bytearray(raw)
    damaged[directory + 6] = 0xFF  # "version needed to extract" of the first entry: 25.5
    assert _load_error(cls, tmp_path, bytes(damaged)).reason == "its zip directory is damaged (zip file version 25.5)"
    damaged = bytearray(raw)
    damaged[directory + 10] = 0x63  # compression method of the first entry ("data"): unknown
    reason = _load_error(cls, tmp_path, bytes(damaged)).reason
    assert reason == "member 'data' is corrupt (That compression method is not supported)"


def test_zip_whose_data_is_not_sb3_json(saved, tmp_path):
    cls, raw = saved
    assert "member 'data' is not SB3's JSON" in _load_error(cls, tmp_path, _replaced(raw, "data", b"{oops")).reason
    no_space = _replaced(raw, "data", b'{"policy_class": {}, "observation_space": {}}')
    assert _load_error(cls, tmp_path, no_space).reason == "member 'data' has no 'action_space'"
    assert "holds a JSON list" in _load_error(cls, tmp_path, _replaced(raw, "data", b"[]")).reason


def test_not_a_zip_and_a_file_object(saved, tmp_path):
    cls, raw = saved
    assert "is not a complete zip archive" in _load_error(cls, tmp_path, b"hello, not a zip").reason
    with pytest.raises(ModelLoadError, match="no 'policy.pth' member"):
        cls.load(io.BytesIO(_without(raw, "policy.pth")))
    with pytest.raises(FileNotFoundError, match="nor"):
        cls.load(tmp_path / "missing")
    assert issubclass(ModelLoadError, ValueError) and "ModelLoadError" in sb3_branching.__all__


def test_stock_ppo_of_the_cli_raises_the_same_error(tmp_path):
    model = build("ppo")
    model.save(tmp_path / "m.zip")
    raw = (tmp_path / "m.zip").read_bytes()
    error = _load_error(AtomicSavePPO, tmp_path, _without(raw, "policy.optimizer.pth"))
    assert error.reason.startswith("no 'policy.optimizer.pth' member")


# --- the package version -------------------------------------------------------------------------------------------
def test_zips_record_the_package_version_and_load_with_stock_sb3(tmp_path):
    model = build("ppo")
    model.save(tmp_path / "m.zip")
    in_memory = io.BytesIO()
    model.save(in_memory)
    for raw in ((tmp_path / "m.zip").read_bytes(), in_memory.getvalue()):
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:
            assert archive.read("_sb3_branching_version").decode() == sb3_branching.__version__
    assert isinstance(PPO.load(tmp_path / "m.zip").policy, BranchingPolicy)  # SB3 ignores the member
    assert isinstance(PPO.load(io.BytesIO(in_memory.getvalue())).policy, BranchingPolicy)


def _version_warnings(cls, path) -> list[warnings.WarningMessage]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cls.load(path)
    return [w for w in caught if "saved by sb3_branching" in str(w.message)]


def test_load_by_another_version_warns_once_naming_the_file_and_both_versions(saved, tmp_path):
    cls, raw = saved
    path = tmp_path / "other.zip"
    path.write_bytes(_replaced(raw, "_sb3_branching_version", b"0.0.1"))
    caught = _version_warnings(cls, path)
    assert [str(w.message) for w in caught] == [
        f"{path}: saved by sb3_branching 0.0.1, loaded by sb3_branching {sb3_branching.__version__}; "
        "check the CHANGELOG for changes between them"
    ]
    assert caught[0].filename == __file__  # points at the caller's load
    path.write_bytes(raw)
    assert _version_warnings(cls, path) == []  # the same version
    path.write_bytes(_without(raw, "_sb3_branching_version"))  # a zip of a release that did not record it
    assert _version_warnings(cls, path) == []


# --- damaged replay buffers -----------------------------------------------------------------------------------------
def test_damaged_replay_buffer(tmp_path):
    model = build("bdq")
    model.learn(64)
    model.save_replay_buffer(tmp_path / "rb.pkl")
    raw = (tmp_path / "rb.pkl").read_bytes()
    buffer = model.replay_buffer
    cases = {
        "truncated.pkl": (raw[: len(raw) // 2], "cannot be unpickled: truncated or not a replay buffer"),
        "empty.pkl": (b"", "cannot be unpickled: truncated or not a replay buffer (EOFError"),
        "zip.pkl": (b"PK\x03\x04 not a pickle", "cannot be unpickled: truncated or not a replay buffer"),
        "dict.pkl": (pickle.dumps({"observations": 1}), "holds a dict, not a replay buffer"),
        "renamed.pkl": (raw.replace(b"PrioritizedReplayBuffer", b"PrioritizedReplayBuffe_", 1), "cannot be unpickled"),
    }
    for name, (content, reason) in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ModelLoadError) as info:
            model.load_replay_buffer(tmp_path / name)
        assert str(info.value).startswith(f"{tmp_path / name}: {reason}")
        assert model.replay_buffer is buffer  # the model keeps the buffer it had


# --- the CLI --------------------------------------------------------------------------------------------------------
def test_cli_checkpoints_load_with_stock_ppo_and_enjoy_names_a_damaged_zip(tmp_path, monkeypatch, capsys):
    """``train --algo ppo`` (AtomicSavePPO) writes whole zips that stock ``PPO.load`` reads, without temporary files;
    ``enjoy`` on a truncated zip is one line naming it (exit 2), and writes no test log."""
    from sb3_branching.zoo import cli

    monkeypatch.chdir(tmp_path)
    env_id = "sb3_branching/HybridTarget-v0"
    cli.main(["train", "--algo", "ppo", "--env", env_id, "-n", "64", "--seed", "0", "--eval-freq", "-1",
              "--save-freq", "32", "-f", "logs", "-params", "n_steps:32", "batch_size:32", "--verbose", "0"])  # fmt: skip
    run = tmp_path / "logs" / "ppo" / "sb3_branching-HybridTarget-v0_1"
    zips = sorted(p.name for p in run.glob("*.zip"))
    assert zips == ["rl_model_32_steps.zip", "rl_model_64_steps.zip", "sb3_branching-HybridTarget-v0.zip"]
    assert not [p for p in run.rglob("*") if p.name.endswith(".tmp")]
    final = run / "sb3_branching-HybridTarget-v0.zip"
    assert PPO.load(final).num_timesteps == 64
    raw = final.read_bytes()
    final.write_bytes(raw[: len(raw) // 3])
    with pytest.raises(SystemExit) as info:
        cli.main(["enjoy", "--algo", "ppo", "--env", env_id, "-f", "logs", "--episodes", "1"])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"python -m sb3_branching enjoy: error: {final.relative_to(tmp_path)}: is not a complete zip archive: "
        f"{len(raw) // 3} bytes not ending with a zip directory (truncated?)"
    )
    assert not (run / "tests").exists()
