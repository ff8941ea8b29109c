"""Reports (sb3_branching.report): Monitor logs, statistics, run discovery and labels, tables, plots, bad files."""

from __future__ import annotations

import glob
import os
import warnings
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from script_helpers import load_benchmark
from stable_baselines3.common.monitor import LoadMonitorResultsError, ResultsWriter, load_results

from sb3_branching import report as rp
from sb3_branching.report.plots import progress_curve, smoothed_curve

ENV = "sb3_branching/DoomNavigateDense-v0"
SLUG = ENV.replace("/", "-")
REPO = Path(__file__).resolve().parent.parent


# --- fixtures: real Monitor logs (SB3's ResultsWriter) and rl-zoo3 run folders -------------------------------------
def _write_monitor(path: str, rewards, lengths, t_start: float = 0.0, times=None, success=None) -> str:
    """A Monitor log as SB3's ``Monitor`` writes it (``ResultsWriter``: header line, columns, one row per episode)."""
    extra = ("is_success",) if success is not None else ()
    writer = ResultsWriter(path, header={"t_start": t_start, "env_id": ENV}, extra_keys=extra)
    times = np.arange(1, len(rewards) + 1, dtype=float) if times is None else times
    for i, (reward, length, t) in enumerate(zip(rewards, lengths, times)):
        row = {"r": round(float(reward), 6), "l": int(length), "t": round(float(t), 6)}
        if success is not None:
            row["is_success"] = bool(success[i])
        writer.write_row(row)
    writer.close()
    return path


def _zoo_run(root: str, algo: str, n: int, seed: int, rewards, demo: bool = False, reduced: bool = False, **extra) -> str:
    """A run folder as rl-zoo3 writes it: <root>/<algo>/<env>_<n>/{0.monitor.csv, <env>/{config,args}.yml}."""
    run = os.path.join(root, algo, f"{SLUG}_{n}")
    wrappers = ["sb3_branching.HybridActionWrapper"]
    if reduced:
        wrappers.insert(0, "sb3_branching.envs.minerl.ReduceActionDims")
    config = OrderedDict(env_wrapper=wrappers, n_timesteps=1000, policy="MultiInputPolicy", **extra)
    if demo:
        config["callback"] = [{"sb3_branching.cli.LearnFromDemonstrations": {"data_dir": "data"}}]
    os.makedirs(os.path.join(run, SLUG))
    with open(os.path.join(run, SLUG, "config.yml"), "w") as fh:
        yaml.dump(config, fh)  # the zoo dumps an OrderedDict (python tags)
    with open(os.path.join(run, SLUG, "args.yml"), "w") as fh:
        yaml.dump(OrderedDict(algo=algo, env=ENV, seed=seed), fh)
    if rewards is not None:
        rewards = np.asarray(rewards, dtype=float)
        _write_monitor(os.path.join(run, "0.monitor.csv"), rewards, np.full(len(rewards), 10), success=rewards > 50)
    return run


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
    # test episodes of the demonstration runs, dense and sparse
    for n in (2, 4):
        run = os.path.join(root, "bppo", f"{SLUG}_{n}")
        for test, mean in (("DoomNavigateDense-v0", 80.0), ("DoomNavigateDense-v0-dense=False", 30.0)):
            r = np.clip(rng.normal(mean, 30, 25), 0, None)
            _write_monitor(os.path.join(run, "tests", test, "0.monitor.csv"), r, np.full(25, 100), success=r > 60)
    return root


DEMO = "BPPO + LearnFromDemonstrations"
#: what an experiment script would pass to get the thesis' names (benchmarks/experiments.py does it by folder)
THESIS = {DEMO: "BPPO_DEMO"}


# --- statistics ----------------------------------------------------------------------------------------------------
def test_best_window_average_hand_computed() -> None:
    # 250 episodes: 0..249; the best 100-episode window is 150..249, average 199.5
    assert rp.best_window_average(np.arange(250), 100) == pytest.approx(199.5)
    # a bump in the middle: window 3 over [0, 5, 9, 7, 1, 0] -> (5 + 9 + 7) / 3
    assert rp.best_window_average([0, 5, 9, 7, 1, 0], 3) == pytest.approx(7.0)
    # fewer episodes than the window: the average of all of them
    assert rp.best_window_average([1.0, 2.0, 6.0], 100) == pytest.approx(3.0)
    assert np.isnan(rp.best_window_average([], 100))
    with pytest.raises(ValueError, match="window"):
        rp.best_window_average([1.0], 0)


def test_episode_statistics() -> None:
    rewards = [-2.0, 4.0, 1.0, 10.0, 7.0]
    stats = rp.episode_statistics(rewards, successes=[False, True, None, True, False], window=2)
    assert stats["mean"] == pytest.approx(4.0)
    assert stats["median"] == pytest.approx(4.0)
    assert (stats["min"], stats["max"]) == (-2.0, 10.0)
    assert stats["best_100"] == pytest.approx(8.5)  # (10 + 7) / 2
    assert stats["success_rate"] == pytest.approx(0.5)  # 2 of the 4 reported
    assert stats["episodes"] == 5
    assert np.isnan(rp.episode_statistics(rewards)["success_rate"])
    with pytest.raises(ValueError, match="success flags"):
        rp.episode_statistics(rewards, successes=[True])


def test_smoothed_curve_is_a_moving_average_from_the_first_episode() -> None:
    df = pd.DataFrame({"r": [0.0, 4.0, 2.0, 6.0, 10.0], "l": [3, 2, 5, 1, 4]})
    x, y = smoothed_curve(df, 3)
    assert x.tolist() == [3, 5, 10, 11, 15]  # cumulative env steps
    assert y.tolist() == pytest.approx([0.0, 2.0, 2.0, 4.0, 6.0])  # means of the last <= 3 episodes
    assert smoothed_curve(df, 100)[1].tolist() == pytest.approx([0.0, 2.0, 2.0, 3.0, 4.4])


