"""``make train``'s job (sb3_branching.quickstart): a batched run that saves a loadable model and says how it compares
with random actions."""

import re

import pytest

from sb3_branching import BPPO
from sb3_branching.quickstart import compare_with_random, main


def test_quickstart_trains_batched_saves_and_compares_with_random(tmp_path, capsys):
    path = main(
        ["--env", "sb3_branching/HybridTarget-v0", "--timesteps", "512", "--n-envs", "4", "--out", str(tmp_path)]
        + ["--eval-episodes", "2", "--threads", "1"]
    )
    model = BPPO.load(path)
    assert model.n_envs == 4 and model.n_steps == 256  # 1024 steps per update over 4 envs
    assert model.num_timesteps >= 512
    assert len(list((tmp_path / "bppo" / "HybridTarget-v0_0").glob("*.monitor.csv"))) == 4
    line = capsys.readouterr().out.strip().splitlines()[-1]
    found = re.search(r"return (-?[\d.]+) \+- [\d.]+ vs (-?[\d.]+) for random actions: ([+-][\d.]+) better", line)
    assert found, line
    trained, random_mean, gain = (float(g) for g in found.groups())
    assert gain == pytest.approx(trained - random_mean, abs=0.011)
    assert "success" not in line  # HybridTarget-v0 reports no info["is_success"]
    assert line.endswith("(2 episodes each)")


def test_quickstart_prints_success_rates_where_the_env_reports_them(tmp_path, capsys):
    main(
        ["--env", "sb3_branching/CatchPoint-v0", "--timesteps", "256", "--n-envs", "2", "--out", str(tmp_path)]
        + ["--eval-episodes", "4"]
    )
    line = capsys.readouterr().out.strip().splitlines()[-1]
    found = re.search(r"\(success (\d+)%\) vs -?[\d.]+ \(success (\d+)%\) for random actions", line)
    assert found, line
    # 4 episodes each: a rate is a multiple of 25%
    assert all(int(rate) % 25 == 0 and 0 <= int(rate) <= 100 for rate in found.groups())


@pytest.mark.parametrize("flag", ["--timesteps", "--n-envs", "--threads", "--eval-episodes"])
def test_quickstart_rejects_non_positive_counts(flag, tmp_path, capsys):
    with pytest.raises(SystemExit):
        main([flag, "0", "--out", str(tmp_path)])
    assert f"{flag} must be positive, got 0" in capsys.readouterr().err


def test_the_comparison_with_random_is_reproducible_for_a_seed(tmp_path):
    path = main(
        ["--env", "sb3_branching/CatchPoint-v0", "--timesteps", "256", "--n-envs", "2", "--out", str(tmp_path)]
        + ["--eval-episodes", "2"]
    )
    model = BPPO.load(path)
    lines = [compare_with_random(model, "sb3_branching/CatchPoint-v0", 6, seed) for seed in (0, 0, 1)]
    assert lines[0] == lines[1]  # the trained and the random episodes replay exactly for the same seed
    assert lines[0] != lines[2]
