"""``python -m sb3_branching {train,enjoy,report}`` and the rl-zoo3 hyperparameter files."""

from __future__ import annotations

import argparse
import glob
import importlib
import inspect
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import rl_zoo3
import torch as th
import yaml

import sb3_branching  # noqa: F401
from sb3_branching.callbacks import LearnFromDemonstrations
from sb3_branching.zoo import cli, registry

HYPERPARAMS = {algo: os.path.join(registry.HYPERPARAMS_DIR, f"{algo}.yml") for algo in ("bppo", "ppo", "bdq", "a2c")}
REGISTERED = cli.register_algorithms()
TOY = "sb3_branching/HybridTarget-v0"
DOOM = "sb3_branching/DoomNavigateDense-v0"
# keys the zoo consumes itself (everything else goes to the algorithm's constructor)
ZOO_KEYS = {"n_timesteps", "n_envs", "env_wrapper", "frame_stack", "monitor_kwargs", "callback", "normalize", "env_kwargs"}


def _vizdoom_available() -> bool:
    try:
        import vizdoom  # noqa: F401
    except ImportError:
        return False
    return True


def _entries() -> list[tuple[str, str]]:
    out = []
    for algo, path in HYPERPARAMS.items():
        with open(path) as fh:
            for key in yaml.safe_load(fh):
                out.append((algo, key))
    return out


def _run(args: list[str]) -> object:
    return cli.main(args)


# --- hyperparameter files -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("algo", sorted(HYPERPARAMS))
def test_yaml_files_parse(algo: str) -> None:
    with open(HYPERPARAMS[algo]) as fh:
        table = yaml.safe_load(fh)
    assert TOY in table and DOOM in table and "sb3_branching/MineRLNavigateDense-v0" in table
    for key, entry in table.items():
        env_id = key.split(":")[0]
        assert env_id in gym.envs.registry, key
        assert "n_timesteps" in entry and "policy" in entry, key
        if ":reduced" in key or key.endswith("-reduced"):
            assert any("ReduceActionDims" in str(w) for w in entry["env_wrapper"]), key
        if ":demo" in key:
            assert registry.demo_callback_kwargs(dict(entry)), key


@pytest.mark.parametrize(("algo", "key"), _entries())
def test_entry_arguments_are_valid(algo: str, key: str, tmp_path, monkeypatch) -> None:
    """Every entry's constructor keywords exist (MineRL entries cannot build here: no Minecraft), and the CLI's own
    check (run before training) accepts every entry of the project's files."""
    env_id, _, variant = key.partition(":")
    _, entry = cli.resolve_hyperparams(HYPERPARAMS[algo], env_id, variant or None)
    cls = rl_zoo3.ALGOS[algo]
    accepted = set()
    for klass in cls.__mro__:
        if "__init__" in vars(klass):
            accepted |= set(inspect.signature(klass.__init__).parameters)
    unknown = set(entry) - ZOO_KEYS - registry.CLI_KEYS - accepted  # CLI_KEYS: read by our train, never by rl-zoo3
    assert not unknown, f"{key}: {unknown} are not {cls.__name__} arguments"
    for name in ("policy_kwargs", "replay_buffer_kwargs", "monitor_kwargs"):
        if isinstance(entry.get(name), str):
            assert isinstance(eval(entry[name]), dict)
            assert registry.parse_literal(entry[name]) == eval(entry[name])  # enjoy reads monitor_kwargs without eval
    monkeypatch.setenv("MINERL_DATA_ROOT", str(tmp_path))  # the demo entries' dataset
    registry.check_hyperparams(cls, entry, key)


def _buildable() -> list[tuple[str, str]]:
    keys = []
    for algo, key in _entries():
        if "MineRL" in key or ":demo" in key:
            continue
        if "Doom" in key and (not _vizdoom_available() or key.split(":")[0] != DOOM):
            continue  # one Doom task per algorithm is enough (they share the spaces)
        keys.append((algo, key))
    return keys


