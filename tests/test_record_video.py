"""``python -m sb3_branching record-video``: the mp4 of a trained run and the PNG frame strip (sb3_branching.zoo.video)."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import rl_zoo3

import sb3_branching  # noqa: F401
from sb3_branching.zoo import cli
from sb3_branching.zoo.video import frame_strip, save_png, strip_indices

Image = pytest.importorskip("PIL.Image")

PIXELS = "sb3_branching/HybridTargetPixels-v0"  # the toy task with a 64x64 pov: renders it
VECTOR = "sb3_branching/HybridTarget-v0"  # the toy task with vector observations: renders nothing
DOOM = "sb3_branching/DoomAttack-v0"
TINY_BPPO = """
{env}:
  n_timesteps: 32
  policy: {policy}
  env_wrapper: sb3_branching.HybridActionWrapper
  n_envs: 1
  n_steps: 32
  batch_size: 32
  n_epochs: 1
"""


def _decode(path: str) -> tuple[np.ndarray, float]:
    """The video's RGB frames and frame rate (PyAV: the minerl-data extra)."""
    av = pytest.importorskip("av")
    with av.open(path) as container:
        rate = float(container.streams.video[0].average_rate)
        frames = np.stack([frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)])
    return frames, rate


def _train(folder: str, env_id: str, policy: str) -> None:
    conf = os.path.join(folder, f"{env_id.split('/')[-1]}.yml")
    with open(conf, "w") as fh:
        fh.write(TINY_BPPO.format(env=env_id, policy=policy))
    cli.main(["train", "--algo", "bppo", "--env", env_id, "-conf", conf, "-f", os.path.join(folder, "logs"),
              "--seed", "0", "--eval-freq", "-1", "--verbose", "0"])  # fmt: skip


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> str:
    """A folder with a BPPO run on the pixel toy task and one on the vector toy task (32 steps each)."""
    folder = str(tmp_path_factory.mktemp("record_video"))
    _train(folder, PIXELS, "MultiInputPolicy")
    _train(folder, VECTOR, "MlpPolicy")
    return folder


def _zoo_module_attributes() -> dict[str, dict[str, int]]:
    return {
        name: {attr: id(value) for attr, value in vars(module).items()}
        for name, module in sorted(sys.modules.items())
        if name.split(".")[0] == "rl_zoo3"
    }


# --- the command ----------------------------------------------------------------------------------------------------
def test_record_video_writes_an_mp4_of_n_steps_and_a_strip_of_its_frames(runs, tmp_path) -> None:
    """-n 20: 21 frames (reset + one per step) in <run>/videos/, named as rl-zoo3 names them; the strip's first and
    last tiles are the video's first and last frames; rl-zoo3's modules are not patched."""
    before, algos = _zoo_module_attributes(), dict(rl_zoo3.ALGOS)
    strip_path = str(tmp_path / "pictures" / "strip.png")
    video = cli.main(["record-video", "--algo", "bppo", "--env", PIXELS, "-f", os.path.join(runs, "logs"), "-n", "20",
                      "--frame-strip", strip_path, "--frames", "5", "--strip-width", "10000"])  # fmt: skip
    run = os.path.join(runs, "logs", "bppo", "sb3_branching-HybridTargetPixels-v0_1")
    assert video == os.path.join(
        os.path.abspath(run), "videos", "final-model-bppo-sb3_branching-HybridTargetPixels-v0-step-0-to-step-20.mp4"
    )
    frames, rate = _decode(video)
    assert frames.shape == (21, 64, 64, 3) and rate == 30.0  # the toy env declares no render_fps: SB3's 30
    strip = np.asarray(Image.open(strip_path).convert("RGB"))
    assert strip.shape == (64, 5 * 64 + 4 * 2, 3)  # native size (under --strip-width), 2 white pixels apart
    assert (strip[:, 64:66] == 255).all()
    tiles = [strip[:, i * 66 : i * 66 + 64].astype(int) for i in range(5)]
    for tile, index in zip(tiles, strip_indices(21, 5)):  # frames 0, 5, 10, 15, 20
        assert np.abs(tile - frames[index]).mean() < 3  # H.264 is lossy (0.8-1.5 here; most other frames: > 4)
    assert np.abs(tiles[0] - tiles[-1]).mean() > 20  # the toy's pov changes every step
    assert _zoo_module_attributes() == before and rl_zoo3.ALGOS == algos


