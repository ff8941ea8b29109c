"""Episode statistics, run discovery, tables and plots (sb3_branching.common.evaluation)."""

from __future__ import annotations

import json
import os
from collections import OrderedDict

import numpy as np
import pandas as pd
import pytest
import yaml

from sb3_branching.common import evaluation as ev

ENV = "sb3_branching/DoomNavigateDense-v0"


def test_best_window_average_hand_computed() -> None:
    # 250 episodes: 0..249; the best 100-episode window is 150..249, average 199.5
    assert ev.best_window_average(np.arange(250), 100) == pytest.approx(199.5)
    # a bump in the middle: window 3 over [0, 5, 9, 7, 1, 0] -> (5 + 9 + 7) / 3
    assert ev.best_window_average([0, 5, 9, 7, 1, 0], 3) == pytest.approx(7.0)
    # fewer episodes than the window: the average of all of them
    assert ev.best_window_average([1.0, 2.0, 6.0], 100) == pytest.approx(3.0)
    assert np.isnan(ev.best_window_average([], 100))
    with pytest.raises(ValueError, match="window"):
        ev.best_window_average([1.0], 0)


def test_episode_statistics() -> None:
    rewards = [-2.0, 4.0, 1.0, 10.0, 7.0]
    stats = ev.episode_statistics(rewards, successes=[False, True, None, True, False], window=2)
    assert stats["mean"] == pytest.approx(4.0)
    assert stats["median"] == pytest.approx(4.0)
    assert (stats["min"], stats["max"]) == (-2.0, 10.0)
    assert stats["best_100"] == pytest.approx(8.5)  # (10 + 7) / 2
    assert stats["success_rate"] == pytest.approx(0.5)  # 2 of the 4 reported
    assert stats["episodes"] == 5
    assert np.isnan(ev.episode_statistics(rewards)["success_rate"])
    with pytest.raises(ValueError, match="success flags"):
        ev.episode_statistics(rewards, successes=[True])


def _write_monitor(path: str, rewards, lengths, t0: float = 0.0, success=None) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    df = pd.DataFrame({"r": rewards, "l": lengths, "t": t0 + np.arange(1, len(rewards) + 1, dtype=float)})
    if success is not None:
        df["is_success"] = success
    with open(path, "w") as fh:
        fh.write("#" + json.dumps({"t_start": 0.0, "env_id": ENV}) + "\n")
        df.to_csv(fh, index=False)


def _zoo_run(root: str, algo: str, n: int, seed: int, rewards, demo: bool = False, reduced: bool = False) -> str:
    """A run folder as rl-zoo3 writes it: <root>/<algo>/<env>_<n>/{0.monitor.csv, <env>/{config,args}.yml}."""
    name = ENV.replace("/", "-")
    run = os.path.join(root, algo, f"{name}_{n}")
    wrappers = ["sb3_branching.HybridActionWrapper"]
    if reduced:
        wrappers.insert(0, "sb3_branching.envs.minerl.ReduceActionDims")
    config = OrderedDict(env_wrapper=wrappers, n_timesteps=1000, policy="MultiInputPolicy")
    if demo:
        config["callback"] = [{"sb3_branching.cli.LearnFromDemonstrations": {"data_dir": "data"}}]
    os.makedirs(os.path.join(run, name))
    with open(os.path.join(run, name, "config.yml"), "w") as fh:
        yaml.dump(config, fh)  # the zoo dumps an OrderedDict (python tags)
    with open(os.path.join(run, name, "args.yml"), "w") as fh:
        yaml.dump(OrderedDict(algo=algo, env=ENV, seed=seed), fh)
    rewards = np.asarray(rewards, dtype=float)
    _write_monitor(os.path.join(run, "0.monitor.csv"), rewards, np.full(len(rewards), 10), success=rewards > 50)
    return run