@pytest.mark.parametrize(("algo", "key"), _buildable())
def test_entry_builds_its_model(algo: str, key: str, tmp_path) -> None:
    from rl_zoo3.exp_manager import ExperimentManager

    env_id, _, variant = key.partition(":")
    _, entry = cli.resolve_hyperparams(HYPERPARAMS[algo], env_id, variant or None)
    if "buffer_size" in entry:
        entry["buffer_size"] = 1000  # the structure is what is tested, not the memory
    entry.pop(registry.RAY_ENTRY_KEY, None)  # RayVecEnv's arguments: the CLI takes them out before rl-zoo3 sees the entry
    conf = tmp_path / "conf.yml"
    conf.write_text(yaml.safe_dump({env_id: entry}))
    manager = ExperimentManager(
        argparse.Namespace(), algo, env_id, str(tmp_path / "logs"), eval_freq=-1, config=str(conf), seed=0, verbose=0
    )
    model, _ = manager.setup_experiment()
    try:
        assert model.get_env().num_envs == entry.get("n_envs", 1)
        if "frame_stack" in entry and "pov" in getattr(model.observation_space, "spaces", {}):
            assert model.observation_space["pov"].shape[0] == 3 * entry["frame_stack"]
    finally:
        model.get_env().close()


# --- smoke runs -----------------------------------------------------------------------------------------------------
def _zoo_module_attributes() -> dict[str, dict[str, int]]:
    return {
        name: {attr: id(value) for attr, value in vars(module).items()}
        for name, module in sorted(sys.modules.items())
        if name.split(".")[0] == "rl_zoo3"
    }


def test_train_enjoy_report_toy(tmp_path, monkeypatch) -> None:
    """train, enjoy and report on the toy task; rl-zoo3's modules are the same objects afterwards (no patching)."""
    import rl_zoo3.enjoy  # these modules' attributes are watched too
    import rl_zoo3.exp_manager
    import rl_zoo3.train

    monkeypatch.chdir(tmp_path)
    before, algos = _zoo_module_attributes(), dict(rl_zoo3.ALGOS)
    for seed in (1, 2):
        _run(["train", "--algo", "bppo", "--env", TOY, "-n", "256", "--seed", str(seed), "--eval-freq", "128",
              "--eval-episodes", "2", "-f", "logs", "-params", "n_steps:64", "--verbose", "0"])  # fmt: skip
    runs = sorted(glob.glob("logs/bppo/sb3_branching-HybridTarget-v0_*"))
    assert [os.path.basename(r) for r in runs] == ["sb3_branching-HybridTarget-v0_1", "sb3_branching-HybridTarget-v0_2"]
    assert os.path.isfile(os.path.join(runs[0], "sb3_branching-HybridTarget-v0.zip"))
    assert os.path.isfile(os.path.join(runs[0], "evaluations.npz"))
    log_dir = _run(["enjoy", "--algo", "bppo", "--env", TOY, "-f", "logs", "-n", "40", "--exp-id", "1"])
    assert log_dir == os.path.join(runs[0], "tests", "HybridTarget-v0")
    from sb3_branching.report import load_episodes

    steps_logged = load_episodes(log_dir)
    assert steps_logged["l"].sum() <= 40  # -n counts steps
    log_dir = _run(["enjoy", "--algo", "bppo", "--env", TOY, "-f", "logs", "--exp-id", "2", "--episodes", "3"])
    assert len(load_episodes(log_dir)) == 3  # --episodes counts episodes
    _run(["train", "--algo", "ppo", "--env", TOY, "-n", "128", "--seed", "3", "--eval-freq", "-1", "-f", "logs",
          "-params", "n_steps:64", "--verbose", "0"])  # fmt: skip
    result = _run(["report", "logs", "--out", "report", "--smooth", "5"])
    assert {r.model for r in result["runs"]} == {"BPPO", "PPO"}
    md = (tmp_path / "report" / "summary.md").read_text()
    assert "| BPPO |" in md and "±" in md and "test episodes (HybridTarget-v0)" in md
    assert (tmp_path / "report" / "training_sb3_branching-HybridTarget-v0.png").stat().st_size > 10_000
    assert (tmp_path / "report" / "test_sb3_branching-HybridTarget-v0.png").is_file()
    after = _zoo_module_attributes()
    changed = [f"{m}.{a}" for m, attrs in before.items() for a, i in attrs.items() if after[m].get(a) != i]
    assert changed == [] and rl_zoo3.ALGOS == algos