# --- Monitor logs --------------------------------------------------------------------------------------------------
def test_load_episodes_orders_envs_by_t_start_plus_t(tmp_path) -> None:
    # env 0 started at t_start 100 (episodes end at 101 and 103), env 1 at 98 (episodes end at 100.5 and 102):
    # in file order by relative t the rewards would read 10, 20, 30, 40; in time order they are 20, 10, 40, 30
    _write_monitor(str(tmp_path / "0.monitor.csv"), [10.0, 30.0], [5, 6], t_start=100.0, times=[1.0, 3.0])
    _write_monitor(str(tmp_path / "1.monitor.csv"), [20.0, 40.0], [7, 8], t_start=98.0, times=[2.5, 4.0])
    df = rp.load_episodes(str(tmp_path))
    assert df["r"].tolist() == [20.0, 10.0, 40.0, 30.0]
    assert df["t"].tolist() == pytest.approx([2.5, 3.0, 4.0, 5.0])  # seconds after the earliest t_start (98)
    assert df["timesteps"].tolist() == [7, 12, 20, 26]
    sb3 = load_results(str(tmp_path))  # the same merge as SB3's own reader
    assert sb3["r"].tolist() == df["r"].tolist() and sb3["t"].tolist() == pytest.approx(df["t"].tolist())


def test_load_episodes_merges_envs_in_time_order(tmp_path) -> None:
    _write_monitor(str(tmp_path / "0.monitor.csv"), [1.0, 3.0], [5, 5], times=[1.0, 2.0])
    _write_monitor(str(tmp_path / "1.monitor.csv"), [2.0], [7], times=[1.5])
    df = rp.load_episodes(str(tmp_path))
    assert df["r"].tolist() == [1.0, 2.0, 3.0]
    assert df["timesteps"].tolist() == [5, 12, 17]
    with pytest.raises(FileNotFoundError):
        rp.load_episodes(str(tmp_path / "nothing"))
    with pytest.raises(ValueError, match="on_error"):
        rp.load_episodes(str(tmp_path), on_error="ignore")


GOOD_HEADER = '#{"t_start": 50.0, "env_id": "x"}\n'
CORRUPT_CASES = [
    ("bad row", GOOD_HEADER + "r,l,t\n1.0,5,1.0\n2.0,5,2.0,9\n3.0,5,3.0\n", "line 4 has 4 fields"),
    ("not a number", GOOD_HEADER + "r,l,t\n1.0,5,1.0\nabc,5,2.0\n3.0,5,3.0\n", "line 4: 'r' is not a number"),
    ("empty", "", "empty file"),
    ("not utf-8", GOOD_HEADER + "r,l,t\n1.0,5,1.0\n\udcff\udcfe,5,2.0\n", "not UTF-8 text"),
    ("no t column", GOOD_HEADER + "r,l,time\n1.0,5,1.0\n", "no 't' column"),
    ("no header", "r,l,t\n1.0,5,1.0\n", "line 1 is not a Monitor header"),
]


@pytest.mark.parametrize(("case", "content", "reason"), CORRUPT_CASES, ids=[c[0] for c in CORRUPT_CASES])
def test_corrupt_monitor_file_is_named_and_skipped_or_raised(tmp_path, case, content, reason) -> None:
    _write_monitor(str(tmp_path / "0.monitor.csv"), [1.0, 2.0], [5, 5], t_start=10.0)
    bad = tmp_path / "1.monitor.csv"
    bad.write_bytes(content.encode("utf-8", errors="surrogateescape"))  # "\udcff": the byte 0xff
    with pytest.warns(UserWarning, match=rf"{bad}: .*{reason}.*; file skipped"):
        df = rp.load_episodes(str(tmp_path))
    assert df["r"].tolist() == [1.0, 2.0]  # the readable file's episodes, no more
    with pytest.raises(rp.MonitorFileError, match=reason) as info:
        rp.load_episodes(str(tmp_path), on_error="raise")
    assert str(info.value).startswith(f"{bad}: ") and info.value.path == str(bad)
    assert isinstance(info.value, LoadMonitorResultsError)  # catchable as SB3's own error


@pytest.mark.parametrize("last", ["4.0,5,4.", "4.0,5\n"], ids=["no newline", "missing field"])
def test_truncated_last_line_is_not_an_episode(tmp_path, last) -> None:
    path = _write_monitor(str(tmp_path / "0.monitor.csv"), [1.0, 2.0, 3.0], [5, 5, 5])
    with open(path, "a") as fh:
        fh.write(last)  # the Monitor's process died while writing its 4th episode
    for on_error in ("skip", "raise"):
        with pytest.warns(UserWarning, match=rf"{path}: last line is incomplete"):
            df = rp.load_episodes(str(tmp_path), on_error=on_error)
        assert df["r"].tolist() == [1.0, 2.0, 3.0] and df["timesteps"].tolist() == [5, 10, 15]


def test_truncated_row_before_the_last_is_a_corrupt_file(tmp_path) -> None:
    path = tmp_path / "0.monitor.csv"
    path.write_text(GOOD_HEADER + "r,l,t\n1.0,5,1.0\n2.0,5\n3.0,5,3.0\n")
    with pytest.raises(rp.MonitorFileError, match="line 4 has 2 fields"):
        rp.load_episodes(str(tmp_path), on_error="raise")


