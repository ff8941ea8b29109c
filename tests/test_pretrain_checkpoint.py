"""Checkpoints of BPPO's behaviour-cloning pretraining: a pretraining killed (SIGKILL, a real process) right after a
checkpoint continues from it to the same policy as an uninterrupted one; checkpoints of other settings, truncated
or unsafe files are refused with the file named; the CLI and the campaign driver pass the file on."""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import textwrap

import pytest
import torch as th
from test_bc import toy_demos
from toy_helpers import make_toy

from sb3_branching import BPPO
from sb3_branching.bppo.pretrain_checkpoint import PretrainCheckpointError

TESTS = os.path.dirname(os.path.abspath(__file__))

# pretrain 60 BC steps (and the critic fit) with checkpoints every 20, then save the policy's parameters; with
# KILL_AFTER=N the process SIGKILLs itself right after its N-th checkpoint is written
_SCRIPT = textwrap.dedent(
    """
    import os, signal, sys
    sys.path.insert(0, {tests!r})
    import torch as th
    from test_bc import toy_demos
    from toy_helpers import make_toy
    from sb3_branching import BPPO
    from sb3_branching.bppo import pretrain_checkpoint

    th.set_num_threads(1)
    kill_after = int(os.environ.get("KILL_AFTER", "0"))
    if kill_after:
        save, written = pretrain_checkpoint.save_pretrain_checkpoint, []

        def save_then_die(*args, **kwargs):
            save(*args, **kwargs)
            written.append(args[1])
            if len(written) == kill_after:
                os.kill(os.getpid(), signal.SIGKILL)

        pretrain_checkpoint.save_pretrain_checkpoint = save_then_die
    model = BPPO("MlpPolicy", make_toy(seed=0), gamma=0.9, learning_rate=1e-3, seed=0, verbose=0)
    checkpoint = sys.argv[2] if len(sys.argv) > 2 else None
    model.pretrain(toy_demos(5), gradient_steps=60, batch_size=16, log_interval=10, checkpoint=checkpoint,
                   checkpoint_every=20)
    th.save(model.policy.state_dict(), sys.argv[1])
    """
)


def _pretrain(tmp_path, out: str, checkpoint: str | None, kill_after: int = 0) -> subprocess.CompletedProcess:
    script = tmp_path / "pretrain.py"
    script.write_text(_SCRIPT.format(tests=TESTS))
    args = [sys.executable, str(script), str(tmp_path / out)] + ([checkpoint] if checkpoint else [])
    env = dict(os.environ, KILL_AFTER=str(kill_after), OMP_NUM_THREADS="1")
    return subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)


def _same(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> bool:
    return a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a)


def test_a_killed_pretraining_continues_from_its_checkpoint_to_the_same_policy(tmp_path):
    checkpoint = str(tmp_path / "pretrain.pt")
    killed = _pretrain(tmp_path, "never.pt", checkpoint, kill_after=2)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert not (tmp_path / "never.pt").exists()
    state = th.load(checkpoint, weights_only=True)
    assert state["steps_done"] == 40 and state["settings"]["gradient_steps"] == 60
    assert not [p for p in os.listdir(tmp_path) if ".tmp-" in p]  # the atomic write left no temporary file

    resumed = _pretrain(tmp_path, "resumed.pt", checkpoint)
    assert resumed.returncode == 0, resumed.stderr
    plain = _pretrain(tmp_path, "plain.pt", None)
    assert plain.returncode == 0, plain.stderr
    resumed_policy, plain_policy = (th.load(tmp_path / f, weights_only=True) for f in ("resumed.pt", "plain.pt"))
    assert _same(resumed_policy, plain_policy)  # weights, both optimizers and both mini-batch streams restored
    assert th.load(checkpoint, weights_only=True)["steps_done"] == 60  # the finished pretraining's checkpoint

    # started again on the finished checkpoint: the pretrained policy, no step run
    again = _pretrain(tmp_path, "again.pt", checkpoint)
    assert again.returncode == 0, again.stderr
    assert _same(th.load(tmp_path / "again.pt", weights_only=True), plain_policy)