@pytest.mark.skipif(not _vizdoom_available(), reason="needs vizdoom")
def test_train_enjoy_doom_reduced(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    _run(["train", "--algo", "bppo", "--env", DOOM, "--variant", "reduced", "-n", "32", "--seed", "0", "--eval-freq", "-1",
          "-f", "logs", "-params", "n_steps:32", "batch_size:32", "n_epochs:1", "--verbose", "0"])  # fmt: skip
    run = "logs/bppo/sb3_branching-DoomNavigateDense-v0_1"
    config = (tmp_path / run / "sb3_branching-DoomNavigateDense-v0" / "config.yml").read_text()
    assert "ReduceActionDims" in config
    log_dir = _run(["enjoy", "--algo", "bppo", "--env", DOOM, "-f", "logs", "-n", "530", "--env-kwargs", "dense:False",
                    "--verbose", "0"])  # fmt: skip
    assert log_dir.endswith(os.path.join("tests", "DoomNavigateDense-v0-dense=False"))
    from sb3_branching.report import load_episodes

    episodes = load_episodes(log_dir)
    assert len(episodes) == 1 and "is_success" in episodes.columns  # monitor_kwargs of the training config


@pytest.mark.skipif(not _vizdoom_available(), reason="needs vizdoom")
def test_enjoy_episodes_of_a_frame_stacking_bdq(tmp_path, monkeypatch) -> None:
    """A BDQ with lazy frame stacking loads with the zoo's 1-transition buffer and plays whole episodes."""
    monkeypatch.chdir(tmp_path)
    _run(["train", "--algo", "bdq", "--env", DOOM, "-n", "40", "--seed", "0", "--eval-freq", "-1", "-f", "logs",
          "-params", "buffer_size:200", "learning_starts:20", "train_freq:8", "--verbose", "0"])  # fmt: skip
    log_dir = _run(["enjoy", "--algo", "bdq", "--env", DOOM, "-f", "logs", "--episodes", "2", "--env-kwargs", "dense:False",
                    "--verbose", "0"])  # fmt: skip
    from sb3_branching.report import load_episodes

    episodes = load_episodes(log_dir)
    assert len(episodes) == 2 and "is_success" in episodes.columns


def test_rl_zoo3_train_with_branching_policy(tmp_path, monkeypatch) -> None:
    """Plain rl-zoo3: ``python -m rl_zoo3.train --algo ppo --gym-packages sb3_branching -conf .../hyperparams/ppo.yml``."""
    import sys

    import rl_zoo3.train

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["train.py", "--algo", "ppo", "--env", TOY, "--gym-packages", "sb3_branching", "-conf",
                                      HYPERPARAMS["ppo"], "-n", "64", "--eval-freq", "-1", "-params", "n_steps:32",
                                      "--verbose", "0"])  # fmt: skip
    rl_zoo3.train.train()
    assert glob.glob("logs/ppo/sb3_branching-HybridTarget-v0_1/*.zip")


