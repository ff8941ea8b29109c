"""Model zips from strangers: the checks before SB3's ``load`` never unpickle, and a zip naming a module that is gone
raises ModelLoadError.

The hostile zips are real: a saved model's ``data`` JSON with a ``:serialized:`` field replaced by a pickle that, when
loaded, runs ``touch MARKER`` through ``os.system``. Whether the marker file appears tells whether anything unpickled.
"""

from __future__ import annotations

import base64
import io
import json
import os
import shlex
import subprocess
import sys
import zipfile

import cloudpickle
import pytest
from stable_baselines3 import PPO
from test_saving import TESTS, build

from sb3_branching import BPPO, ModelLoadError
from sb3_branching.common.model_zip import check_model_zip, pickle_imports, serialized_imports


class _Touch:
    """Unpickling this runs ``touch <path>`` (``os.system``): the payload of a hostile zip."""

    def __init__(self, path: str):
        self.path = path

    def __reduce__(self):
        return os.system, (f"touch {shlex.quote(self.path)}",)


@pytest.fixture(scope="module")
def bppo_zip(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("bppo") / "model.zip"
    build("bppo").save(path)
    return path.read_bytes()


def _with_fields(raw: bytes, **fields: object) -> bytes:
    """The zip ``raw`` with ``data`` fields replaced: bytes become ``{":serialized:": base64(bytes)}``, anything else
    is stored as given."""
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(raw)) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            payload = src.read(info)
            if info.filename == "data":
                data = json.loads(payload)
                for key, value in fields.items():
                    text = base64.b64encode(value).decode() if isinstance(value, bytes) else value
                    data[key] = {":type:": "<class 'object'>", ":serialized:": text}
                payload = json.dumps(data).encode()
            dst.writestr(info, payload)
    return out.getvalue()


def _hostile(raw: bytes, marker, **other_fields: object) -> bytes:
    """A zip whose ``observation_space`` (the first space SB3 unpickles) touches ``marker`` when unpickled."""
    import pickle

    return _with_fields(raw, observation_space=pickle.dumps(_Touch(str(marker))), **other_fields)


def test_check_and_serialized_imports_read_a_hostile_zip_without_running_it(bppo_zip, tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "hostile.zip"
    path.write_bytes(_hostile(bppo_zip, marker))
    with open(path, "rb") as file:
        check_model_zip(file, str(path))  # a well-formed zip: accepted
    imports = serialized_imports(path)
    assert imports["observation_space"] == [f"{os.system.__module__}.system"]  # posix.system
    assert imports["policy_class"] == ["sb3_branching.common.policies.BranchingPolicy"]
    assert "gymnasium.spaces.box.Box" not in imports["observation_space"]
    assert not marker.exists()


def _serialized(raw: bytes, key: str) -> bytes:
    with zipfile.ZipFile(io.BytesIO(raw)) as archive:
        return base64.b64decode(json.loads(archive.read("data"))[key][":serialized:"])


@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        ("truncated", "pickle exhausted before seeing STOP"),
        ("not base64", "Incorrect padding"),
        ("not a string", "a JSON int, not a base64 string"),
        ("not a pickle", "opcode b'n' unknown"),
    ],
)
def test_load_refuses_a_damaged_field_before_unpickling_any(bppo_zip, tmp_path, damage, reason):
    """SB3 unpickles ``observation_space`` before it fails on ``action_space``: the check refuses the zip first."""
    action_space = _serialized(bppo_zip, "action_space")
    damaged = {"truncated": action_space[:-1], "not base64": "ab!", "not a string": 3,
               "not a pickle": b"not a pickle"}[damage]  # fmt: skip
    marker = tmp_path / "ran"
    path = tmp_path / "hostile.zip"
    path.write_bytes(_hostile(bppo_zip, marker, action_space=damaged))
    with pytest.raises(ModelLoadError) as info:
        BPPO.load(path)
    assert str(info.value).startswith(f"{path}: member 'data': field 'action_space' is not a serialized object (")
    assert reason in info.value.reason
    assert not marker.exists()