def test_without_the_kill_the_checkpointed_pretraining_equals_the_plain_one(tmp_path):
    """The checkpoints themselves change nothing (in process)."""
    policies = []
    for checkpoint in (None, str(tmp_path / "c.pt")):
        model = BPPO("MlpPolicy", make_toy(seed=0), gamma=0.9, learning_rate=1e-3, seed=0, verbose=0)
        model.pretrain(toy_demos(5), gradient_steps=30, batch_size=16, log_interval=10, checkpoint=checkpoint)
        policies.append(model.policy.state_dict())
    assert _same(*policies)


def _model() -> BPPO:
    return BPPO("MlpPolicy", make_toy(seed=0), gamma=0.9, learning_rate=1e-3, seed=0, verbose=0)


def test_a_checkpoint_of_other_settings_is_refused_and_nothing_is_changed(tmp_path):
    checkpoint = str(tmp_path / "c.pt")
    demos = toy_demos(5)
    _model().pretrain(demos, gradient_steps=20, batch_size=16, log_interval=10, checkpoint=checkpoint)
    for kwargs, key in (
        (dict(gradient_steps=30), "gradient_steps=20"),
        (dict(gradient_steps=20, batch_size=8), "batch_size=16"),
        (dict(gradient_steps=20, learning_rate=1e-4), "learning_rate=0.001"),
        (dict(gradient_steps=20, fit_value=False), "fit_value=True"),
    ):
        model = _model()
        before = {k: v.clone() for k, v in model.policy.state_dict().items()}
        args = {"batch_size": 16, **kwargs}
        with pytest.raises(PretrainCheckpointError, match=rf"checkpoint {checkpoint} was taken with {key}"):
            model.pretrain(demos, log_interval=10, checkpoint=checkpoint, **args)
        assert _same(model.policy.state_dict(), before)  # the model is as it was
    with pytest.raises(PretrainCheckpointError, match="transitions="):
        _model().pretrain(toy_demos(6), gradient_steps=20, batch_size=16, checkpoint=checkpoint)
    with pytest.raises(ValueError, match="checkpoint_every must be >= 1, got 0"):
        _model().pretrain(demos, gradient_steps=20, checkpoint=checkpoint, checkpoint_every=0)


class _Payload:
    """An object whose unpickling would run code: weights_only loading must refuse it."""

    def __reduce__(self):
        return (os.system, ("touch pwned",))