@pytest.mark.parametrize(
    ("algo", "extra", "model"),
    [
        ("ppo", {"env_wrapper": ["sb3_branching.HybridActionWrapper", "sb3_branching.ContinuousRelaxation"]}, "PPO_RELAXED"),
        ("a2c", {"policy": "sb3_branching.BranchingPolicy"}, "A2C"),
        ("bppo", {"branch_loss": "joint"}, "BPPO (joint loss)"),
        ("bppo", {"branch_loss": "mean", "policy_kwargs": "dict(fixed_std=1.0)"}, "BPPO (fixed std)"),
        ("bppo", {"branch_loss": "mean"}, "BPPO"),
    ],
)
def test_model_names_from_saved_hyperparameters(tmp_path, algo: str, extra: dict, model: str) -> None:
    run = _zoo_run(str(tmp_path), algo, 1, 0, [1.0, 2.0])
    config_path = os.path.join(run, ENV.replace("/", "-"), "config.yml")
    with open(config_path) as fh:
        config = yaml.load(fh, Loader=yaml.UnsafeLoader)
    config.update(extra)
    with open(config_path, "w") as fh:
        yaml.dump(config, fh)
    (found,) = ev.find_runs([run])
    assert found.model == model


def test_load_episodes_merges_envs_in_time_order(tmp_path) -> None:
    _write_monitor(str(tmp_path / "0.monitor.csv"), [1.0, 3.0], [5, 5], t0=0.0)
    _write_monitor(str(tmp_path / "1.monitor.csv"), [2.0], [7], t0=0.5)
    df = ev.load_episodes(str(tmp_path))
    assert df["r"].tolist() == [1.0, 2.0, 3.0]
    assert df["timesteps"].tolist() == [5, 12, 17]
    with pytest.raises(FileNotFoundError):
        ev.load_episodes(str(tmp_path / "nothing"))


@pytest.fixture
def logs(tmp_path) -> str:
    root = str(tmp_path / "logs")
    rng = np.random.default_rng(0)
    for seed in (0, 1):
        base = np.linspace(0, 60, 300)
        _zoo_run(root, "bppo", 1 + 2 * seed, seed, base + rng.normal(0, 5, 300))
        _zoo_run(root, "bppo", 2 + 2 * seed, seed, base * 1.4 + rng.normal(0, 5, 300), demo=True)
        _zoo_run(root, "bdq", 1 + seed, seed, base * 0.7 + rng.normal(0, 5, 300))
        _zoo_run(root, "bppo", 10 + seed, seed, base * 1.2 + rng.normal(0, 5, 300), demo=True, reduced=True)
    # test episodes of the BPPO_DEMO runs, dense and sparse
    for n in (2, 4):
        run = os.path.join(root, "bppo", f"{ENV.replace('/', '-')}_{n}")
        for test, mean in (("DoomNavigateDense-v0", 80.0), ("DoomNavigateDense-v0-dense=False", 30.0)):
            r = np.clip(rng.normal(mean, 30, 25), 0, None)
            _write_monitor(os.path.join(run, "tests", test, "0.monitor.csv"), r, np.full(25, 100), success=r > 60)
    return root


def test_find_runs_labels_thesis_models(logs) -> None:
    runs = ev.find_runs([logs])
    labels = sorted(r.label for r in runs)
    assert labels == sorted(["BDQ"] * 2 + ["BPPO"] * 2 + ["BPPO_DEMO"] * 2 + ["BPPO_DEMO (reduced)"] * 2)
    demo = [r for r in runs if r.label == "BPPO_DEMO"]
    assert {r.seed for r in demo} == {0, 1}
    assert set(demo[0].tests) == {"DoomNavigateDense-v0", "DoomNavigateDense-v0-dense=False"}
    assert all(len(r.episodes) == 300 for r in runs)  # tests/ folders are not runs
    os.makedirs(os.path.join(os.path.dirname(logs), "empty"))
    with pytest.raises(FileNotFoundError, match="No training run"):
        ev.find_runs([os.path.join(os.path.dirname(logs), "empty")])