def test_record_video_output_folder_and_downscaled_strip(runs, tmp_path) -> None:
    """-o DIR takes the mp4; --strip-width 200 with 6 frames of 64x64: each (200 - 5 * 2) // 6 = 31 pixels wide."""
    video = cli.main(["record-video", "--algo", "bppo", "--env", PIXELS, "-f", os.path.join(runs, "logs"), "--exp-id", "1",
                      "-n", "10", "-o", str(tmp_path / "videos"), "--frame-strip", str(tmp_path / "s.png"),
                      "--strip-width", "200", "--stochastic", "--verbose", "0"])  # fmt: skip
    assert os.path.dirname(video) == str(tmp_path / "videos")
    assert _decode(video)[0].shape[0] == 11
    assert Image.open(tmp_path / "s.png").size == (6 * 31 + 5 * 2, 31)
    strip = np.asarray(Image.open(tmp_path / "s.png").convert("RGB"))
    assert (strip[:, 31:33] == 255).all()


@pytest.mark.parametrize(
    "flags, message",
    [
        (["-f", "{runs}/nowhere"], "The {runs}/nowhere/bppo folder was not found"),
        (["--exp-id", "7"], "The {runs}/logs/bppo/sb3_branching-HybridTargetPixels-v0_7 folder was not found"),
        (["--load-best"], "No model found for bppo on sb3_branching-HybridTargetPixels-v0, path: "
                          "{runs}/logs/bppo/sb3_branching-HybridTargetPixels-v0_1/best_model.zip"),
        (["-n", "0"], "-n must be >= 1, got 0"),
        (["--frames", "0", "--frame-strip", "x.png"], "--frames must be >= 1, got 0"),
        (["--frame-strip", "{runs}/strip.jpg"], "--frame-strip {runs}/strip.jpg: expected a file name ending in .png"),
        (["--algo", "nope"], "--algo nope: unknown algorithm"),
    ],
)  # fmt: skip
def test_record_video_errors_name_the_path_or_flag(runs, flags, message, capsys) -> None:
    argv = ["record-video", "--algo", "bppo", "--env", PIXELS, "-f", f"{runs}/logs", "-n", "5"]
    with pytest.raises(SystemExit) as exc:
        cli.main(argv + [flag.format(runs=runs) for flag in flags])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{cli.PROG} record-video: error: ") and message.format(runs=runs) in err


@pytest.mark.parametrize("hidden", ["IMAGEIO_FFMPEG_EXE", "FFMPEG_BINARY"])
def test_record_video_without_an_ffmpeg_binary_names_it_and_writes_nothing(runs, tmp_path, hidden) -> None:
    """MoviePy is installed, its ffmpeg binary is not there (a path to nothing, no ffmpeg on PATH): a real process
    exits 2 with one line naming what is missing and how to install it, and leaves no video folder."""
    env = {**os.environ, hidden: str(tmp_path / "no" / "ffmpeg"), "PATH": str(tmp_path / "empty")}
    out = tmp_path / "videos"
    cmd = [sys.executable, "-m", "sb3_branching", "record-video", "--algo", "bppo", "--env", PIXELS,
           "-f", os.path.join(runs, "logs"), "-n", "5", "-o", str(out)]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 2, result.stderr[-2000:]
    lines = result.stderr.strip().splitlines()
    assert lines == [
        f"{cli.PROG} record-video: error: no ffmpeg for MoviePy: {hidden}={tmp_path / 'no' / 'ffmpeg'} is not an "
        "executable file; pip install imageio-ffmpeg (its wheels bundle ffmpeg), or install ffmpeg (e.g. apt-get "
        "install ffmpeg), or point IMAGEIO_FFMPEG_EXE at one"
    ]
    assert "MoviePy is not installed" not in result.stderr and not out.exists()


def test_record_video_refuses_an_env_without_frames(runs, capsys) -> None:
    """The vector toy task renders None: a one-line error naming the env, and no mp4."""
    with pytest.raises(SystemExit):
        cli.main(["record-video", "--algo", "bppo", "--env", VECTOR, "-f", os.path.join(runs, "logs"), "-n", "5",
                  "-o", os.path.join(runs, "vector_videos")])  # fmt: skip
    err = capsys.readouterr().err
    assert f"--env {VECTOR}: env 0 rendered NoneType, not an (H, W, 3) uint8 RGB frame" in err
    assert not [name for name in os.listdir(os.path.join(runs, "vector_videos")) if name.endswith(".mp4")]


def test_help_lists_record_video(capsys) -> None:
    cli.main(["--help"])
    assert "record-video" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["record-video", "--help"])
    out = capsys.readouterr().out
    for flag in ("--exp-id", "-n N_TIMESTEPS", "-o DIR", "--frame-strip PATH.png", "--frames", "--strip-width",
                 "--load-best", "--load-checkpoint", "--deterministic", "--seed"):  # fmt: skip
        assert flag in out


