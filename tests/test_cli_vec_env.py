"""
``python -m sb3_branching train --vec-env {dummy,subproc,ray}``, ``--n-envs`` and the RayVecEnv arguments (flags and
the entry's ``ray_vec_env_kwargs``): bad values are one-line errors before anything is created, the entry key never
reaches rl-zoo3, and the class reaches rl-zoo3's ``ExperimentManager`` only for the run. The run on a Ray cluster is
in ``tests/test_ray_vec_env.py``.
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import subprocess
import sys
import threading
import time

import pytest
import yaml
from rl_zoo3.exp_manager import ExperimentManager

import sb3_branching  # noqa: F401  (registers the ids)
from sb3_branching.common.vec_env import SubprocVecEnv
from sb3_branching.common.vec_env.ray_vec_env import RayVecEnv
from sb3_branching.zoo import cli
from sb3_branching.zoo.registry import HYPERPARAMS_DIR, RAY_ENTRY_KEY
from sb3_branching.zoo.vec_env import VecEnvChoice, add_vec_env_flags, drop_option, vec_env_choice, zoo_vec_env

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOY = "sb3_branching/HybridTarget-v0"
TRAIN = ["train", "--algo", "ppo", "--env", TOY, "-n", "64", "--eval-freq", "-1", "-f", "logs", "--verbose", "0"]


def _train_error(args: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(TRAIN + args)
    assert exit_info.value.code == 2
    assert not os.path.exists("logs"), "nothing may be created before the error"
    return capsys.readouterr().err.strip()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--envs-per-actor", "2"], "--envs-per-actor: only with --vec-env ray (got --vec-env dummy)"),
        (["--vec-env", "subproc", "--ray-address", "auto"], "--ray-address: only with --vec-env ray (got --vec-env subproc)"),
        (
            ["--vec-env", "ray", "--ray-kwargs", "bogus:1"],
            "RayVecEnv has no argument 'bogus'; valid: envs_per_actor, "
            "actor_options, address, max_restarts, step_timeout, reset_timeout, close_timeout, transport, "
            "start_timeout, call_timeout, connect_timeout",
        ),
        (
            ["--vec-env", "ray", "--ray-kwargs", "step_timeout:-1"],
            "--ray-kwargs step_timeout:-1: step_timeout must be a positive",
        ),
        (["--vec-env", "ray", "--ray-kwargs", "envs_per_actor"], "--ray-kwargs envs_per_actor: expected KEY:VALUE"),
        (["--vec-env", "ray", "--ray-kwargs", "envs_per_actor:four"], "expected KEY:VALUE with a Python literal"),
        (["--vec-env", "ray", "--envs-per-actor", "0"], "--envs-per-actor: envs_per_actor must be an integer >= 1, got 0"),
        (["--vec-env", "ray", "--ray-kwargs", "actor_options:{'max_restarts': 1}"], "use its max_restarts argument"),
        (
            ["--vec-env", "ray", "--ray-kwargs", "actor_options:{'num_cpus': 'one'}"],
            "--ray-kwargs actor_options:{'num_cpus': 'one'}: actor_options {'num_cpus': 'one'}: The type of keyword "
            "'num_cpus' must be",
        ),
        (
            ["--vec-env", "ray", "--ray-kwargs", "actor_options:{'num_cpu': 1}"],
            "actor_options {'num_cpu': 1}: Invalid option keyword num_cpu for actors. Valid ones are [",
        ),
        (["--vec-env", "ray", "--ray-connect-timeout", "0"], "connect_timeout must be a positive number of seconds"),
        (["--ray-connect-timeout", "5"], "--ray-connect-timeout: only with --vec-env ray (got --vec-env dummy)"),
        (["--n-envs", "0"], "--n-envs must be >= 1, got 0"),
        (["--n-envs", "2", "-params", "n_envs:3"], "--n-envs 2 and -params n_envs:3: give one of them"),
        (["-params", "ray_vec_env_kwargs:{}"], "pass RayVecEnv arguments with --ray-kwargs KEY:VALUE"),
        (["--vec-env", "rayy"], "invalid choice: 'rayy'"),
    ],
)
def test_bad_vec_env_flags_are_one_line_errors(args, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert message in _train_error(args, capsys)


def _conf(tmp_path, ray_kwargs) -> str:
    with open(os.path.join(HYPERPARAMS_DIR, "ppo.yml")) as fh:
        entry = yaml.safe_load(fh)[TOY]
    entry[RAY_ENTRY_KEY] = ray_kwargs
    path = tmp_path / "conf.yml"
    path.write_text(yaml.safe_dump({TOY: entry}))
    return str(path)


@pytest.mark.parametrize(
    ("ray_kwargs", "message"),
    [
        ([1, 2], "ray_vec_env_kwargs must be a mapping of RayVecEnv arguments, got [1, 2]"),
        ("dict(envs_per_actor=2 *)", "ray_vec_env_kwargs 'dict(envs_per_actor=2 *)' is not a dict of literals"),
        ({"envs_per_actr": 2}, "ray_vec_env_kwargs: RayVecEnv has no argument 'envs_per_actr'"),
        ({"max_restarts": -3}, "max_restarts must be an integer >= 0, got -3"),
    ],
)
def test_bad_ray_kwargs_of_an_entry_name_the_entry(ray_kwargs, message, tmp_path, monkeypatch, capsys):
    conf = _conf(tmp_path, ray_kwargs)
    monkeypatch.chdir(tmp_path)
    error = _train_error(["-conf", conf, "--vec-env", "ray"], capsys)
    assert message in error and f"{conf} entry '{TOY}'" in error


def test_the_entry_key_never_reaches_rl_zoo3_and_n_envs_sets_the_envs(tmp_path, monkeypatch):
    """An entry with ray_vec_env_kwargs trains without --vec-env ray (rl-zoo3 would hand the key to PPO otherwise);
    --n-envs becomes the run's n_envs, next to the other -params."""
    conf = _conf(tmp_path, {"envs_per_actor": 2, "actor_options": {"num_cpus": 1}})
    monkeypatch.chdir(tmp_path)
    cli.main(TRAIN + ["-conf", conf, "--n-envs", "2", "-params", "n_steps:16", "batch_size:32", "--vec-env", "dummy"])
    run = tmp_path / "logs" / "ppo" / "sb3_branching-HybridTarget-v0_1"
    assert (run / "sb3_branching-HybridTarget-v0.zip").is_file()
    with open(run / "sb3_branching-HybridTarget-v0" / "config.yml") as fh:
        config = dict(yaml.load(fh, Loader=yaml.UnsafeLoader))  # written by rl-zoo3 (a list of pairs)
    assert config["n_envs"] == 2 and config["n_steps"] == 16 and config["batch_size"] == 32
    assert RAY_ENTRY_KEY not in config
    with open(run / "sb3_branching-HybridTarget-v0" / "args.yml") as fh:
        assert dict(yaml.load(fh, Loader=yaml.UnsafeLoader))["vec_env"] == "dummy"
    assert ExperimentManager.default_vec_env_cls is None


