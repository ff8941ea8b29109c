"""
``python -m sb3_branching train --vec-env {dummy,subproc,ray}``, ``--n-envs`` and the RayVecEnv arguments (flags and
the entry's ``ray_vec_env_kwargs``): bad values are one-line errors before anything is created, the entry key never
reaches rl-zoo3, and the class reaches rl-zoo3's ``ExperimentManager`` only for the run. The run on a Ray cluster is
in ``tests/test_ray_vec_env.py``.
"""

from __future__ import annotations

import argparse
import os

import pytest
import yaml
from rl_zoo3.exp_manager import ExperimentManager

import sb3_branching  # noqa: F401  (registers the ids)
from sb3_branching import cli
from sb3_branching.common.ray_vec_env import RayVecEnv
from sb3_branching.common.vec_env import SubprocVecEnv
from sb3_branching.zoo import HYPERPARAMS_DIR, RAY_ENTRY_KEY
from sb3_branching.zoo_vec_env import VecEnvChoice, add_vec_env_flags, drop_option, vec_env_choice, zoo_vec_env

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
            "actor_options, address, max_restarts, step_timeout, reset_timeout, close_timeout, transport",
        ),
        (
            ["--vec-env", "ray", "--ray-kwargs", "step_timeout:-1"],
            "--ray-kwargs step_timeout:-1: step_timeout must be a positive",
        ),
        (["--vec-env", "ray", "--ray-kwargs", "envs_per_actor"], "--ray-kwargs envs_per_actor: expected KEY:VALUE"),
        (["--vec-env", "ray", "--ray-kwargs", "envs_per_actor:four"], "expected KEY:VALUE with a Python literal"),
        (["--vec-env", "ray", "--envs-per-actor", "0"], "--envs-per-actor: envs_per_actor must be an integer >= 1, got 0"),
        (["--vec-env", "ray", "--ray-kwargs", "actor_options:{'max_restarts': 1}"], "use its max_restarts argument"),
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
    choice = vec_env_choice(flags, entry, "entry")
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
    """The hyperparameter files' ray_vec_env_kwargs (MineRL resource hints) pass the same check as the flags."""
    found = 0
    for algo in ("bppo", "bdq", "ppo", "a2c"):
        with open(os.path.join(HYPERPARAMS_DIR, f"{algo}.yml")) as fh:
            for key, entry in yaml.safe_load(fh).items():
                if RAY_ENTRY_KEY in entry:
                    choice = vec_env_choice(_flags("--vec-env", "ray"), dict(entry), f"{algo}.yml {key}")
                    assert choice.ray_kwargs["envs_per_actor"] >= 1, key
                    found += 1
    assert found >= 4


def test_drop_option_removes_an_option_and_its_values():
    argv = ["-params", "a:1", "b:2", "--seed", "0", "-f", "x", "--log-folder=y"]
    assert drop_option(argv, ("-params",), nargs=True) == ["--seed", "0", "-f", "x", "--log-folder=y"]
    assert drop_option(argv, ("-f", "--log-folder")) == ["-params", "a:1", "b:2", "--seed", "0"]