def test_optimize_bppo(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    _run(["train", "--algo", "bppo", "--env", TOY, "-n", "128", "-optimize", "--n-trials", "1", "--n-evaluations", "1",
          "--eval-episodes", "1", "--n-startup-trials", "1", "--verbose", "0", "--no-optim-plots"])  # fmt: skip
    assert glob.glob("logs/bppo/report_sb3_branching-HybridTarget-v0_1-trials-128-tpe-median_*.csv")


# --- errors ---------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "--algo", "bppo", "--env", "sb3_branching/DoomAttack-v0", "--variant", "nope"], "DoomAttack-v0:nope'"),
        (["enjoy", "--algo", "bppo", "--env", TOY, "--episodes", "0"], "--episodes must be >= 1"),
        (["train", "--algo", "bppo", "--env", "CartPole-v1"], "no hyperparameter entry 'CartPole-v1'"),
        (["train", "--algo", "bppo", "--env", "sb3_branching/Nope-v0"], "--env sb3_branching/Nope-v0"),
        (["train", "--algo", "nope", "--env", TOY], "--algo nope"),
        (["train", "--algo", "bppo", "--env", TOY, "--demos", "/nonexistent/dir"], "--demos /nonexistent/dir"),
        (["train", "--algo", "bppo", "--env", TOY, "-conf", "missing.yml"], "-conf missing.yml"),
        (["train", "--algo", "bppo", "--env", TOY, "--variant", ""], "--variant"),
        (["train", "--algo", "bppo", "--env", TOY, "--bogus-flag", "1"], "--bogus-flag"),
        (["enjoy", "--algo", "bppo", "--env", TOY, "--bogus-flag"], "--bogus-flag"),
        (["report", "--out", "x"], "RUN_DIR"),
        (["report", "does-not-exist"], "does-not-exist does not exist"),
        (["report", "runs", "--window", "0"], "--window"),
        (["frobnicate"], "unknown command 'frobnicate'"),
    ],
)
def test_bad_flags(args: list[str], message: str, tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as info:
        _run(args)
    assert info.value.code == 2
    assert message in capsys.readouterr().err


# --- bad hyperparameters: one line, exit code 2, nothing created (issue 14, item 13) --------------------------------
DEMO_CALLBACK = "sb3_branching.callbacks.LearnFromDemonstrations"
BAD_HYPERPARAMETERS = [
    ("bppo", ["-params", "n_steps=64"], {}, ["-params n_steps=64: expected KEY:VALUE"]),
    ("bppo", ["-params", "n_steps:abc"], {}, ["-params n_steps:abc: abc is not defined", "quotes"]),
    ("bppo", ["-params", "n_steps:"], {}, ["-params n_steps:: '' is not a Python value"]),
    ("bppo", ["-params", "n_steps:64", "n_stepz:64"], {},
     ["-params n_stepz:64: unknown hyperparameter 'n_stepz' (did you mean 'n_steps'?); valid keys for BPPO: ",
      "batch_size", "segment_length", "n_timesteps", "frame_stack"]),
    ("bppo", ["-params", "seed:3"], {}, ["-params seed:3: 'seed' comes from the --seed flag"]),
    ("bppo", ["--env-kwargs", "dense=False"], {}, ["--env-kwargs dense=False: expected KEY:VALUE"]),
    ("bppo", [], {"n_stepz": 8},
     [f"c.yml entry '{TOY}': unknown hyperparameter 'n_stepz' (did you mean 'n_steps'?); valid keys for BPPO: ",
      "gae_lambda", "env_wrapper"]),
    ("bppo", [], {"callback": [{DEMO_CALLBACK: {"pretrain_step": 5}}]},
     ["callback LearnFromDemonstrations has no argument 'pretrain_step' (did you mean 'pretrain_steps'?)"]),
    ("bppo", [], {"callback": ["sb3_branching.callbacks.NoSuchCallback"]},
     ["callback sb3_branching.callbacks.NoSuchCallback cannot be imported"]),
    ("bppo", [], {"callback": [DEMO_CALLBACK]}, ["LearnFromDemonstrations has no dataset: pass --demos DIR"]),
    ("bppo", [], {"callback": [{DEMO_CALLBACK: {"data_dir": "nope"}}]}, ["dataset nope is not a directory"]),
    ("bdq", [], {"callback": [{DEMO_CALLBACK: {"data_dir": "."}}]}, ["(DQfD)", "set every_episodes: 0"]),
    ("ppo", [], {"callback": [{DEMO_CALLBACK: {"data_dir": ".", "every_episodes": 0}}]},
     ["PPO has no pretrain(demos, gradient_steps, batch_size): set pretrain_steps: 0"]),
]  # fmt: skip


@pytest.mark.parametrize(("algo", "flags", "extra", "messages"), BAD_HYPERPARAMETERS)
def test_bad_hyperparameters_are_one_line_errors(algo, flags, extra, messages, tmp_path, monkeypatch, capsys) -> None:
    """Each ends before rl-zoo3 runs: exit code 2, one line naming the flag or entry and the valid keys, no run folder."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MINERL_DATA_ROOT", raising=False)
    entry = {"n_timesteps": 64, "policy": "MlpPolicy", **extra}
    (tmp_path / "c.yml").write_text(yaml.safe_dump({TOY: entry}))
    with pytest.raises(SystemExit) as info:
        _run(["train", "--algo", algo, "--env", TOY, "-conf", "c.yml", "-f", "logs", "--eval-freq", "-1", *flags])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("python -m sb3_branching train: error: ") and err.count("\n") == 1, err
    for message in messages:
        assert message in err
    assert sorted(os.listdir(tmp_path)) == ["c.yml"]  # no logs/, so enjoy cannot pick an empty run


def test_bad_params_in_a_subprocess(tmp_path) -> None:
    """The shell command: exit status 2, the error as the last line of stderr, no traceback, nothing created."""
    cmd = [sys.executable, "-m", "sb3_branching", "train", "--algo", "bppo", "--env", TOY, "-params", "n_steps:abc"]
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines()[-1] == (
        "python -m sb3_branching train: error: -params n_steps:abc: abc is not defined (strings need quotes: KEY:\"'text'\")"
    )
    assert "Traceback" not in out.stderr and os.listdir(tmp_path) == []


def test_valid_params_pass_the_check() -> None:
    """What rl-zoo3's StoreDict evaluates is accepted: numbers, quoted strings, dict(...) strings, zoo names."""
    items = ["n_steps:64", "learning_rate:'lin_1e-3'", 'policy_kwargs:"dict(net_arch=[64])"', "clip_range:0.1",
             "policy_kwargs:dict(activation_fn=nn.Tanh)", "train_freq:(4, 'step')", "ent_coef:1e-3"]  # fmt: skip
    assert list(registry.check_key_values(items, "-params")) == [
        "n_steps", "learning_rate", "policy_kwargs", "clip_range", "train_freq", "ent_coef"]  # fmt: skip
    registry.check_hyperparams(REGISTERED["bppo"], {"n_timesteps": 1}, "x", registry.check_key_values(items[:4], "-params"))


def test_constructor_keywords_follow_kwargs_up_the_mro() -> None:
    from stable_baselines3 import PPO

    bppo = registry.constructor_keywords(REGISTERED["bppo"])
    assert {"segment_length", "branch_loss", "n_steps", "clip_range", "learning_rate", "policy"} <= bppo
    assert "kwargs" not in bppo and "self" not in bppo
    assert registry.constructor_keywords(PPO) == set(inspect.signature(PPO.__init__).parameters) - {"self"}
    demo = registry.constructor_keywords(LearnFromDemonstrations)
    assert demo == {"data_dir", "env_name", "pretrain_steps", "batch_size", "every_episodes", "gradient_steps",
                    "fit_value", "learning_rate", "load_kwargs", "pretrain_checkpoint", "verbose"}  # fmt: skip


def test_parse_literal() -> None:
    assert registry.parse_literal("dict(info_keywords=('is_success',))") == {"info_keywords": ("is_success",)}
    assert registry.parse_literal(" {'a': [1, 2.5, None]} ") == {"a": [1, 2.5, None]}
    assert registry.parse_literal("dict(a=dict(b=True))") == {"a": {"b": True}}
    for bad in ("__import__('os')", "dict(**x)", "nn.Tanh", "dict(1)"):
        with pytest.raises((ValueError, SyntaxError)):
            registry.parse_literal(bad)


def test_enjoy_names_a_run_without_model(tmp_path, monkeypatch, capsys) -> None:
    """A run folder without its zip (a crashed run) is a one-line error naming it and --exp-id."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "logs" / "bppo" / "sb3_branching-HybridTarget-v0_1").mkdir(parents=True)
    with pytest.raises(SystemExit) as info:
        _run(["enjoy", "--algo", "bppo", "--env", TOY, "-f", "logs"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "No model found" in err and "sb3_branching-HybridTarget-v0_1" in err and "--exp-id N" in err
    with pytest.raises(SystemExit):
        _run(["enjoy", "--algo", "bppo", "--env", TOY, "-f", "logs", "--env-kwargs", "dense=False"])
    assert "--env-kwargs dense=False: expected KEY:VALUE" in capsys.readouterr().err


class _FixedLength(gym.Env):
    """Reward 1 per step; episodes of ``length`` steps with ``is_success`` on the last one."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,))
    action_space = gym.spaces.Discrete(2)

    def __init__(self, length: int):
        self.length, self.t = length, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        done = self.t == self.length
        return np.zeros(1, dtype=np.float32), 1.0, done, False, {"is_success": done}


def test_play_episodes_counts_and_logs_whole_episodes(tmp_path) -> None:
    import pandas as pd
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor, ResultsWriter
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([lambda: Monitor(_FixedLength(3)), lambda: Monitor(_FixedLength(5))])
    model = PPO("MlpPolicy", env, n_steps=8, batch_size=16, seed=0)

    def play(folder: str, **kwargs) -> list[dict]:
        writers = [ResultsWriter(str(tmp_path / folder / str(i)), {"t_start": 0.0}, ("is_success",)) for i in range(2)]
        episodes = cli.play_episodes(model, env, writers, info_keywords=("is_success",), **kwargs)
        for writer in writers:
            writer.close()
        return episodes

    # env 0 finishes at steps 3, 6, 9, env 1 at 5 and 10: the 4th episode is env 0's at step 9, the last one logged
    episodes = play("a", n_episodes=4)
    assert [(e["l"], e["r"], e["is_success"]) for e in episodes] == [(3, 3.0, True), (5, 5.0, True)] + [(3, 3.0, True)] * 2
    logged = [pd.read_csv(tmp_path / "a" / f"{i}.monitor.csv", skiprows=1) for i in range(2)]
    assert [len(f) for f in logged] == [3, 1] and list(logged[0].columns) == ["r", "l", "t", "is_success"]
    assert [(e["l"], e["r"]) for e in play("b", max_steps=5)] == [(3, 3.0), (5, 5.0)]  # a step cap
    assert [(e["l"], e["r"]) for e in play("c", n_episodes=10, max_steps=4)] == [(3, 3.0)]  # whichever comes first
    with pytest.raises(ValueError, match="n_episodes or max_steps"):
        cli.play_episodes(model, env, [])


def test_demos_need_a_demo_entry(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "data").mkdir()
    with pytest.raises(SystemExit):
        _run(["train", "--algo", "bppo", "--env", TOY, "--demos", "data"])
    assert f"no hyperparameter entry '{TOY}:demo'" in capsys.readouterr().err
    conf = tmp_path / "c.yml"
    entry = {"n_timesteps": 10, "policy": "MlpPolicy"}
    conf.write_text(yaml.safe_dump({TOY: entry, f"{TOY}:x": entry}))
    with pytest.raises(SystemExit):
        _run(["train", "--algo", "bppo", "--env", TOY, "-conf", str(conf), "--variant", "x", "--demos", "data"])
    assert "has no LearnFromDemonstrations callback" in capsys.readouterr().err


def test_resolve_puts_demos_into_the_callback(tmp_path) -> None:
    key, entry = cli.resolve_hyperparams(HYPERPARAMS["bppo"], DOOM, "demo", demos=str(tmp_path))
    assert key == f"{DOOM}:demo"
    (kwargs,) = registry.demo_callback_kwargs(entry)
    assert kwargs["data_dir"] == str(tmp_path) and kwargs["pretrain_steps"] == 50_000 and kwargs["every_episodes"] == 2
    # the file itself is not modified, and the plain entry has no callback
    _, plain = cli.resolve_hyperparams(HYPERPARAMS["bppo"], DOOM)
    assert "callback" not in plain


def test_demonstration_callback_without_dataset(monkeypatch) -> None:
    monkeypatch.delenv("MINERL_DATA_ROOT", raising=False)
    callback = LearnFromDemonstrations(env_name="X")
    with pytest.raises(ValueError, match="--demos DIR"):
        callback.data_root()
    monkeypatch.setenv("MINERL_DATA_ROOT", "/data/minerl")
    assert callback.data_root() == "/data/minerl"
    with pytest.raises(ValueError, match="every_episodes"):
        LearnFromDemonstrations(every_episodes=-1)
    # the name 0.1.0's hyperparameter files give the callback still imports, as rl-zoo3 imports it
    old_module, _, name = "sb3_branching.cli.LearnFromDemonstrations".rpartition(".")
    assert getattr(importlib.import_module(old_module), name) is LearnFromDemonstrations


def test_help(capsys) -> None:
    with pytest.raises(SystemExit) as info:
        _run(["train", "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "--demos DIR" in out and "--eval-freq" in out


@pytest.mark.skipif(not _vizdoom_available(), reason="needs vizdoom")
def test_train_with_demos_doom(tmp_path, monkeypatch) -> None:
    """BPPO_DEMO through --demos: a recorded expert episode, pretraining, InterleavedBC wired in."""
    pytest.importorskip("av")
    from sb3_branching import HybridActionWrapper
    from sb3_branching.envs.minerl import record_demonstrations
    from sb3_branching.envs.vizdoom import DoomNavigateExpert

    monkeypatch.chdir(tmp_path)
    env = HybridActionWrapper(gym.make(DOOM))
    record_demonstrations(env, DoomNavigateExpert(seed=0), 1, "data", "DoomNavigateDense-v0", seed=0)
    env.close()
    _, entry = cli.resolve_hyperparams(HYPERPARAMS["bppo"], DOOM, "demo")
    entry.update(n_steps=32, batch_size=32, n_epochs=1)
    (kwargs,) = registry.demo_callback_kwargs(entry)
    kwargs.update(pretrain_steps=5, batch_size=8, gradient_steps=2)
    (tmp_path / "demo.yml").write_text(yaml.safe_dump({f"{DOOM}:demo": entry}))
    _run(["train", "--algo", "bppo", "--env", DOOM, "-conf", "demo.yml", "--demos", "data", "-n", "32", "--eval-freq", "-1",
          "--verbose", "0", "--pretrain-checkpoint", "pre.pt"])  # fmt: skip
    config = tmp_path / "logs/bppo/sb3_branching-DoomNavigateDense-v0_1/sb3_branching-DoomNavigateDense-v0/config.yml"
    assert str(tmp_path / "data") in config.read_text()
    assert str(tmp_path / "pre.pt") in config.read_text()  # --pretrain-checkpoint reached the callback, made absolute
    state = th.load(tmp_path / "pre.pt", weights_only=True)
    assert state["steps_done"] == 5 and state["settings"]["gradient_steps"] == 5  # the finished pretraining's


@pytest.mark.skipif(not _vizdoom_available(), reason="needs vizdoom")
def test_train_bdq_with_demos_doom(tmp_path, monkeypatch) -> None:
    """BDQ_DEMO through --demos: a recorded expert episode in the replay buffer, DQfD pretraining, then learning."""
    pytest.importorskip("av")
    from sb3_branching import HybridActionWrapper
    from sb3_branching.bdq import BDQ
    from sb3_branching.envs.minerl import record_demonstrations
    from sb3_branching.envs.vizdoom import DoomNavigateExpert

    monkeypatch.chdir(tmp_path)
    env = HybridActionWrapper(gym.make(DOOM))
    record_demonstrations(env, DoomNavigateExpert(seed=0), 1, "data", "DoomNavigateDense-v0", seed=0)
    env.close()
    _, entry = cli.resolve_hyperparams(HYPERPARAMS["bdq"], DOOM, "demo")
    entry.update(buffer_size=64, learning_starts=16, batch_size=8, train_freq=16, frame_stack=2,
                 replay_buffer_kwargs="dict(frame_stack=2)")  # fmt: skip
    (kwargs,) = registry.demo_callback_kwargs(entry)
    kwargs.update(pretrain_steps=3, batch_size=8)
    (tmp_path / "demo.yml").write_text(yaml.safe_dump({f"{DOOM}:demo": entry}))
    seen = {}
    pretrain = BDQ.pretrain

    def spy(self, *args, **kw):
        seen["demos"] = self.replay_buffer.n_demonstrations
        seen["margin"] = self.lambda_margin
        return pretrain(self, *args, **kw)

    monkeypatch.setattr(BDQ, "pretrain", spy)
    _run(["train", "--algo", "bdq", "--env", DOOM, "-conf", "demo.yml", "--demos", "data", "-n", "32", "--eval-freq", "-1",
          "--verbose", "0"])  # fmt: skip
    assert seen["demos"] > 0 and seen["margin"] == 1.0
    config = tmp_path / "logs/bdq/sb3_branching-DoomNavigateDense-v0_1/sb3_branching-DoomNavigateDense-v0/config.yml"
    assert str(tmp_path / "data") in config.read_text()