def test_vec_env_subproc_trains_with_this_packages_subproc_vec_env(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cli.main(TRAIN + ["--vec-env", "subproc", "--n-envs", "2", "-params", "n_steps:16", "batch_size:32"])
    assert (tmp_path / "logs" / "ppo" / "sb3_branching-HybridTarget-v0_1" / "sb3_branching-HybridTarget-v0.zip").is_file()
    with zoo_vec_env(VecEnvChoice("subproc")):
        assert ExperimentManager.default_vec_env_cls is SubprocVecEnv
        manager = ExperimentManager(argparse.Namespace(), "ppo", TOY, str(tmp_path / "x"), eval_freq=-1, verbose=0)
        venv = manager.create_envs(2, no_log=True)
        try:
            assert isinstance(venv.unwrapped, SubprocVecEnv)
        finally:
            venv.close()
    assert ExperimentManager.default_vec_env_cls is None  # restored after the run


def _flags(*args: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_vec_env_flags(parser)
    return parser.parse_args(list(args))


def test_ray_choice_merges_entry_and_flags_and_configures_the_class():
    entry = {RAY_ENTRY_KEY: "dict(envs_per_actor=1, step_timeout=60, actor_options=dict(num_cpus=1))", "n_envs": 8}
    flags = _flags("--vec-env", "ray", "--envs-per-actor", "4", "--ray-kwargs", "reset_timeout:600", "--ray-address", "auto")
    choice = vec_env_choice(flags, entry, "entry", check_cluster=False)  # no cluster at "auto" here
    assert RAY_ENTRY_KEY not in entry and entry == {"n_envs": 8}
    assert choice.ray_kwargs == {
        "envs_per_actor": 4,
        "step_timeout": 60,
        "actor_options": {"num_cpus": 1},
        "reset_timeout": 600,
        "address": "auto",
    }
    cls = choice.vec_env_class()
    assert isinstance(cls, type) and issubclass(cls, RayVecEnv)
    assert VecEnvChoice("dummy").vec_env_class() is None
    assert vec_env_choice(_flags(), {RAY_ENTRY_KEY: {"envs_per_actor": 2}}, "e").vec_env_class() is None  # ignored


def test_project_entries_with_ray_kwargs_are_valid():
    """The hyperparameter files' ray_vec_env_kwargs (MineRL resource hints, every Doom entry's step timeout) pass the
    same check as the flags."""
    found = doom = 0
    for algo in ("bppo", "bdq", "ppo", "a2c"):
        with open(os.path.join(HYPERPARAMS_DIR, f"{algo}.yml")) as fh:
            for key, entry in yaml.safe_load(fh).items():
                if RAY_ENTRY_KEY in entry:
                    source = f"{algo}.yml {key}"
                    choice = vec_env_choice(_flags("--vec-env", "ray"), dict(entry), source, check_cluster=False)
                    assert choice.ray_kwargs.get("envs_per_actor", 1) >= 1, key
                    found += 1
                    if "Doom" in key:  # a hung engine is replaced instead of blocking the run for ever
                        assert choice.ray_kwargs["step_timeout"] > 0, key
                        doom += 1
    assert found >= 4 and doom >= 4 * 4


def test_drop_option_removes_an_option_and_its_values():
    argv = ["-params", "a:1", "b:2", "--seed", "0", "-f", "x", "--log-folder=y"]
    assert drop_option(argv, ("-params",), nargs=True) == ["--seed", "0", "-f", "x", "--log-folder=y"]
    assert drop_option(argv, ("-f", "--log-folder")) == ["-params", "a:1", "b:2", "--seed", "0"]


# --- before anything is created: Ray installed, a cluster answering (no Ray cluster is started here) --------------
def _silent_listener() -> socket.socket:
    """A TCP server that accepts connections and never says anything (on every address: Ray resolves 127.0.0.1 to
    this node's address)."""
    server = socket.create_server(("0.0.0.0", 0))
    threading.Thread(target=lambda: [server.accept() for _ in range(8)], daemon=True).start()
    return server


@pytest.mark.parametrize("listener", ["refused", "silent"])
def test_a_ray_address_that_does_not_answer_is_a_one_line_error_within_the_connect_timeout(
    listener, tmp_path, monkeypatch, capsys
):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.chdir(tmp_path)
    server = _silent_listener() if listener == "silent" else None
    port = 1 if server is None else server.getsockname()[1]
    start = time.monotonic()
    try:
        error = _train_error(["--vec-env", "ray", "--ray-address", f"127.0.0.1:{port}", "--ray-connect-timeout", "2"], capsys)
    finally:
        if server is not None:
            server.close()
    assert time.monotonic() - start < 30
    assert len(error.splitlines()) == 1, error
    assert re.search(rf"--vec-env ray: no Ray cluster answered at [0-9.]+:{port} within 2.0 s \(", error), error
    why = "nothing answered" if listener == "silent" else "refused"
    assert why in error, error


def test_vec_env_ray_without_ray_installed_is_a_one_line_error(tmp_path):
    """``import ray`` fails (a shim package first on the path, as where Ray is not installed): exit 2, one line,
    no run folder."""
    shim = tmp_path / "shim" / "ray"
    shim.mkdir(parents=True)
    (shim / "__init__.py").write_text("raise ImportError(\"No module named 'ray'\")\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path / "shim"), REPO]), "OMP_NUM_THREADS": "1"}
    env.pop("RAY_ADDRESS", None)
    cmd = [sys.executable, "-m", "sb3_branching", *TRAIN, "--vec-env", "ray"]
    out = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stdout[-2000:] + out.stderr[-3000:]
    error = out.stderr.strip()
    assert error == (
        "python -m sb3_branching train: error: --vec-env ray: RayVecEnv needs Ray: pip install 'sb3-branching[ray]' "
        "(ray==2.60.*)"
    ), error
    assert not (tmp_path / "logs").exists()