# --- runs and their labels -----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("algo", "extra", "model", "reduced"),
    [
        ("ppo", {"env_wrapper": ["sb3_branching.HybridActionWrapper", "sb3_branching.ContinuousRelaxation"]},
         "PPO + ContinuousRelaxation", False),
        ("a2c", {"policy": "sb3_branching.BranchingPolicy"}, "A2C", False),
        ("bppo", {"branch_loss": "joint"}, "BPPO", False),
        ("bppo", {"callback": ["sb3_branching.cli.LearnFromDemonstrations"]}, DEMO, False),
        ("bdq", {"callback": {"sb3_branching.cli.LearnFromDemonstrations": {"pretrain_steps": 10}},
                 "env_wrapper": ["sb3_branching.envs.minerl.ReduceActionDims", "sb3_branching.HybridActionWrapper"]},
         "BDQ + LearnFromDemonstrations", True),
    ],
)  # fmt: skip
def test_generic_model_names_from_saved_hyperparameters(tmp_path, algo, extra, model, reduced) -> None:
    run = _zoo_run(str(tmp_path), algo, 1, 0, [1.0, 2.0])
    config_path = os.path.join(run, SLUG, "config.yml")
    with open(config_path) as fh:
        config = yaml.load(fh, Loader=yaml.UnsafeLoader)
    config.update(extra)
    with open(config_path, "w") as fh:
        yaml.dump(config, fh)
    (found,) = rp.find_runs([run])
    assert (found.model, found.reduced, found.algo, found.env, found.seed) == (model, reduced, algo, ENV, 0)


def test_runs_with_different_hyperparameters_are_not_seeds_of_one_model(tmp_path) -> None:
    root = str(tmp_path)
    for seed in (0, 1):
        _zoo_run(root, "bppo", 1 + seed, seed, [1.0, 2.0], branch_loss="mean")
    _zoo_run(root, "bppo", 3, 0, [3.0], branch_loss="joint")
    _zoo_run(root, "bppo", 4, 0, [4.0], branch_loss="mean", policy_kwargs="dict(fixed_std=1.0)")
    _zoo_run(root, "bppo", 5, 0, [5.0], branch_loss="mean", reduced=True)
    _zoo_run(root, "bdq", 1, 0, [6.0], learning_rate=0.001)  # alone under its name: nothing to tell apart
    labels = sorted(r.label for r in rp.find_runs([root]))
    assert labels == [
        "BDQ",
        "BPPO (branch_loss=joint)",
        "BPPO (branch_loss=mean)",
        "BPPO (branch_loss=mean)",
        "BPPO (branch_loss=mean) (reduced)",  # same model as the original runs: comparable in the reduced plot
        "BPPO (branch_loss=mean, policy_kwargs=dict(fixed_std=1.0))",
    ]


def test_labels_by_run_folder_or_model_name(logs) -> None:
    demo_seed0 = os.path.join(logs, "bppo", f"{SLUG}_2")
    runs = rp.find_runs([logs], labels={DEMO: "demo", os.path.join(logs, "bdq"): "dqn-ish", demo_seed0: "special"})
    by_path = {os.path.relpath(r.path, logs): r.label for r in runs}
    assert by_path[os.path.join("bppo", f"{SLUG}_2")] == "special"  # the deepest folder wins
    assert by_path[os.path.join("bppo", f"{SLUG}_4")] == "demo"
    assert by_path[os.path.join("bppo", f"{SLUG}_10")] == "demo (reduced)"
    assert by_path[os.path.join("bdq", f"{SLUG}_1")] == by_path[os.path.join("bdq", f"{SLUG}_2")] == "dqn-ish"
    assert by_path[os.path.join("bppo", f"{SLUG}_1")] == "BPPO"


def test_find_runs_labels_models(logs) -> None:
    runs = rp.find_runs([logs])
    assert sorted(r.label for r in runs) == sorted(["BDQ"] * 2 + ["BPPO"] * 2 + [DEMO] * 2 + [f"{DEMO} (reduced)"] * 2)
    runs = rp.find_runs([logs], labels=THESIS)
    labels = sorted(r.label for r in runs)
    assert labels == sorted(["BDQ"] * 2 + ["BPPO"] * 2 + ["BPPO_DEMO"] * 2 + ["BPPO_DEMO (reduced)"] * 2)
    demo = [r for r in runs if r.label == "BPPO_DEMO"]
    assert {r.seed for r in demo} == {0, 1}
    assert set(demo[0].tests) == {"DoomNavigateDense-v0", "DoomNavigateDense-v0-dense=False"}
    assert all(len(r.episodes) == 300 for r in runs)  # tests/ folders are not runs
    os.makedirs(os.path.join(os.path.dirname(logs), "empty"))
    with pytest.raises(FileNotFoundError, match="No training run"):
        rp.find_runs([os.path.join(os.path.dirname(logs), "empty")])


def test_saved_config_is_read_without_running_python_tags(tmp_path) -> None:
    run = _zoo_run(str(tmp_path), "bppo", 1, 0, [1.0])
    marker = tmp_path / "executed"
    config_path = os.path.join(run, SLUG, "config.yml")
    with open(config_path) as fh:
        text = fh.read()
    assert text.startswith("!!python/object/apply:collections.OrderedDict\n")  # the zoo's format
    with open(config_path, "w") as fh:
        fh.write(text + f"  - - evil\n    - !!python/object/apply:os.system ['touch {marker}']\n")
    (found,) = rp.find_runs([run])
    assert not marker.exists()
    assert found.model == "BPPO" and found.config["policy"] == "MultiInputPolicy"
    assert found.config["evil"] == [f"touch {marker}"]  # the tag's plain value