# --- the pieces -----------------------------------------------------------------------------------------------------
def test_strip_indices_spread_first_to_last() -> None:
    assert strip_indices(21, 5) == [0, 5, 10, 15, 20]
    assert strip_indices(1001, 6) == [0, 200, 400, 600, 800, 1000]
    assert strip_indices(3, 6) == [0, 1, 2]  # fewer frames than asked: each once
    assert strip_indices(7, 1) == [0]
    with pytest.raises(ValueError, match="count >= 1"):
        strip_indices(5, 0)


def test_frame_strip_tiles_and_downscales(tmp_path) -> None:
    frames = [np.full((120, 160, 3), 40 * i, dtype=np.uint8) for i in range(3)]
    native = frame_strip(frames)
    assert native.shape == (120, 3 * 160 + 2 * 2, 3)
    assert (native[:, :160] == 0).all() and (native[:, 162:322] == 40).all() and (native[:, 324:] == 80).all()
    assert (native[:, 160:162] == 255).all() and (native[:, 322:324] == 255).all()
    small = frame_strip(frames, max_width=250, gap=1)  # (250 - 2) // 3 = 82 wide, round(120 * 82 / 160) = 62 high
    assert small.shape == (62, 3 * 82 + 2, 3)
    assert (small[:, 83:165] == 40).all()  # a flat frame stays flat when resampled
    assert frame_strip(frames, max_width=10_000).shape == native.shape  # never upscaled
    save_png(str(tmp_path / "a" / "b.png"), small)
    assert np.array_equal(np.asarray(Image.open(tmp_path / "a" / "b.png")), small)  # PNG is lossless
    with pytest.raises(ValueError, match="different shapes"):
        frame_strip([frames[0], frames[0][:60]])
    with pytest.raises(ValueError, match="no room for 3 frames"):
        frame_strip(frames, max_width=4)


class _CounterEnv(gym.Env):
    """Renders a flat frame of grey level 10 * (steps since construction): frame i of a video is known."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = "rgb_array"):
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(0, 1, (1,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.steps, self.t = 0, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.steps, self.t = self.steps + 1, self.t + 1
        return np.zeros(1, dtype=np.float32), 0.0, self.t == 7, False, {}  # episodes of 7 steps: resets mid-video

    def render(self):
        return np.full((32, 48, 3), 10 * self.steps % 250, dtype=np.uint8)


class _ZeroPolicy:
    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros(len(obs), dtype=np.int64), state


def test_record_video_frames_are_the_reset_frame_and_one_per_step(tmp_path) -> None:
    """Frame i of the video (and of the strip) is the render after step i, across episode ends."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_branching.zoo.video import record_video

    recording = record_video(_ZeroPolicy(), DummyVecEnv([_CounterEnv]), str(tmp_path), 20, "counter", strip_frames=3)
    assert recording.n_frames == 21 and os.path.basename(recording.video_path) == "counter-step-0-to-step-20.mp4"
    assert [int(frame[0, 0, 0]) for frame in recording.strip] == [0, 100, 200]  # frames 0, 10 and 20
    frames, rate = _decode(recording.video_path)
    assert rate == 10.0 and frames.shape == (21, 32, 48, 3)
    assert np.abs(frames.mean(axis=(1, 2, 3)) - 10 * np.arange(21)).max() < 3


def test_record_video_without_rgb_array_mode(tmp_path) -> None:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_branching.zoo.video import NoFrameError, record_video

    with pytest.raises(NoFrameError, match="the env's render_mode must be 'rgb_array', not None"):
        record_video(_ZeroPolicy(), DummyVecEnv([lambda: _CounterEnv(render_mode=None)]), str(tmp_path), 5)
    assert os.listdir(tmp_path) == []


# --- Doom -----------------------------------------------------------------------------------------------------------
def _vizdoom_available() -> bool:
    try:
        import vizdoom  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not _vizdoom_available(), reason="needs vizdoom")
def test_record_video_of_a_doom_agent(tmp_path) -> None:
    """A BPPO on DoomAttack-v0: the video has the game's 160x120 frames at 35 / frame_skip = 8.75 fps."""
    _train(str(tmp_path), DOOM, "MultiInputPolicy")
    video = cli.main(["record-video", "--algo", "bppo", "--env", DOOM, "-f", str(tmp_path / "logs"), "-n", "10",
                      "--frame-strip", str(tmp_path / "doom.png"), "--frames", "3"])  # fmt: skip
    frames, rate = _decode(video)
    assert frames.shape == (11, 120, 160, 3) and rate == 8.75
    assert frames.std() > 10  # a picture of the room, not a blank frame
    assert Image.open(tmp_path / "doom.png").size == (3 * 160 + 2 * 2, 120)
