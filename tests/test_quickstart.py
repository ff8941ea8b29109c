"""``make train``'s job (sb3_branching.quickstart): a batched run that saves a loadable model and says how it compares
with random actions."""

import re

import pytest

from sb3_branching import BPPO
from sb3_branching.quickstart import compare_with_random, main, make_env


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


def test_demonstrations_need_a_scripted_expert(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--env", "sb3_branching/HybridTarget-v0", "--demo-episodes", "2", "--out", str(tmp_path)])
    assert "--demo-episodes: sb3_branching/HybridTarget-v0 has no scripted expert" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--pretrain-steps", "-1", "--out", str(tmp_path)])
    assert "--pretrain-steps must be >= 0, got -1" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing was recorded or trained


def test_the_doom_tasks_have_scripted_experts():
    from sb3_branching.envs import vizdoom
    from sb3_branching.quickstart import scripted_expert

    assert scripted_expert("sb3_branching/HybridTarget-v0") is None
    assert scripted_expert("sb3_branching/DoomAttack-v0") is None  # its expert needs the env's expert_info
    for env_id, kind in (
        ("sb3_branching/DoomNavigateDense-v0", vizdoom.DoomNavigateExpert),
        ("sb3_branching/DoomNavigate-v0", vizdoom.DoomNavigateExpert),
        ("sb3_branching/DoomChop-v0", vizdoom.DoomChopExpert),
    ):
        factory = scripted_expert(env_id)
        assert factory is not None and isinstance(factory(0), kind), env_id


@pytest.mark.slow
def test_quickstart_records_pretrains_and_interleaves_on_doom(tmp_path, capsys):
    """The default job, shrunk: 2 expert episodes recorded in MineRL's format, behaviour cloning, RL with the
    interleaved behaviour cloning at the handover's smaller learning rate; the training Monitor logs only the agent."""
    pytest.importorskip("vizdoom")
    from sb3_branching import load_demonstrations
    from sb3_branching.report.monitor import load_episodes

    path = main(
        ["--demo-episodes", "2", "--pretrain-steps", "50", "--timesteps", "256", "--eval-episodes", "2"]
        + ["--out", str(tmp_path)]
    )
    run_dir = tmp_path / "bppo" / "DoomNavigateDense-v0_0"
    model = BPPO.load(path)
    assert model.learning_rate == pytest.approx(2.5e-5)  # RL after BC: the :demo entries' handover rate
    env = make_env("sb3_branching/DoomNavigateDense-v0")
    demos = load_demonstrations(str(run_dir / "demonstrations"), "DoomNavigateDense-v0", env=env)
    env.close()
    assert int(demos.dones.sum()) == 2  # the two expert episodes, complete
    episodes = load_episodes(str(run_dir), recursive=False)
    assert episodes["l"].sum() <= model.num_timesteps  # only the agent's episodes are in the training Monitor log
    out = capsys.readouterr().out
    assert f"pretraining on {len(demos.rewards)} demonstration steps (50 gradient steps)" in out
    line = out.strip().splitlines()[-1]
    assert "(2 expert episodes, 50 BC steps, 256 RL steps)" in line and "(success" in line, line


def test_the_handover_rate_is_the_demo_entries():
    """make train's RL after BC runs at the rate of the :demo entries of bppo.yml, its BC at their callback's."""
    from sb3_branching.quickstart import BC_LEARNING_RATE, RL_AFTER_BC_LEARNING_RATE
    from sb3_branching.zoo import registry

    conf = str(registry.default_hyperparams_file("bppo"))
    _, entry = registry.resolve_hyperparams(conf, "sb3_branching/DoomNavigateDense-v0", "demo")
    (callback,) = registry.demo_callback_kwargs(entry)
    assert float(entry["learning_rate"]) == RL_AFTER_BC_LEARNING_RATE
    assert float(callback["learning_rate"]) == BC_LEARNING_RATE
    assert (callback["every_episodes"], callback["gradient_steps"]) == (2, 500)  # the thesis' c and m