# --- statistics, tables, plots -------------------------------------------------------------------------------------
def test_statistics_across_seeds(logs) -> None:
    runs = rp.find_runs([logs], labels=THESIS)
    stats = rp.run_statistics(runs, window=100)
    train = stats[stats["phase"] == "train"]
    one = train.iloc[0]
    run = next(r for r in runs if r.path == one["path"])
    assert one["best_100"] == pytest.approx(rp.best_window_average(run.episodes["r"], 100))
    summary = rp.aggregate_statistics(stats)
    row = summary[(summary["phase"] == "train") & (summary["label"] == "BPPO")].iloc[0]
    per_seed = train[train["label"] == "BPPO"]["mean"]
    assert row["mean_mean"] == pytest.approx(per_seed.mean())
    assert row["mean_std"] == pytest.approx(per_seed.std(ddof=0))
    assert row["seeds"] == 2
    md = rp.markdown_tables(summary)
    assert "| BPPO_DEMO (reduced) |" in md and "Best average reward over 100 episodes" in md and "±" in md
    assert md.index("training episodes") < md.index("test episodes")


def _episodes(rewards, lengths, times=None) -> pd.DataFrame:
    times = np.arange(1, len(rewards) + 1, dtype=float) if times is None else times
    return pd.DataFrame({"r": np.asarray(rewards, dtype=float), "l": lengths, "t": np.asarray(times, dtype=float)})


