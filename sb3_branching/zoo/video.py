"""
Videos and frame strips of a playing agent, for ``python -m sb3_branching record-video``.

The mp4 is written by SB3's :class:`~stable_baselines3.common.vec_env.VecVideoRecorder` (MoviePy and the ffmpeg
binary of ``imageio-ffmpeg``, the ``zoo`` extra), exactly as ``python -m rl_zoo3.record_video`` writes it: one video
of the first ``n_steps`` steps after ``reset``, ``n_steps + 1`` frames (the reset frame and one per step), at the env's
``metadata["render_fps"]`` (30 without one), named ``<name_prefix>-step-0-to-step-<n_steps>.mp4``. Below the recorder,
:class:`FrameSampler` checks every rendered frame and keeps copies of a few chosen ones for :func:`frame_strip`:
those frames tiled in one row, downscaled to a width, as a PNG (the README's picture of an agent).

MoviePy needs an ffmpeg binary, which it finds only when it writes the video: :func:`ffmpeg_binary` finds it as
MoviePy does, before anything is played or created (:class:`NoFFmpegError` names what is missing).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecVideoRecorder
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn, tile_images

__all__ = [
    "FrameSampler",
    "NoFFmpegError",
    "NoFrameError",
    "Recording",
    "ffmpeg_binary",
    "frame_strip",
    "record_video",
    "save_png",
    "strip_indices",
]


class NoFrameError(ValueError):
    """The env rendered something other than an RGB array (``render_mode`` is not ``"rgb_array"``, or it draws none)."""


class NoFFmpegError(RuntimeError):
    """MoviePy, or the ffmpeg binary it writes videos with, is missing (the message says which, and how to get it)."""


_INSTALL = "pip install imageio-ffmpeg (its wheels bundle ffmpeg), or install ffmpeg (e.g. apt-get install ffmpeg)"


def ffmpeg_binary() -> str:
    """
    The ffmpeg binary MoviePy writes the mp4 with, found as MoviePy 2 finds it: ``FFMPEG_BINARY`` (a path or command;
    its default ``ffmpeg-imageio`` asks imageio-ffmpeg, ``auto-detect`` takes ``ffmpeg`` on ``PATH``); imageio-ffmpeg
    takes ``IMAGEIO_FFMPEG_EXE`` (unchecked), else its bundled binary, ``<sys.prefix>/bin/ffmpeg`` or ``ffmpeg`` on
    ``PATH``.

    :return: the binary (a path or a command on ``PATH``)
    :raises NoFFmpegError: for MoviePy or imageio-ffmpeg not installed, or a binary that is not an executable file
    """
    if importlib.util.find_spec("moviepy") is None:
        raise NoFFmpegError("MoviePy is not installed (pip install 'sb3-branching[zoo]', or pip install moviepy)")
    choice = os.environ.get("FFMPEG_BINARY", "ffmpeg-imageio")
    if choice == "auto-detect":
        exe, source = "ffmpeg", "FFMPEG_BINARY=auto-detect (ffmpeg on PATH)"
    elif choice != "ffmpeg-imageio":
        exe, source = choice, f"FFMPEG_BINARY={choice}"
    elif importlib.util.find_spec("imageio_ffmpeg") is None:
        raise NoFFmpegError(f"no ffmpeg for MoviePy: imageio-ffmpeg is not installed; {_INSTALL}")
    else:
        import imageio_ffmpeg

        given = os.environ.get("IMAGEIO_FFMPEG_EXE")
        try:
            exe = imageio_ffmpeg.get_ffmpeg_exe()
        except RuntimeError:
            raise NoFFmpegError(
                f"no ffmpeg for MoviePy: imageio-ffmpeg has no binary here and there is no ffmpeg on PATH; {_INSTALL}, "
                "or set IMAGEIO_FFMPEG_EXE to an ffmpeg binary"
            ) from None
        source = f"IMAGEIO_FFMPEG_EXE={given}" if given else "imageio-ffmpeg's binary"
    if shutil.which(exe) is None:
        raise NoFFmpegError(
            f"no ffmpeg for MoviePy: {source} is not an executable file; {_INSTALL}, or point IMAGEIO_FFMPEG_EXE at one"
        )
    return exe


class FrameSampler(VecEnvWrapper):
    """
    Pass ``render()`` through, refusing anything but ``(H, W, 3)`` uint8 frames, and keep copies of the frames whose
    index (counting the ``render()`` calls from 0) is in ``keep``. With several envs the frame is SB3's tiling of
    their images (as ``VecEnv.render``).

    :param venv: the VecEnv (built with ``render_mode="rgb_array"``)
    :param keep: indices of the frames to keep
    """

    def __init__(self, venv: VecEnv, keep: Iterable[int] = ()):
        super().__init__(venv)
        self.keep = frozenset(int(i) for i in keep)
        self.n_frames = 0
        self.kept: list[np.ndarray] = []

    def reset(self) -> VecEnvObs:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        return self.venv.step_wait()

    def render(self, mode: str | None = None) -> np.ndarray | None:
        if mode not in (None, "rgb_array"):
            return self.venv.render(mode=mode)
        images = self.venv.get_images()
        bad = [i for i, image in enumerate(images) if not _is_rgb(image)]
        if bad:
            got = images[bad[0]]
            what = type(got).__name__ if not isinstance(got, np.ndarray) else f"an array of shape {got.shape} {got.dtype}"
            raise NoFrameError(
                f"env {bad[0]} rendered {what}, not an (H, W, 3) uint8 RGB frame (render_mode={self.render_mode!r}); "
                "record-video needs an env that draws rgb_array frames"
            )
        frame = images[0] if len(images) == 1 else tile_images(images)  # type: ignore[arg-type]
        if self.n_frames in self.keep:
            self.kept.append(np.array(frame, copy=True))
        self.n_frames += 1
        return frame


def _is_rgb(image: Any) -> bool:
    return isinstance(image, np.ndarray) and image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8


def strip_indices(n_frames: int, count: int) -> list[int]:
    """
    ``count`` frame indices spread evenly over ``0 .. n_frames - 1``, first and last included (fewer when
    ``n_frames < count``: every frame once).

    :param n_frames: frames in the recording
    :param count: frames wanted
    :return: increasing indices
    """
    if n_frames < 1 or count < 1:
        raise ValueError(f"need n_frames >= 1 and count >= 1, got {n_frames} and {count}")
    return sorted({int(i) for i in np.linspace(0, n_frames - 1, num=min(count, n_frames)).round()})


def frame_strip(frames: Sequence[np.ndarray], max_width: int | None = None, gap: int = 2) -> np.ndarray:
    """
    The frames side by side in one row, ``gap`` white pixels apart, each downscaled (Lanczos, aspect kept) to width
    ``(max_width - gap * (k - 1)) // k`` and height ``round(H * that / W)`` when the row would be wider than
    ``max_width``; never upscaled.

    :param frames: ``k`` frames of one shape ``(H, W, 3)`` uint8
    :param max_width: the row's largest width in pixels (``None``: native size)
    :param gap: pixels between two frames
    :return: the row, ``(h, k * w + gap * (k - 1), 3)`` uint8
    """
    from PIL import Image

    if not frames:
        raise ValueError("frame_strip needs at least one frame")
    shapes = {np.shape(frame) for frame in frames}
    if len(shapes) != 1:
        raise ValueError(f"frames of different shapes: {sorted(shapes)}")
    height, width, _ = frames[0].shape
    k = len(frames)
    if max_width is not None and k * width + gap * (k - 1) > max_width:
        new_width = (max_width - gap * (k - 1)) // k
        if new_width < 1:
            raise ValueError(f"max_width {max_width} leaves no room for {k} frames {gap} pixels apart")
        new_height = max(1, round(height * new_width / width))
        size = (new_width, new_height)
        frames = [np.asarray(Image.fromarray(frame).resize(size, Image.Resampling.LANCZOS)) for frame in frames]
        height, width = new_height, new_width
    row = np.full((height, k * width + gap * (k - 1), 3), 255, dtype=np.uint8)
    for i, frame in enumerate(frames):
        row[:, i * (width + gap) : i * (width + gap) + width] = frame
    return row


def save_png(path: str, image: np.ndarray) -> None:
    """
    Write an RGB image as an optimised PNG (its folder is created).

    :param path: the file
    :param image: ``(H, W, 3)`` uint8
    """
    from PIL import Image

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(path, format="PNG", optimize=True)


@dataclass
class Recording:
    """
    What :func:`record_video` wrote and kept.

    :param video_path: the mp4
    :param n_frames: frames rendered (``n_steps + 1``)
    :param strip: the kept frames, in order
    """

    video_path: str
    n_frames: int
    strip: list[np.ndarray] = field(default_factory=list)


def record_video(
    model: Any,
    env: VecEnv,
    video_folder: str,
    n_steps: int,
    name_prefix: str = "rl-video",
    deterministic: bool = True,
    strip_frames: int = 0,
) -> Recording:
    """
    Play ``model`` on ``env`` for ``n_steps`` steps from ``reset`` (episodes that end are reset by the VecEnv and the
    video goes on) and write the mp4 with ``VecVideoRecorder``. ``env`` is closed afterwards.

    :param model: a trained SB3 model (``predict`` with ``state`` and ``episode_start``, so recurrent ones too)
    :param env: the VecEnv, built with ``render_mode="rgb_array"``
    :param video_folder: folder of the mp4 (created)
    :param n_steps: steps to record (the video has ``n_steps + 1`` frames)
    :param name_prefix: start of the file name
    :param deterministic: deterministic actions
    :param strip_frames: frames to keep for a strip, spread evenly over the video (:func:`strip_indices`)
    :return: the video's path, its frame count and the kept frames
    :raises NoFrameError: when the env's ``render_mode`` is not ``"rgb_array"`` or it renders something else than an
        RGB frame (at the first frame: nothing is written; later: the video of the frames so far)
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    if env.render_mode != "rgb_array":  # VecVideoRecorder would assert it
        env.close()
        raise NoFrameError(f"the env's render_mode must be 'rgb_array', not {env.render_mode!r}")
    keep = strip_indices(n_steps + 1, strip_frames) if strip_frames > 0 else []
    sampler = FrameSampler(env, keep)
    recorder = VecVideoRecorder(
        sampler, video_folder, record_video_trigger=lambda step: step == 0, video_length=n_steps, name_prefix=name_prefix
    )
    try:
        obs = recorder.reset()
        state, episode_start = None, np.ones(env.num_envs, dtype=bool)
        for _ in range(n_steps):
            actions, state = model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)
            obs, _, episode_start, _ = recorder.step(actions)
    finally:
        recorder.close()  # saves the frames so far if the loop stopped early
    return Recording(recorder.video_path, sampler.n_frames, sampler.kept)
