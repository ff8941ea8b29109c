"""
``python -m sb3_branching {train,enjoy,report,record-video}``: rl-zoo3's training with this package's algorithms,
test episodes, thesis-style tables and plots, and videos. rl-zoo3 is extended only through what it offers
(``rl_zoo3.ALGOS``, its ``ExperimentManager`` behind ``rl_zoo3.train``, ``get_model_path``, ``get_saved_hyperparams``,
``create_test_env``).

* ``train``: registers ``bppo`` and ``bdq`` in ``rl_zoo3.ALGOS`` and hands the command line to
  ``rl_zoo3.train.train()`` (as ``python -m rl_zoo3.train`` does), so every zoo flag works (``--algo``, ``--env``,
  ``-conf``, ``-n``, ``--seed``, ``--eval-freq``, ``--save-freq``, ``-f``, ``--tensorboard-log``, ``-params``,
  ``--progress``, ``-optimize``, ...). Hyperparameters default to the packaged ``sb3_branching/hyperparams/<algo>.yml``
  (:func:`~sb3_branching.zoo.registry.default_hyperparams_file`; ``-conf FILE`` overrides it). Before anything is created,
  the entry, ``-params`` and the ``*-kwargs`` flags are checked (:func:`check_hyperparams`): a bad one is a
  :class:`CLIError` naming it, and no run folder is left behind. Extra flags:

  - ``--variant NAME``: use the entry ``"<env id>:<NAME>"`` (e.g. ``reduced``, ``demo``, ``demo-reduced``)
  - ``--demos DIR``: the demonstration dataset (MineRL format) of the entry's
    :class:`~sb3_branching.callbacks.LearnFromDemonstrations` callback; without ``--variant`` it selects the
    ``demo`` variant.
  - ``--vec-env {dummy,subproc,ray}``, ``--n-envs N``, and for ``ray`` ``--envs-per-actor N``,
    ``--ray-address ADDRESS``, ``--ray-kwargs KEY:VALUE ...`` (and the entry's ``ray_vec_env_kwargs``): the VecEnv
    class the envs are built with (:mod:`sb3_branching.zoo.vec_env`).
  - ``--checkpoint-every N``, ``--resume RUN_DIR``: resumable runs (:mod:`sb3_branching.zoo.resume`).

  Every run also writes its SB3 logger records (``train/*``, ``rollout/*``, ``pretrain/*``, ``bc/*``, ...) to
  ``progress.csv`` in its run folder ``<-f>/<algo>/<env>_<n>/``, beside its Monitor logs and final model.

* ``enjoy``: loads a trained run (``get_model_path``), builds its test env (``create_test_env`` with the saved
  config) and plays ``--episodes N`` episodes (or ``-n`` steps), logging each finished test episode in SB3's
  ``Monitor`` format (with the training config's ``monitor_kwargs`` info keywords, e.g. ``is_success``) to
  ``<run>/tests/<name>/`` for ``report``. ``--test-name NAME`` (default: the env name plus any ``--env-kwargs``),
  ``--render`` (off by default: the ViZDoom and toy envs have no ``human`` mode).
* ``report RUN_DIRS... --out DIR``: :func:`sb3_branching.report.write_report`.
* ``record-video``: loads a run as ``enjoy`` does and writes an mp4 of ``-n`` steps to ``-o DIR`` (default
  ``<run>/videos/``) with SB3's ``VecVideoRecorder``, as rl-zoo3's ``record_video`` (which is a script, not a function
  taking this package's algorithms); ``--frame-strip PATH.png`` also writes ``--frames`` frames of it in one row
  (:mod:`sb3_branching.zoo.video`).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_branching.zoo.registry import (
    CLIError,
    default_hyperparams_file,
    register_algorithms,
    resolve_hyperparams,
)
from sb3_branching.zoo.runs import episode_log_name, find_run, load_for_test, make_test_env, run_parser
from sb3_branching.zoo.train import PROG, train

__all__ = [
    "CLIError",
    "default_hyperparams_file",
    "enjoy",
    "main",
    "play_episodes",
    "record_video",
    "register_algorithms",
    "report",
    "resolve_hyperparams",
    "train",
]


# --- enjoy ----------------------------------------------------------------------------------------------------------
def _enjoy_parser() -> argparse.ArgumentParser:
    parser = run_parser(
        f"{PROG} enjoy",
        "Play a trained run's test episodes; each finished one is logged (Monitor format) to <run>/tests/<name>/ for report.",
    )
    add = parser.add_argument
    add("--episodes", type=int, metavar="N", help="play N episodes (with it, -n is a step cap)")
    add("-n", "--n-timesteps", type=int, help="env steps to play (default: 1000 without --episodes, else no cap)")
    add("--test-name", help="name of the test log folder (default: env name + --env-kwargs)")
    add("--reward-log", default="", metavar="DIR", help="log the test episodes to DIR instead")
    add("--render", action="store_true", help="render (human mode)")
    add("-P", "--progress", action="store_true", help="progress bar")
    return parser


def play_episodes(
    model: Any,
    env: Any,
    writers: Sequence[Any],
    n_episodes: int | None = None,
    max_steps: int | None = None,
    deterministic: bool = True,
    info_keywords: Sequence[str] = (),
    render: bool = False,
    progress: bool = False,
) -> list[dict[str, Any]]:
    """
    Play ``model`` on a VecEnv until ``n_episodes`` episodes have finished (over all envs) or ``max_steps`` vector
    steps are done, and write each finished episode (``r``, ``l``, ``t`` and ``info_keywords`` of its last info) with
    the ``writers[i]`` (SB3 ``ResultsWriter``: Monitor format) of its env ``i``.

    :param model: a trained SB3 model
    :param env: the VecEnv (its envs inside a ``Monitor``, which gives each episode's return and length)
    :param writers: one ``ResultsWriter`` per env
    :param n_episodes: episodes to play (``None``: until ``max_steps``)
    :param max_steps: a cap on the vector steps (``None``: none)
    :param deterministic: deterministic actions
    :param info_keywords: info keys logged with each episode
    :param render: call ``env.render()`` after each step
    :param progress: show a progress bar
    :return: the episodes logged, in the order they finished
    """
    if n_episodes is None and max_steps is None:
        raise ValueError("play_episodes needs n_episodes or max_steps")
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_episodes if n_episodes is not None else max_steps)
    t_start = time.time()
    episodes: list[dict[str, Any]] = []
    returns, lengths = np.zeros(env.num_envs), np.zeros(env.num_envs, dtype=int)
    obs, state, episode_start = env.reset(), None, np.ones(env.num_envs, dtype=bool)
    steps = 0
    while (n_episodes is None or len(episodes) < n_episodes) and (max_steps is None or steps < max_steps):
        actions, state = model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
        obs, rewards, episode_start, infos = env.step(actions)
        steps += 1
        returns += rewards
        lengths += 1
        if render:
            env.render()
        for i in map(int, np.flatnonzero(episode_start)):
            if n_episodes is not None and len(episodes) == n_episodes:
                break
            summary = infos[i].get("episode") or {"r": returns[i], "l": lengths[i]}
            row = {"r": round(float(summary["r"]), 6), "l": int(summary["l"]), "t": round(time.time() - t_start, 6)}
            row.update({key: infos[i].get(key) for key in info_keywords})
            writers[i].write_row(row)
            episodes.append(row)
            returns[i], lengths[i] = 0.0, 0
            if bar is not None and n_episodes is not None:
                bar.update(1)
        if bar is not None and n_episodes is None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return episodes


def enjoy(argv: Sequence[str] | None = None) -> str:
    """
    ``python -m sb3_branching enjoy --algo ALGO --env ID [-f logs] [--episodes N | -n STEPS] ...``: load the run
    (``rl_zoo3.utils.get_model_path``), build its test env from the saved config (``get_saved_hyperparams``,
    ``create_test_env``: wrappers, frame stacking, ``VecNormalize`` statistics), play, and log the test episodes.

    :param argv: the arguments after ``enjoy`` (default: ``sys.argv[2:]``)
    :return: the folder the test episodes were logged to
    :raises CLIError: for a bad flag value, an unknown algorithm or env id, a run folder without the model asked
        for, or a damaged model zip (:class:`~sb3_branching.ModelLoadError`: naming it; no test log is written)
    """
    from stable_baselines3.common.monitor import ResultsWriter

    args = _enjoy_parser().parse_args(list(sys.argv[2:] if argv is None else argv))
    for flag, value in (("--episodes", args.episodes), ("-n", args.n_timesteps)):
        if value is not None and value < 1:
            raise CLIError(f"{flag} must be >= 1, got {value}")
    run = find_run(args)
    info_keywords = run.info_keywords
    log_dir = args.reward_log or os.path.join(
        run.run_dir, "tests", args.test_name or episode_log_name(args.env, run.cli_env_kwargs)
    )
    env = make_test_env(run, args, should_render=args.render)
    header: dict[str, float | str] = {"t_start": time.time(), "env_id": run.gym_id}
    writers: list[Any] = []
    try:
        model = load_for_test(run.algorithm, run.model_path, env, run.hyperparams, args.device, args.seed)
        writers = [ResultsWriter(os.path.join(log_dir, str(i)), header, tuple(info_keywords)) for i in range(args.n_envs)]
        if args.verbose:
            print(f"Loaded {run.model_path}")
        episodes = play_episodes(
            model,
            env,
            writers,
            n_episodes=args.episodes,
            max_steps=args.n_timesteps or (None if args.episodes else 1000),
            deterministic=run.deterministic,
            info_keywords=info_keywords,
            render=args.render,
            progress=args.progress,
        )
    finally:
        for writer in writers:
            writer.close()
        env.close()
    if args.verbose and episodes:
        rewards, lengths = [e["r"] for e in episodes], [e["l"] for e in episodes]
        print(f"{len(episodes)} episodes: reward {np.mean(rewards):.2f} +/- {np.std(rewards):.2f}", end="")
        print(f", length {np.mean(lengths):.1f}")
        if "is_success" in info_keywords:
            print(f"Success rate: {100 * np.mean([bool(e['is_success']) for e in episodes]):.1f}%")
    print(f"Test episodes logged to {log_dir}")
    return log_dir


# --- record-video ---------------------------------------------------------------------------------------------------
def _record_video_parser() -> argparse.ArgumentParser:
    parser = run_parser(
        f"{PROG} record-video",
        "Record an mp4 of a trained run playing N steps (rl-zoo3's record_video: SB3's VecVideoRecorder), optionally "
        "with a PNG strip of frames spread over it.",
    )
    add = parser.add_argument
    add("-n", "--n-timesteps", type=int, default=1000, help="steps to record; the video has N + 1 frames (default 1000)")
    add("-o", "--output-folder", metavar="DIR", help="folder of the mp4 (default: <run>/videos/)")
    add("--frame-strip", metavar="PATH.png", help="also write a PNG of --frames frames of the video in one row")
    add("--frames", type=int, default=6, help="frames in the strip, first and last included (default 6)")
    add("--strip-width", type=int, default=800, metavar="PIXELS", help="the strip's largest width; frames are "
        "downscaled to fit, never upscaled (default 800)")  # fmt: skip
    return parser


def record_video(argv: Sequence[str] | None = None) -> str:
    """
    ``python -m sb3_branching record-video --algo ALGO --env ID [-f logs] [-n STEPS] [-o DIR] [--frame-strip PNG]``:
    load the run as ``enjoy`` does, build its test env with ``render_mode="rgb_array"`` and write
    ``<DIR>/<name_prefix>-step-0-to-step-<STEPS>.mp4`` (:func:`sb3_branching.zoo.video.record_video`; ``DIR`` defaults
    to ``<run>/videos/``, ``name_prefix`` is rl-zoo3's, e.g. ``final-model-bppo-sb3_branching-DoomAttack-v0``).
    ``--frame-strip PATH`` also writes ``--frames`` of its frames, spread evenly from the first to the last, in one
    row at most ``--strip-width`` pixels wide (:func:`sb3_branching.zoo.video.frame_strip`).

    :param argv: the arguments after ``record-video`` (default: ``sys.argv[2:]``)
    :return: the mp4's path
    :raises CLIError: for a bad flag value, an unknown algorithm or env id, a missing run folder or model (naming
        the path), a damaged model zip, MoviePy's ffmpeg missing, or an env that renders no RGB frames (nothing is
        written then)
    """
    from sb3_branching.zoo.video import NoFFmpegError, NoFrameError, ffmpeg_binary, frame_strip, save_png
    from sb3_branching.zoo.video import record_video as record

    args = _record_video_parser().parse_args(list(sys.argv[2:] if argv is None else argv))
    for flag, value in (("-n", args.n_timesteps), ("--frames", args.frames), ("--strip-width", args.strip_width)):
        if value < 1:
            raise CLIError(f"{flag} must be >= 1, got {value}")
    if args.frame_strip is not None and not args.frame_strip.lower().endswith(".png"):
        raise CLIError(f"--frame-strip {args.frame_strip}: expected a file name ending in .png")
    try:
        ffmpeg_binary()  # MoviePy would look for it only once the video is played
    except NoFFmpegError as exc:
        raise CLIError(str(exc)) from None
    run = find_run(args)
    video_folder = args.output_folder or os.path.join(run.run_dir, "videos")
    env = make_test_env(run, args, render_mode="rgb_array")
    try:
        model = load_for_test(run.algorithm, run.model_path, env, run.hyperparams, args.device, args.seed)
    except BaseException:
        env.close()
        raise
    if args.verbose:
        print(f"Loaded {run.model_path}")
    try:
        recording = record(
            model,
            env,
            video_folder,
            args.n_timesteps,
            name_prefix=run.name_prefix,
            deterministic=run.deterministic,
            strip_frames=args.frames if args.frame_strip else 0,
        )
    except NoFrameError as exc:
        raise CLIError(f"--env {args.env}: {exc}") from None
    print(f"Video of {recording.n_frames} frames written to {recording.video_path}")
    if args.frame_strip:
        strip = frame_strip(recording.strip, max_width=args.strip_width)
        save_png(args.frame_strip, strip)
        print(f"Frame strip ({len(recording.strip)} frames, {strip.shape[1]}x{strip.shape[0]}) written to {args.frame_strip}")
    return recording.video_path


# --- report ---------------------------------------------------------------------------------------------------------
def report(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """
    ``python -m sb3_branching report RUN_DIRS... --out DIR``: tables (Markdown, CSV) and PNG plots across runs and
    seeds.

    A ``*.monitor.csv`` that cannot be read is skipped with a warning naming it (``--strict``: exit 2 naming it);
    runs without a finished episode are listed as failed, not counted.

    :param argv: the arguments after ``report``
    :return: what :func:`~sb3_branching.report.write_report` returns
    """
    from sb3_branching.report import MonitorFileError, write_report

    parser = argparse.ArgumentParser(
        prog=f"{PROG} report",
        description="Thesis-style tables (mean ± std across seeds) and plots from rl-zoo3 run folders.",
    )
    parser.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders or folders above them (e.g. logs/)")
    parser.add_argument("--out", default="report", help="output folder (default: report/)")
    parser.add_argument("--window", type=int, default=100, help="episodes of the best moving average (default 100)")
    parser.add_argument("--smooth", type=int, default=100, help="moving average of the training curves, in episodes")
    parser.add_argument("--last", type=int, default=None, help="statistics over the last N training episodes only")
    parser.add_argument(
        "--label",
        action="append",
        default=[],
        metavar="MODEL=NAME",
        help="rename a model (MODEL: its generated name, or a folder: every run under it); repeatable",
    )
    parser.add_argument("--strict", action="store_true", help="fail on an unreadable *.monitor.csv instead of skipping it")
    args = parser.parse_args(list(sys.argv[2:] if argv is None else argv))
    for flag, value in (("--window", args.window), ("--smooth", args.smooth), ("--last", args.last)):
        if value is not None and value < 1:
            parser.error(f"{flag} must be >= 1, got {value}")
    labels = {}
    for item in args.label:
        if "=" not in item:
            parser.error(f"--label expects MODEL=NAME, got {item!r}")
        old, new = item.split("=", 1)
        labels[old] = new
    on_error = "raise" if args.strict else "skip"
    try:
        result = write_report(
            args.runs, args.out, window=args.window, smooth=args.smooth, last=args.last, labels=labels, on_error=on_error
        )
    except (FileNotFoundError, MonitorFileError) as exc:
        parser.error(str(exc))
    for run in result["failed"]:
        print(f"failed run (no finished episode): {run.path}: {run.failure}")
    print(f"{len(result['runs'])} runs; wrote " + ", ".join(result["files"]))
    return result


# --- entry point ----------------------------------------------------------------------------------------------------
COMMANDS = {"train": train, "enjoy": enjoy, "report": report, "record-video": record_video}


def main(argv: Sequence[str] | None = None) -> Any:
    """
    ``python -m sb3_branching {train,enjoy,report,record-video} ...``.

    :param argv: the arguments (default: ``sys.argv[1:]``)
    :return: what the command returns
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(
            f"usage: {PROG} {{train,enjoy,report,record-video}} ...\n\n"
            "  train   rl-zoo3 train (bppo, bdq, ppo, ...; sb3_branching/hyperparams/<algo>.yml), plus --variant, --demos\n"
            "  enjoy   play a trained run's test episodes (--episodes N); logs them to <run>/tests/<name>/\n"
            "  report  tables and plots from run folders: report logs/ --out report/\n"
            "  record-video  an mp4 of a trained run (-n STEPS), and a PNG frame strip with --frame-strip PATH\n\n"
            f"{PROG} COMMAND --help shows a command's flags."
        )
        if not argv:
            raise SystemExit(2)
        return None
    command, rest = argv[0], argv[1:]
    if command not in COMMANDS:
        print(f"{PROG}: error: unknown command {command!r}; choose from {sorted(COMMANDS)}", file=sys.stderr)
        raise SystemExit(2)
    try:
        return COMMANDS[command](rest)
    except CLIError as exc:
        print(f"{PROG} {command}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