def test_per_part_means_hand_computed() -> None:
    # episodes end at steps 10, 20, 30, 40: halves (0, 20] and (20, 40]
    four = _episodes([1.0, 2.0, 3.0, 4.0], [10, 10, 10, 10])
    np.testing.assert_allclose(rp.per_part_means(four, total_steps=40, parts=2), [1.5, 3.5])
    np.testing.assert_allclose(rp.per_part_means(four, parts=2), [1.5, 3.5])  # default total: the last step (40)
    np.testing.assert_allclose(rp.per_part_means(four, total_steps=40, parts=4), [1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(rp.per_part_means(four, total_steps=40, parts=1), [2.5])
    # the budget was 80 steps: everything ended in the first half, the second is empty
    out = rp.per_part_means(four, total_steps=80, parts=2)
    assert out[0] == pytest.approx(2.5) and np.isnan(out[1])
    # an empty part in the middle: one long episode spans (10, 30]
    gap = _episodes([1.0, 5.0, 7.0], [10, 20, 10])
    out = rp.per_part_means(gap, total_steps=40, parts=4)
    assert out[0] == 1.0 and np.isnan(out[1]) and out[2] == 5.0 and out[3] == 7.0
    # episodes past the budget (the last rollout of a run that went past -n) count in the last part
    np.testing.assert_allclose(rp.per_part_means(four, total_steps=30, parts=3), [1.0, 2.0, 3.5])
    # no episodes: all nan, with and without a total
    assert np.isnan(rp.per_part_means(_episodes([], []), total_steps=40, parts=3)).all()
    assert rp.per_part_means(_episodes([], []), parts=3).shape == (3,)


def test_per_part_means_orders_episodes_by_time() -> None:
    # in time order: r=1 (l=30) ends at step 30, r=2 (l=5) at 35, r=3 (l=5) at 40; in row order the steps would be
    # 5 (r=3), 35 (r=1), 40 (r=2), and the halves of 60 steps 3 | 1.5
    shuffled = _episodes([3.0, 1.0, 2.0], [5, 30, 5], times=[3.0, 1.0, 2.0])
    np.testing.assert_allclose(rp.per_part_means(shuffled, total_steps=60, parts=2), [1.0, 2.5])
    np.testing.assert_allclose(rp.per_part_means(shuffled, total_steps=40, parts=2), [np.nan, 2.0])
    in_order = _episodes([1.0, 2.0, 3.0], [30, 5, 5])
    for total, parts in ((60, 2), (40, 4), (None, 3)):
        np.testing.assert_array_equal(rp.per_part_means(shuffled, total, parts), rp.per_part_means(in_order, total, parts))
    np.testing.assert_allclose(rp.per_part_means(shuffled, parts=4), [np.nan, np.nan, 1.0, 2.5])  # default total 40


def test_per_part_means_errors() -> None:
    four = _episodes([1.0, 2.0, 3.0, 4.0], [10, 10, 10, 10])
    with pytest.raises(ValueError, match="parts must be >= 1, got 0"):
        rp.per_part_means(four, total_steps=40, parts=0)
    with pytest.raises(ValueError, match="total_steps must be >= 0, got -1"):
        rp.per_part_means(four, total_steps=-1)
    with pytest.raises(ValueError, match="no 't' column"):
        rp.per_part_means(four.drop(columns="t"))
    with pytest.raises(ValueError, match="parts must be >= 1"):
        rp.run_part_means([], parts=0)


def test_run_part_means_over_seeds_and_the_runs_total_steps(tmp_path) -> None:
    root = str(tmp_path / "logs")
    # each run: 50 episodes of 10 steps (ending at steps 10..500) of a budget of n_timesteps=1000 (config.yml)
    seed0 = _zoo_run(root, "bppo", 1, 0, np.arange(50.0))
    seed1 = _zoo_run(root, "bppo", 2, 1, np.arange(50.0) + 10.0)
    _zoo_run(root, "bdq", 1, 0, np.full(50, 7.0))
    runs = rp.find_runs([root])
    assert [(r.label, r.seed, rp.run_total_steps(r)) for r in runs] == [("BDQ", 0, 1000), ("BPPO", 0, 1000), ("BPPO", 1, 1000)]
    frame = rp.run_part_means(runs, parts=4)
    assert frame.columns.tolist() == ["env", "label", "seeds", "part_1", "part_2", "part_3", "part_4"]
    assert frame["env"].tolist() == [ENV, ENV] and frame["label"].tolist() == ["BDQ", "BPPO"]
    assert frame["seeds"].tolist() == [1, 2]
    bppo = frame.set_index("label").loc["BPPO"]
    # parts of 250 steps: seed 0 has rewards 0..24 (mean 12) and 25..49 (37) in parts 1, 2; seed 1 22 and 47
    assert [bppo["part_1"], bppo["part_2"]] == pytest.approx([17.0, 42.0])
    assert np.isnan(bppo["part_3"]) and np.isnan(bppo["part_4"])  # the logs stop at step 500 of 1000
    # rl-zoo3's -n (args.yml) overrides config.yml's n_timesteps: parts of 125 steps
    for run_dir in (seed0, seed1):
        args_path = os.path.join(run_dir, SLUG, "args.yml")
        with open(args_path) as fh:
            args = yaml.load(fh, Loader=yaml.UnsafeLoader)
        args["n_timesteps"] = 500
        with open(args_path, "w") as fh:
            yaml.dump(args, fh)
    runs = rp.find_runs([root])  # a run's args.yml is read when it is loaded
    assert [rp.run_total_steps(r) for r in runs] == [1000, 500, 500]
    bppo = rp.run_part_means(runs, parts=4).set_index("label").loc["BPPO"]
    # seed 0: 0..11 | 12..24 | 25..36 | 37..49 -> 5.5, 18, 30.5, 43; seed 1: +10
    assert [bppo[f"part_{k}"] for k in range(1, 5)] == pytest.approx([10.5, 23.0, 35.5, 48.0])
    # no budget known: the step of the last episode (500 for the BDQ run, whose config says 1000)
    runs[0].config.pop("n_timesteps")
    assert rp.run_total_steps(runs[0]) is None
    bdq = rp.run_part_means(runs, parts=4).set_index("label").loc["BDQ"]
    assert bdq["seeds"] == 1 and [bdq[f"part_{k}"] for k in range(1, 5)] == [7.0] * 4
    assert rp.run_part_means([]).empty
    assert rp.run_part_means([rp.RunInfo(path=root, algo="bppo", env=ENV, model="BPPO")]).empty  # no episodes


def test_per_part_table_markdown() -> None:
    frame = pd.DataFrame(
        {
            "env": ["EnvB", "EnvA", "EnvA"],
            "label": ["BPPO", "BDQ", "PPO"],
            "seeds": [1, 3, 2],
            "part_1": [1.0, -2.26, 0.0],
            "part_2": [np.nan, 10.04, 3.0],
            "part_3": [2.0, 11.96, 4.5],
        }
    )
    md = rp.per_part_table(frame)
    assert md.split("\n") == [
        "### EnvA: mean training reward in each 1/3 of the env steps",
        "",
        "| Model | Seeds | part 1/3 | part 2/3 | part 3/3 |",
        "|---|---|---|---|---|",
        "| BDQ | 3 | -2.3 | 10.0 | 12.0 |",
        "| PPO | 2 | 0.0 | 3.0 | 4.5 |",
        "",
        "### EnvB: mean training reward in each 1/3 of the env steps",
        "",
        "| Model | Seeds | part 1/3 | part 2/3 | part 3/3 |",
        "|---|---|---|---|---|",
        "| BPPO | 1 | 1.0 | - | 2.0 |",
        "",
    ]
    assert rp.per_part_table(pd.DataFrame()) == ""


@pytest.mark.parametrize(
    "name", sorted(d.name for d in (REPO / "benchmarks" / "results").iterdir() if (d / "runs.csv").is_file())
)
def test_committed_benchmark_tables_regenerate_from_runs_csv(name) -> None:
    """benchmarks/results/<name>/: runs.csv -> summary.csv and summary.md, exactly as they were written."""
    folder = REPO / "benchmarks" / "results" / name
    summary = rp.aggregate_statistics(pd.read_csv(folder / "runs.csv"))
    pd.testing.assert_frame_equal(summary, pd.read_csv(folder / "summary.csv"), check_dtype=False)
    md = (folder / "summary.md").read_text()
    assert md.split("\n", 1)[1] == "\n" + rp.markdown_tables(summary)


def _image_ok(path: str) -> None:
    import matplotlib.image as mpimg

    assert os.path.getsize(path) > 15_000
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 400
    assert img[..., :3].std() > 0.05  # not a blank canvas


def test_write_report_files_and_plots(logs, tmp_path) -> None:
    out = str(tmp_path / "report")
    result = rp.write_report([logs], out, smooth=20, labels=THESIS)
    names = sorted(os.path.basename(f) for f in result["files"])
    assert names == sorted(
        ["runs.csv", "summary.csv", "summary.md", f"training_{SLUG}.png", f"test_{SLUG}.png", f"reduced_{SLUG}.png"]
    )
    for f in result["files"]:
        if f.endswith(".png"):
            _image_ok(f)
    summary = pd.read_csv(os.path.join(out, "summary.csv"))
    assert {"mean_mean", "mean_std", "best_100_mean", "success_rate_mean", "seeds"} <= set(summary.columns)
    assert set(summary["phase"]) == {"train", "test:DoomNavigateDense-v0", "test:DoomNavigateDense-v0-dense=False"}
    assert set(summary["label"]) == {"BDQ", "BPPO", "BPPO_DEMO", "BPPO_DEMO (reduced)"}
    assert result["failed"] == [] and "Failed" not in (tmp_path / "report" / "summary.md").read_text()


# --- the runs' progress logs: policy std and losses on the demonstrations -------------------------------------------
def _progress_log(run: str, rows: list[dict]) -> None:
    """A progress log as ``python -m sb3_branching train`` writes it (SB3's logger, CSV output), compressed as a
    finished campaign run's."""
    from stable_baselines3.common.logger import configure

    from sb3_branching.common.checkpoints import compress_run_logs

    logger = configure(run, ["csv"])
    for row in rows:
        for key, value in row.items():
            logger.record(key, value)
        logger.dump()
    logger.close()
    compress_run_logs(run, recursive=False)
    assert os.path.isfile(os.path.join(run, "progress.csv.gz")) and not os.path.exists(os.path.join(run, "progress.csv"))


def _training_rows(std: float, per_branch: bool = True, bc: bool = False) -> list[dict]:
    rows = []
    for i, t in enumerate(range(256, 3001, 256)):
        row = {"time/total_timesteps": t, "train/loss": 1.0 / (i + 1), "train/clip_fraction": 0.1}
        stds = {"train/std/steer[0]": std * 0.9**i, "train/std/steer[1]": std * 0.8**i}
        row.update(stds if per_branch else {"train/std": float(np.mean(list(stds.values())))})
        if bc and i % 3 == 2:
            row.update({"bc/loss": 0.5 * 0.9**i, "bc/phases": i // 3 + 1})
        rows.append(row)
    return rows


def test_report_plots_policy_std_and_bc_losses_from_compressed_progress_logs(logs, tmp_path) -> None:
    """BPPO and BPPO_DEMO runs with progress logs (two seeds each), BDQ and the reduced runs without (skipped
    silently): ``std_<env>.png`` and ``bc_loss_<env>.png`` beside the training curves."""
    for n, seed in ((1, 0), (3, 1)):
        _progress_log(os.path.join(logs, "bppo", f"{SLUG}_{n}"), _training_rows(1.0 + 0.1 * seed))
    for n, seed in ((2, 0), (4, 1)):
        pretrain = [{"pretrain/loss": 2.0 / step, "pretrain/gradient_steps": 100 * step} for step in range(1, 6)]
        _progress_log(os.path.join(logs, "bppo", f"{SLUG}_{n}"), pretrain + _training_rows(0.5 + 0.1 * seed, bc=True))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the runs without a progress log are no problem
        result = rp.write_report([logs], str(tmp_path / "report"), smooth=20, labels=THESIS)
    names = sorted(os.path.basename(f) for f in result["files"])
    assert f"std_{SLUG}.png" in names and f"bc_loss_{SLUG}.png" in names
    for f in result["files"]:
        if f.endswith(".png"):
            _image_ok(f)
    by_label = {run.label: run for run in result["runs"] if run.progress is not None}
    assert sorted(by_label) == ["BPPO", "BPPO_DEMO"]  # BDQ, BPPO_DEMO (reduced): no progress log
    demo = by_label["BPPO_DEMO"].progress
    assert demo["pretrain/loss"].notna().sum() == 5 and demo["bc/loss"].notna().sum() == 3
    # the curves the plots average: the rows that logged both keys, in logging order
    x, y = progress_curve(demo, "time/total_timesteps", "bc/loss")
    assert x.tolist() == [768, 1536, 2304] and y == pytest.approx([0.5 * 0.9**i for i in (2, 5, 8)])
    assert progress_curve(demo, "pretrain/gradient_steps", "pretrain/loss")[0].tolist() == [100, 200, 300, 400, 500]
    assert progress_curve(demo, "time/total_timesteps", "pretrain/loss") is None  # (pretraining rows have no env steps)


def test_policy_std_plot_takes_the_mean_std_of_older_logs_and_skips_runs_without(tmp_path) -> None:
    root = str(tmp_path / "logs")
    rng = np.random.default_rng(0)
    old = _zoo_run(root, "bppo", 1, 0, rng.normal(10, 1, 40))
    _progress_log(old, _training_rows(1.0, per_branch=False))  # train/std only (before the per-branch keys)
    _zoo_run(root, "bdq", 1, 0, rng.normal(10, 1, 40))  # no progress log at all
    runs = rp.find_runs([root])
    assert [run.progress is None for run in runs] == [True, False]  # BDQ, BPPO
    assert rp.plot_policy_std(runs, str(tmp_path / "std.png")) == str(tmp_path / "std.png")
    _image_ok(str(tmp_path / "std.png"))
    assert rp.plot_bc_losses(runs, str(tmp_path / "bc.png")) is None and not (tmp_path / "bc.png").exists()
    assert rp.plot_policy_std(runs[:1], str(tmp_path / "none.png")) is None
    with open(os.path.join(old, "progress.csv.gz"), "r+b") as fh:
        fh.truncate(20)  # a damaged log: named, left out of the plots
    with pytest.warns(UserWarning, match=r"progress\.csv\.gz: not a complete gzip file .*; not plotted"):
        runs = rp.find_runs([root])
    assert [run.progress for run in runs] == [None, None] and len(runs[1].episodes) == 40


# --- failed runs and bad files in a report -------------------------------------------------------------------------
def _failed_runs(root: str) -> dict[str, str]:
    """Three runs that failed before their first finished episode, beside the good ones."""
    header_only = _zoo_run(root, "bppo", 20, 5, [])  # a Monitor log with no episode
    corrupt = _zoo_run(root, "bppo", 21, 6, None)
    with open(os.path.join(corrupt, "0.monitor.csv"), "wb") as fh:
        fh.write(b"\x00\xff garbage")
    no_log = _zoo_run(root, "bdq", 22, 7, None)  # crashed before its env was made: config, no Monitor log
    return {"header only": header_only, "corrupt": corrupt, "no log": no_log}


def test_write_report_lists_failed_runs_and_does_not_count_them(logs, tmp_path) -> None:
    failed = _failed_runs(logs)
    good = _zoo_run(logs, "bdq", 23, 9, [1.0, 2.0])
    with open(os.path.join(good, "1.monitor.csv"), "w") as fh:
        fh.write("r,l,t\n5,5,5\n")  # one bad file in a good run: skipped, named
    out = tmp_path / "report"
    with pytest.warns(UserWarning) as caught:
        result = rp.write_report([logs], str(out), smooth=20, labels=THESIS)
    messages = [str(w.message) for w in caught]
    assert any(m.startswith(os.path.join(failed["corrupt"], "0.monitor.csv") + ": not UTF-8") for m in messages)
    assert any(m.startswith(os.path.join(good, "1.monitor.csv") + ": line 1 is not a Monitor header") for m in messages)
    assert sorted(r.path for r in result["failed"]) == sorted(failed.values())
    assert len(result["runs"]) == 9 and all(len(r.episodes) for r in result["runs"])
    stats = pd.read_csv(out / "runs.csv")
    assert not set(failed.values()) & set(stats["path"])
    assert stats[stats["path"] == good]["episodes"].tolist() == [2.0]
    md = (out / "summary.md").read_text()
    assert md.startswith("# Episode rewards (9 runs, 3 failed)\n")
    table = md[md.index("### Failed runs") :]
    assert f"| {failed['header only']} | BPPO | no finished episode |" in table
    assert f"| {failed['no log']} | BDQ | no Monitor log (*monitor.csv) |" in table
    assert f"{os.path.join(failed['corrupt'], '0.monitor.csv')}: not UTF-8 text (byte 1)" in table
    with pytest.raises(rp.MonitorFileError, match=r"\.monitor\.csv: (line 1 is not a Monitor header|not UTF-8)"):
        rp.write_report([logs], str(tmp_path / "strict"), on_error="raise")


def test_report_of_failed_runs_only(tmp_path) -> None:
    failed = _failed_runs(str(tmp_path / "logs"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = rp.write_report([str(tmp_path / "logs")], str(tmp_path / "report"))
    assert result["runs"] == [] and len(result["failed"]) == len(failed)
    assert (tmp_path / "report" / "summary.md").read_text().startswith("# Episode rewards (0 runs, 3 failed)\n")
    assert [os.path.basename(f) for f in result["files"]] == ["runs.csv", "summary.csv", "summary.md"]


def test_cli_report_names_bad_files_and_strict_fails_with_the_path(logs, tmp_path, capsys) -> None:
    from sb3_branching.zoo.cli import main

    bad = os.path.join(logs, "bppo", f"{SLUG}_1", "1.monitor.csv")
    with open(bad, "w") as fh:
        fh.write("")
    failed = _zoo_run(logs, "bppo", 30, 3, [])
    with pytest.warns(UserWarning, match=f"{bad}: empty file"):
        result = main(["report", logs, "--out", str(tmp_path / "report"), "--smooth", "20"])
    assert len(result["runs"]) == 8
    out = capsys.readouterr().out
    assert "8 runs" in out and f"failed run (no finished episode): {failed}" in out
    with pytest.raises(SystemExit) as info:
        main(["report", logs, "--out", str(tmp_path / "strict"), "--strict"])
    assert info.value.code == 2
    assert f"{bad}: empty file" in capsys.readouterr().err


# --- benchmarks/experiments.py, benchmarks/thesis_report.py: the thesis' names and tables ----------------------------
def test_experiments_label_the_committed_runs_with_the_thesis_names() -> None:
    """Every run of benchmarks/results/*/runs.csv gets the thesis name it was published under, and every job of the
    campaign has a thesis name."""
    experiments, thesis_report = load_benchmark("experiments"), load_benchmark("thesis_report")
    job_list = experiments.jobs(["main", "reduced", "ablation", "extra"], [0, 1, 2], 1000, [0, 1], ["nav", "chop"])
    assert {thesis_report.model_of(job.name) for job in job_list} <= set(thesis_report.THESIS_NAMES)
    for path in sorted(glob.glob(str(REPO / "benchmarks/results/*/runs.csv"))):
        stats = pd.read_csv(path)
        for _, row in stats.iterrows():
            job = row["path"].split("/")  # <root>/runs/<section>/<job>/<algo>/<env>_<n>
            folder = "/".join(job[: job.index("runs") + 3])
            assert thesis_report.thesis_labels([folder]) == {folder: row["model"]}, row["path"]
            assert row["reduced"] == (job[job.index("runs") + 1] == "reduced")


def test_experiments_report_writes_the_thesis_tables(tmp_path) -> None:
    experiments = load_benchmark("experiments")
    root, rng = tmp_path / "experiments", np.random.default_rng(1)
    jobs = [("main", "nav-bppo"), ("main", "nav-bppo-demo"), ("main", "nav-ppo-relaxed"), ("reduced", "nav-bppo-reduced")]
    jobs.append(("ablation", "nav-bppo-joint"))
    for section, job in jobs:
        for seed in (0, 1):
            folder = root / "runs" / section / f"{job}-seed{seed}"
            algo = job.split("-")[1]
            demo, reduced = "demo" in job, "reduced" in job
            _zoo_run(str(folder), algo, 1, seed, rng.normal(10, 1, 40), demo=demo, reduced=reduced)
            (folder.parent / f"{folder.name}.done").write_text("1.0\n")
    results = tmp_path / "RESULTS.md"
    # no chop-fifths block (nor others the report fills): not written, no error
    names = ("status", "nav", "nav-tests", "chop", "nav-fifths")
    blocks = "".join(f"<!-- report:{n} -->\nold {n}\n<!-- /report:{n} -->\n" for n in names)
    results.write_text("# Results\n\nhand-written\n" + blocks + "closing text\n")
    experiments.report(str(root), str(tmp_path / "results"), results=str(results), status="3 of 4 runs are finished")
    tables = (tmp_path / "results" / "tables.md").read_text()
    # RESULTS.md: its blocks regenerated from the runs, the text around them kept
    filled = results.read_text()
    assert filled.startswith("# Results\n\nhand-written\n<!-- report:status -->\n3 of 4 runs are finished\n")
    assert filled.endswith("<!-- /report:nav-fifths -->\nclosing text\n") and "old " not in filled
    nav_block = filled[filled.index("<!-- report:nav -->") : filled.index("<!-- /report:nav -->")]
    per_seed = pd.read_csv(tmp_path / "results" / "nav" / "runs.csv").query("label == 'BPPO' and phase == 'train'")
    assert "| BPPO | " in nav_block and "| PPO_RELAXED | " in nav_block and "BPPO (reduced)" not in nav_block
    assert "\n*sb3_branching/DoomNavigateDense-v0: training episodes*\n" in nav_block and "###" not in filled
    assert "BPPO " + " / ".join(f"{v:.2f}" for v in per_seed.sort_values("seed")["mean"]) + ";" in nav_block
    assert "<!-- report:nav-tests -->\n(no test episodes)\n" in filled
    assert "<!-- report:chop -->\n(no finished runs yet)\n" in filled
    nav = tables[tables.index("## nav\n") : tables.index("## nav-reduced")]
    ours = nav[: nav.index("### Against the thesis")]
    assert [line.split(" |")[0] for line in ours.splitlines() if line.startswith("| ") and "±" in line] == [
        "| BPPO",
        "| BPPO_DEMO",
        "| PPO_RELAXED",
    ]
    reduced = tables[tables.index("## nav-reduced") :]
    assert "| BPPO (reduced) |" in reduced and "| BPPO_DEMO |" in reduced and "(no jobs.csv)" in tables
    # the thesis' Table 4.1 beside ours: our figures from the summary, the models not run named
    summary = pd.read_csv(tmp_path / "results" / "nav" / "summary.csv")
    train = summary[summary["phase"] == "train"].set_index("label")
    against = nav[nav.index("### Against the thesis' Table 4.1") :]
    bppo = train.loc["BPPO"]
    assert f"| BPPO | {bppo.mean_mean:.2f} ± {bppo.mean_std:.2f} | 49.27 | " in against
    assert "| BDQ | not run yet | 34.90 |" in against and "| BPPO_DEMO | not run yet | not run yet | 16% | 6% |" in against
    first, second = ("BPPO", "BPPO_DEMO") if bppo.mean_mean > train.loc["BPPO_DEMO"].mean_mean else ("BPPO_DEMO", "BPPO")
    assert f"ours {first} > {second}; thesis BPPO_DEMO > BPPO > BDQ_DEMO > BDQ; {int(first == 'BPPO_DEMO')} of 1 " in against
    assert "(models not run yet: BDQ_DEMO, BDQ)" in against
    assert (tmp_path / "results" / "nav-reduced" / f"reduced_{SLUG}.png").is_file()
    # learning per env step: nav's runs (main, extra) and the ablations, not the reduced ones; fifths of each run's
    # n_timesteps (1000; its 40 episodes of 10 steps end by step 400: in the first two fifths)
    fifths = filled[filled.index("<!-- report:nav-fifths -->") : filled.index("<!-- /report:nav-fifths -->")]
    assert "\nMean training episode reward per fifth of each run's env steps (episodes binned by the env step" in fifths
    assert "\n*sb3_branching/DoomNavigateDense-v0: mean training reward in each 1/5 of the env steps*\n" in fifths
    assert "| Model | Seeds | part 1/5 | part 2/5 | part 3/5 | part 4/5 | part 5/5 |" in fifths
    rows = [line for line in fifths.splitlines() if line.startswith("| ") and not line.startswith("| Model")]
    assert [row.split(" | ")[0] for row in rows] == ["| BPPO", "| BPPO (joint loss)", "| BPPO_DEMO", "| PPO_RELAXED"]
    bppo = rp.find_runs([str(root / "runs" / "main" / f"nav-bppo-seed{seed}") for seed in (0, 1)])
    halves = [np.mean([run.episodes["r"].iloc[part * 20 : (part + 1) * 20].mean() for run in bppo]) for part in (0, 1)]
    assert rows[0] == f"| BPPO | 2 | {halves[0]:.1f} | {halves[1]:.1f} | - | - | - |"
    assert "## nav-fifths\n\n" + fifths.split("\n", 1)[1].replace("*", "") in tables.replace("### ", "")
    assert "## chop-fifths\n\n(no finished runs yet)\n" in tables


def test_results_blocks_with_an_unknown_name_are_refused_and_the_file_is_kept(tmp_path) -> None:
    thesis_report = load_benchmark("thesis_report")
    path = tmp_path / "RESULTS.md"
    text = "<!-- report:nav -->\nx\n<!-- /report:nav -->\n<!-- report:navv -->\ny\n<!-- /report:navv -->\n"
    path.write_text(text)
    with pytest.raises(ValueError, match=r"RESULTS.md: unknown report block\(s\) navv; known: chop, nav"):
        thesis_report.fill_blocks(str(path), {"nav": "new", "chop": "c"})
    assert path.read_text() == text
    assert thesis_report.fill_blocks(str(path), {"nav": "new\n", "navv": "z"}) == ["nav", "navv"]
    assert path.read_text() == text.replace("\nx\n", "\nnew\n").replace("\ny\n", "\nz\n")


def test_thesis_orderings_compare_ties_and_pairs() -> None:
    thesis_report = load_benchmark("thesis_report")
    assert thesis_report.ordering({"A": 1.0, "B": 3.0, "C": 1.004, "D": 2.0}) == "B > D > C = A"  # tied at 2 decimals
    theirs = {"A": 4.0, "B": 3.0, "C": 0.0, "D": 0.0}
    assert thesis_report.pairs_in_order({"A": 5.0, "B": 6.0, "C": 0.001, "D": 0.0}, theirs) == (5, 6)  # A-B swapped
    assert thesis_report.pairs_in_order({"A": 5.0, "C": 1.0, "D": 0.0}, theirs) == (2, 3)  # C-D: ours not tied
    assert thesis_report.pairs_in_order({}, theirs) == (0, 0)