def test_sb3_load_runs_the_code_of_a_well_formed_hostile_zip(bppo_zip, tmp_path):
    """What the Security page says: the checks do not make a zip from a stranger safe, SB3's ``load`` runs it."""
    for cls in (BPPO, PPO):
        marker = tmp_path / f"ran-{cls.__name__}"
        path = tmp_path / f"hostile-{cls.__name__}.zip"
        path.write_bytes(_hostile(bppo_zip, marker))
        with pytest.raises(Exception):  # noqa: B017 (the space is os.system's exit status, 0)
            cls.load(path)
        assert marker.exists()


def test_pickle_imports_follow_the_memo_and_refuse_a_damaged_pickle():
    import pickle

    raw = pickle.dumps([os.path.join, os.path.join, zipfile.ZipFile], protocol=4)  # the second join: a memo get
    assert pickle_imports(raw) == [f"{os.path.join.__module__}.join", "zipfile.ZipFile"]
    assert pickle_imports(b"cos\nsystem\n.") == ["os.system"]  # protocol 0 (GLOBAL)
    for protocol in range(6):  # a function saved by value (older SB3 zips' schedules): its bytecode is in the pickle
        assert "cloudpickle.cloudpickle._make_function" in pickle_imports(cloudpickle.dumps(lambda x: x, protocol))
    with pytest.raises(ValueError, match="pickle exhausted before seeing STOP"):
        pickle_imports(raw[:-1])


def test_zip_whose_policy_module_is_gone_raises_model_load_error(tmp_path):
    """A model saved (in another process) with a policy class from ``my_policies.py``, loaded once that module is
    gone: one ``ModelLoadError`` naming the file, the module and the field, not a bare ``ModuleNotFoundError``."""
    (tmp_path / "my_policies.py").write_text(
        "from sb3_branching import BranchingPolicy\n\n\nclass MyPolicy(BranchingPolicy):\n    pass\n"
    )
    path = tmp_path / "model.zip"
    code = (
        f"import sys\nsys.path[:0] = [{str(tmp_path)!r}, {TESTS!r}]\n"
        "from my_policies import MyPolicy\nfrom toy_helpers import make_toy\nfrom sb3_branching import BPPO\n"
        f"BPPO(MyPolicy, make_toy(seed=0), n_steps=32, batch_size=32).save({str(path)!r})\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300, cwd=tmp_path)
    (tmp_path / "my_policies.py").unlink()
    assert "my_policies" not in sys.modules
    with pytest.raises(ModelLoadError) as info:
        BPPO.load(path)
    assert str(info.value) == (
        f"{path}: its pickled 'policy_class' name module 'my_policies', which cannot be imported (renamed, removed "
        "or not installed); install it, or pass custom_objects for these fields"
    )
    assert isinstance(info.value.__cause__, ModuleNotFoundError)


def test_load_with_every_serialized_field_given_unpickles_nothing(bppo_zip, tmp_path):
    """The Security page's recipe: ``custom_objects`` for each field :func:`serialized_imports` lists."""
    from toy_helpers import make_toy

    from sb3_branching import BranchingPolicy
    from sb3_branching.bppo.buffers import BranchRolloutBuffer

    marker = tmp_path / "ran"
    path = tmp_path / "hostile.zip"
    path.write_bytes(_hostile(bppo_zip, marker))
    env = make_toy(seed=0)
    own = {"policy_class": BranchingPolicy, "observation_space": env.observation_space,
           "action_space": env.action_space, "rollout_buffer_class": BranchRolloutBuffer,
           "lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.2}  # fmt: skip
    assert set(serialized_imports(path)) == set(own)
    model = BPPO.load(path, env=env, custom_objects=own)
    assert env.action_space.contains(model.predict(env.observation_space.sample(), deterministic=True)[0])
    assert not marker.exists()


def test_demonstrations_with_a_pickled_array_are_refused_without_running_it(tmp_path):
    """What the Security page says of demonstration ``.npz`` files: an object array (a pickle) is never loaded."""
    import numpy as np

    from sb3_branching import DatasetError, Demonstrations

    marker = tmp_path / "ran"
    path = tmp_path / "demos.npz"
    payload = np.empty(1, dtype=object)
    payload[0] = _Touch(str(marker))
    np.savez(path, observations=payload, actions=np.zeros((1, 2)), rewards=np.zeros(1), dones=np.ones(1, bool))
    with pytest.raises(DatasetError) as info:
        Demonstrations.load(path)
    assert str(info.value).startswith(f"{path} is truncated or corrupt (ValueError: Object arrays cannot be loaded")
    assert not marker.exists()