def test_statistics_across_seeds(logs) -> None:
    runs = ev.find_runs([logs])
    stats = ev.run_statistics(runs, window=100)
    train = stats[stats["phase"] == "train"]
    one = train.iloc[0]
    run = next(r for r in runs if r.path == one["path"])
    assert one["best_100"] == pytest.approx(ev.best_window_average(run.episodes["r"], 100))
    summary = ev.aggregate_statistics(stats)
    row = summary[(summary["phase"] == "train") & (summary["label"] == "BPPO")].iloc[0]
    per_seed = train[train["label"] == "BPPO"]["mean"]
    assert row["mean_mean"] == pytest.approx(per_seed.mean())
    assert row["mean_std"] == pytest.approx(per_seed.std(ddof=0))
    assert row["seeds"] == 2
    md = ev.markdown_tables(summary)
    assert "| BPPO_DEMO (reduced) |" in md and "Best average reward over 100 episodes" in md and "±" in md
    assert md.index("training episodes") < md.index("test episodes")


def _image_ok(path: str) -> None:
    import matplotlib.image as mpimg

    assert os.path.getsize(path) > 15_000
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 400
    assert img[..., :3].std() > 0.05  # not a blank canvas


def test_write_report_files_and_plots(logs, tmp_path) -> None:
    out = str(tmp_path / "report")
    result = ev.write_report([logs], out, smooth=20)
    names = sorted(os.path.basename(f) for f in result["files"])
    slug = ENV.replace("/", "-")
    assert names == sorted(
        ["runs.csv", "summary.csv", "summary.md", f"training_{slug}.png", f"test_{slug}.png", f"reduced_{slug}.png"]
    )
    for f in result["files"]:
        if f.endswith(".png"):
            _image_ok(f)
    summary = pd.read_csv(os.path.join(out, "summary.csv"))
    assert {"mean_mean", "mean_std", "best_100_mean", "success_rate_mean", "seeds"} <= set(summary.columns)
    assert set(summary["phase"]) == {"train", "test:DoomNavigateDense-v0", "test:DoomNavigateDense-v0-dense=False"}


def test_evaluate_episodes_reports_success() -> None:
    import gymnasium as gym

    import sb3_branching  # noqa: F401
    from sb3_branching import BPPO, HybridActionWrapper

    env = HybridActionWrapper(gym.make("sb3_branching/HybridTarget-v0"))
    model = BPPO("MlpPolicy", env, n_steps=64, batch_size=32)
    df = ev.evaluate_episodes(model, env, n_episodes=3)
    assert len(df) == 3 and (df["l"] == 8).all()
    assert df["is_success"].isna().all()  # the toy task defines no success


def test_rollout_episodes_counts_returns_lengths_and_successes():
    import gymnasium as gym

    from sb3_branching.common.evaluation import rollout_episodes

    class Countdown(gym.Env):
        """Episode i lasts i + 1 steps, reward 1 per step; success on even episodes."""

        observation_space = gym.spaces.Box(0, 10, (1,))
        action_space = gym.spaces.Discrete(2)

        def __init__(self):
            self.episode, self.t = -1, 0

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.episode, self.t = self.episode + 1, 0
            return np.array([self.t], dtype=np.float32), {}

        def step(self, action):
            self.t += 1
            done = self.t > self.episode
            info = {"is_success": self.episode % 2 == 0} if done else {}
            return np.array([self.t], dtype=np.float32), 1.0, done, False, info

    seen = []
    df = rollout_episodes(Countdown(), lambda obs: seen.append(float(obs[0])) or 0, n_episodes=3, seed=0)
    assert df["l"].tolist() == [1, 2, 3] and df["r"].tolist() == [1.0, 2.0, 3.0]
    assert df["is_success"].tolist() == [1.0, 0.0, 1.0]
    assert seen == [0.0, 0.0, 1.0, 0.0, 1.0, 2.0]  # act sees each observation, resets included
    with pytest.raises(ValueError, match="n_episodes"):
        rollout_episodes(Countdown(), lambda obs: 0, n_episodes=0)