def test_truncated_foreign_and_unsafe_files_are_refused_naming_the_file(tmp_path):
    demos = toy_demos(5)
    checkpoint = tmp_path / "c.pt"
    _model().pretrain(demos, gradient_steps=20, batch_size=16, log_interval=10, checkpoint=str(checkpoint))
    data = checkpoint.read_bytes()
    checkpoint.write_bytes(data[: len(data) // 2])
    with pytest.raises(PretrainCheckpointError, match=rf"pretraining checkpoint {checkpoint}: unreadable"):
        _model().pretrain(demos, gradient_steps=20, batch_size=16, checkpoint=str(checkpoint))
    th.save({"version": 99}, checkpoint)
    with pytest.raises(PretrainCheckpointError, match="version 99, expected 1"):
        _model().pretrain(demos, gradient_steps=20, batch_size=16, checkpoint=str(checkpoint))
    with open(checkpoint, "wb") as fh:
        pickle.dump({"version": 1, "payload": _Payload()}, fh)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        with pytest.raises(PretrainCheckpointError, match="unreadable"):
            _model().pretrain(demos, gradient_steps=20, batch_size=16, checkpoint=str(checkpoint))
    finally:
        os.chdir(cwd)
    assert not (tmp_path / "pwned").exists()


def test_the_cli_gives_the_demonstration_callback_the_file(tmp_path):
    from sb3_branching.zoo import CLIError
    from sb3_branching.zoo.registry import default_hyperparams_file, demo_callback_kwargs, resolve_hyperparams
    from sb3_branching.zoo.train import set_pretrain_checkpoint

    conf = str(default_hyperparams_file("bppo"))
    _, entry = resolve_hyperparams(conf, "sb3_branching/DoomNavigateDense-v0", "demo")
    set_pretrain_checkpoint(entry, "the demo entry", str(tmp_path / "p.pt"))
    assert [k["pretrain_checkpoint"] for k in demo_callback_kwargs(entry)] == [str(tmp_path / "p.pt")]
    _, plain = resolve_hyperparams(conf, "sb3_branching/DoomNavigateDense-v0")
    with pytest.raises(CLIError, match="--pretrain-checkpoint given, but the plain entry has no demonstration callback"):
        set_pretrain_checkpoint(plain, "the plain entry", str(tmp_path / "p.pt"))
    with pytest.raises(CLIError, match="a folder, expected a file"):
        set_pretrain_checkpoint(entry, "the demo entry", str(tmp_path))


def test_dqfd_refuses_a_pretraining_checkpoint():
    from sb3_branching import BDQ
    from sb3_branching.callbacks import LearnFromDemonstrations

    with pytest.raises(ValueError, match="pretrain_checkpoint is for actor-critic models"):
        LearnFromDemonstrations(pretrain_checkpoint="p.pt", every_episodes=0).check_algorithm(BDQ)


def test_the_campaign_driver_checkpoints_bppo_demo_pretraining_beside_the_job():
    from script_helpers import load_benchmark

    experiments = load_benchmark("experiments")
    jobs = {job.name: job for job in experiments.jobs(["main"], [0], 1000, [0], ["nav"])}
    demo, bdq_demo, plain = jobs["nav-bppo-demo-seed0"], jobs["nav-bdq-demo-seed0"], jobs["nav-bppo-seed0"]
    path = demo.pretrain_checkpoint("root")
    assert path == os.path.join("root", "runs", "main", "checkpoint-pretrain-nav-bppo-demo-seed0.pt")
    assert not path.startswith(demo.folder("root") + os.sep)  # outside the folder a restart removes
    cmd = demo.command("root")
    assert cmd[cmd.index("--pretrain-checkpoint") + 1] == path
    for job in (bdq_demo, plain):
        assert job.pretrain_checkpoint("root") is None and "--pretrain-checkpoint" not in job.command("root")
    ignored = subprocess.run(
        ["git", "check-ignore", "-q", "benchmarks/results/campaign-250k/" + os.path.relpath(path, "root")],
        cwd=os.path.dirname(TESTS),
    )
    assert ignored.returncode == 0  # model weights: never committed


def test_the_campaign_status_shows_how_far_a_pretraining_got(tmp_path):
    from script_helpers import load_benchmark

    experiments = load_benchmark("experiments")
    (job,) = [j for j in experiments.jobs(["main"], [0], 1000, [0], ["nav"]) if j.name == "nav-bppo-demo-seed0"]
    root = str(tmp_path)
    assert experiments.pretrained_steps(job, root) is None  # no checkpoint yet
    path = job.pretrain_checkpoint(root)
    _model().pretrain(toy_demos(5), gradient_steps=20, batch_size=16, log_interval=10, checkpoint=path)
    assert experiments.pretrained_steps(job, root) == 20
    with open(path, "wb") as fh:
        fh.write(b"not a checkpoint")
    assert experiments.pretrained_steps(job, root) is None


def test_a_checkpoint_of_another_network_is_refused_and_the_policy_is_unchanged(tmp_path):
    checkpoint = str(tmp_path / "c.pt")
    demos = toy_demos(5)
    _model().pretrain(demos, gradient_steps=20, batch_size=16, log_interval=10, checkpoint=checkpoint)
    other = BPPO(
        "MlpPolicy", make_toy(seed=0), gamma=0.9, learning_rate=1e-3, seed=0, verbose=0, policy_kwargs=dict(net_arch=[8])
    )
    before = {k: v.clone() for k, v in other.policy.state_dict().items()}
    with pytest.raises(PretrainCheckpointError, match=rf"pretraining checkpoint {checkpoint}: does not fit this policy"):
        other.pretrain(demos, gradient_steps=20, batch_size=16, log_interval=10, checkpoint=checkpoint)
    assert _same(other.policy.state_dict(), before)
