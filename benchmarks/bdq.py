"""
BDQ / prioritized replay benchmarks (issue 2/6). Prints figures and ratios measured in the same run.

(a) gradient steps/s of BDQ with prioritized replay vs SB3 ``DQN`` with uniform replay, same network size and batch,
    on a one-branch (``Discrete``) env so both run. Target: ratio >= 0.9. (a') the same with the thesis' pixel
    network (BDQ ``preset="thesis"``), and BDQ with ``precision="bf16"`` beside it (fp32 weights and TD errors).
(b) ``PrioritizedReplayBuffer`` sample + ``update_priorities`` time vs SB3 ``ReplayBuffer.sample`` (uniform) at 1e5
    and 1e6 entries, batch 32 and 256, for small vector observations (overhead-bound) and for 3x64x64 frames
    (1e5 entries). Target: ratio <= 2. The last columns: the same with the sum tree's numpy fallback backend.
(c) resident memory of the lazy frame-stack buffer (4 x 64x64x3 frames) vs the naive buffer (VecFrameStack
    observations stored as obs and next_obs), measured on a small buffer and extrapolated to 1e6 transitions.
(e) env steps/s of ``learn()`` end to end on DoomNavigateDense-v0 (issue 33; not in the default run): BDQ as the
    ``sb3_branching/hyperparams/bdq.yml`` entry (4 stacked frames in VecFrameStack, the lazy frame storage of
    ``PrioritizedReplayBuffer(frame_stack=4)``, PER, the thesis network, one gradient step per 8 env steps, batch 32,
    buffer 50,000, ``learning_starts`` 1000, target copy every 1000 steps) against SB3's ``DQN`` on the same env,
    the same VecFrameStack, the same values of every one of those keywords, and stock uniform replay (its
    ``DictReplayBuffer`` keeps both stacked observations of each transition). Target: BDQ (PER) >= 0.9x DQN.

    * The relaxed task: DQN needs a ``Discrete`` action space; :class:`OneBranchActions` gives it 13 joint actions
      of the same ``MultiDiscrete`` env: do nothing (buttons released, turn and look 0 degrees), or press one of the
      8 buttons, or turn or look by -10 / +10 degrees. Same observations, same Doom, same frame stack.
    * The same network size: DQN gets BDQ's trunk (``BranchingCombinedExtractor``: ThesisCNN on the 12 stacked
      channels + 64 units for the stacked vector, 3200 features) and one hidden layer of ``128 x 11`` units: BDQ's
      V stream and 10 advantage streams have 128 units each (11 x 3200 x 128 weights in both). What cannot be the
      same: BDQ's per-branch output layers (11 small heads: 23 outputs and the dueling aggregation) against DQN's
      one 1408 -> 13 layer; BDQ's double-Q target (a third forward pass, over the next observations, per gradient
      step; the ``no double Q`` row takes it away) and its MSE loss against DQN's Huber loss. BDQ's Adam is fused
      by default, SB3's is torch's default (the single-tensor loop on the CPU): the ``fused Adam`` DQN row shows
      what that is worth.
    * Exploration: epsilon is held at the entry's final value (0.05; the demo entry's 0.01 for BDQ_DEMO, ``--epsilon``
      changes it), the steady state of most of a training run. DQN skips its forward pass on the steps it
      explores (probability epsilon); BDQ explores per branch, so it needs the greedy action of the branches that do
      not explore and skips the forward pass only when all 10 branches explore (epsilon ** 10).
    * Each model learns ``learning_starts`` + 200 steps untimed (BDQ_DEMO: 100 pretraining steps on the recorded
      navigation demonstrations of ``benchmarks/results/campaign-250k/demos/nav`` first, as the demo entry, with its
      DQfD loss weights), then ``learn(--steps, reset_num_timesteps=False)`` is timed ``--repeats`` times,
      interleaved. Each line: the median env steps/s and every repeat's, the ratio against DQN, and the time per
      env step in each phase of ``learn()`` (:class:`LearnSplit`).

Timings of (a)-(c) take the best of several interleaved repeats (the machine may be shared). Run::

    OMP_NUM_THREADS=1 python benchmarks/bdq.py            # (a), (b), (c) (about 5 minutes)
    OMP_NUM_THREADS=1 python benchmarks/bdq.py --quick    # smaller repeats
    OMP_NUM_THREADS=1 python benchmarks/bdq.py --only b   # one part: a, b, c or e
    OMP_NUM_THREADS=1 python benchmarks/bdq.py --only e                    # 5 models x 5 x 400 steps: ~8 minutes
    OMP_NUM_THREADS=1 python benchmarks/bdq.py --only e --models dqn bdq --steps 800 --epsilon 1.0
    OMP_NUM_THREADS=1 python benchmarks/bdq.py --only e --profile bdq      # cProfile of one learn() call
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import sys
import time
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
import torch as th
import yaml
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecFrameStack

import sb3_branching
from sb3_branching import DiscretizeActions, HybridActionWrapper, load_demonstrations
from sb3_branching.bdq import BDQ
from sb3_branching.common.buffers import PrioritizedReplayBuffer, SumTree
from sb3_branching.common.torch_layers import BranchingCombinedExtractor, MlpTrunk, ThesisCNN

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from throughput import _PhaseTimer  # the phase timer of learn(): env, collect_rollouts, train


def best_of(fn: Callable[[], None], n: int, repeats: int) -> float:
    """Best mean seconds per call over ``repeats`` runs of ``n`` calls."""
    fn()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def interleaved(fns: dict[str, Callable[[], None]], n: int, repeats: int) -> dict[str, float]:
    """Best seconds per call of each function, alternating between them so that load changes hit all alike."""
    best = {name: np.inf for name in fns}
    for fn in fns.values():
        fn()
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            best[name] = min(best[name], (time.perf_counter() - t0) / n)
    return best


# --- (a) gradient steps per second ------------------------------------------------------------------------------------
def bench_gradient_steps(quick: bool) -> None:
    print("\n(a) gradient steps/s, CartPole-v1 (Discrete(2): one branch), batch 32, same layer widths")
    print("    DQN: 4 -> w -> w -> 2; BDQ: trunk 4 -> w, then V and A streams w -> w/2 -> out side by side (w units)")
    steps, repeats = (200, 3) if quick else (500, 5)
    env = gym.make("CartPole-v1")
    common = dict(learning_starts=10**9, buffer_size=100_000, batch_size=32, seed=0, device="cpu")
    for width in (64, 256, 512):
        bdq_kwargs = dict(
            features_extractor_class=MlpTrunk, features_extractor_kwargs=dict(net_arch=[width]), net_arch=[width // 2]
        )
        models = {
            "DQN (uniform)": DQN("MlpPolicy", env, policy_kwargs=dict(net_arch=[width, width]), **common),
            # SB3's DQN with the fused Adam that BDQ uses by default: the optimizer's share of the gap
            "DQN (uniform, fused Adam)": DQN(
                "MlpPolicy", env, policy_kwargs=dict(net_arch=[width, width], optimizer_kwargs=dict(fused=True)), **common
            ),
            "BDQ (PER)": BDQ("MlpPolicy", env, policy_kwargs=bdq_kwargs, **common),
            "BDQ (uniform)": BDQ("MlpPolicy", env, policy_kwargs=bdq_kwargs, prioritized_replay=False, **common),
            "BDQ (PER, no double Q)": BDQ("MlpPolicy", env, policy_kwargs=bdq_kwargs, double_q=False, **common),
        }
        for model in models.values():
            model.learn(5000)  # fills the buffers with random-action transitions, no training (learning_starts)
        n_params = {name: sum(p.numel() for p in m.policy.parameters()) // 2 for name, m in models.items()}
        times = interleaved(
            {name: (lambda m=m: m.train(gradient_steps=steps, batch_size=32)) for name, m in models.items()}, 1, repeats
        )
        ref = steps / times["DQN (uniform)"]
        print(f"  width {width}")
        for name, t in times.items():
            rate = steps / t
            print(
                f"    {name:26s} {rate:8.0f} steps/s   ratio vs DQN {rate / ref:5.2f}   (online parameters: {n_params[name]})"
            )


class _PixelEnv(gym.Env):
    """64x64x3 observations and a Discrete(4) action: the thesis trunk on a one-branch task DQN can run too."""

    observation_space = spaces.Box(0, 255, (64, 64, 3), dtype=np.uint8)
    action_space = spaces.Discrete(4)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), float(action == 0), False, self.np_random.random() < 0.02, {}


def bench_gradient_steps_pixels(quick: bool) -> None:
    print("\n(a') gradient steps/s, 64x64x3 pixels (thesis CNN trunk, 3136 features), Discrete(4), batch 32")
    print("    DQN: ThesisCNN -> 256 -> 4; BDQ preset='thesis': ThesisCNN, then V and A streams 3136 -> 128 -> out side by")
    print("    side (256 units); bf16: the same under torch.autocast (bfloat16), float32 weights, Q-values, TD errors")
    steps, repeats = (30, 3) if quick else (60, 5)
    env = _PixelEnv()
    common = dict(learning_starts=10**9, buffer_size=5000, batch_size=32, seed=0, device="cpu")
    thesis = dict(preset="thesis")  # ThesisCNN trunk, streams 3136 -> 128 -> out
    models = {
        "DQN (uniform)": DQN(
            "CnnPolicy", env, policy_kwargs=dict(features_extractor_class=ThesisCNN, net_arch=[256]), **common
        ),
        "DQN (uniform, fused Adam)": DQN(
            "CnnPolicy",
            env,
            policy_kwargs=dict(features_extractor_class=ThesisCNN, net_arch=[256], optimizer_kwargs=dict(fused=True)),
            **common,
        ),
        "BDQ (PER)": BDQ("CnnPolicy", env, policy_kwargs=thesis, **common),
        "BDQ (uniform)": BDQ("CnnPolicy", env, policy_kwargs=thesis, prioritized_replay=False, **common),
        # SB3's DQN has no double-Q: this one does the same number of network passes per step
        "BDQ (PER, no double Q)": BDQ("CnnPolicy", env, policy_kwargs=thesis, double_q=False, **common),
        # mixed precision: trunk and hidden stream layers in bfloat16 (AMX on this CPU), Q-values and TD errors float32
        "BDQ (PER, bf16)": BDQ("CnnPolicy", env, policy_kwargs=dict(thesis, precision="bf16"), **common),
    }
    for model in models.values():
        model.learn(2000)
    times = interleaved(
        {name: (lambda m=m: m.train(gradient_steps=steps, batch_size=32)) for name, m in models.items()}, 1, repeats
    )
    ref = steps / times["DQN (uniform)"]
    for name, t in times.items():
        n_params = sum(p.numel() for p in models[name].policy.parameters()) // 2
        print(
            f"    {name:26s} {steps / t:8.1f} steps/s   ratio vs DQN {steps / t / ref:5.2f}   (online parameters: {n_params})"
        )


# --- (b) prioritized sample + update vs uniform sample ---------------------------------------------------------------
def _fill(buffer: ReplayBuffer, rng: np.random.Generator) -> None:
    """Fill a buffer's SB3 arrays with random data directly (adding 1e6 transitions one by one would take minutes)."""
    n = buffer.buffer_size
    buffer.observations[:] = rng.integers(0, 255, buffer.observations.shape).astype(buffer.observations.dtype)
    buffer.next_observations[:] = buffer.observations
    if isinstance(buffer, PrioritizedReplayBuffer):  # the same arrays; plus what it counts and the priorities
        buffer._n_adds = n
        buffer.tree.update(np.arange(n), rng.random(n) ** buffer.alpha)  # type: ignore[union-attr]
    buffer.actions[:] = rng.integers(0, 2, buffer.actions.shape)
    buffer.rewards[:] = rng.random(buffer.rewards.shape)
    buffer.full = True
    buffer.pos = 0


def _sampling_case(label: str, obs_space: spaces.Box, size: int, n_calls: int, repeats: int) -> None:
    rng = np.random.default_rng(0)
    action_space = spaces.Discrete(2)
    uniform = ReplayBuffer(size, obs_space, action_space, device="cpu")
    per = PrioritizedReplayBuffer(size, obs_space, action_space, device="cpu")
    per_numpy = PrioritizedReplayBuffer(size, obs_space, action_space, device="cpu", tree_backend="numpy")
    _fill(uniform, rng)
    _fill(per, rng)
    _fill(per_numpy, np.random.default_rng(0))
    for batch in (32, 256):
        calls = max(n_calls // (8 if obs_space.shape != (4,) else 1) // (batch // 32), 10)
        td = rng.random(batch)
        last = {"data": per.sample(batch)}

        def per_step(batch: int = batch, td: np.ndarray = td) -> None:
            data = per.sample(batch)
            per.update_priorities(data.indices, td)

        def per_numpy_step(batch: int = batch, td: np.ndarray = td) -> None:
            data = per_numpy.sample(batch)
            per_numpy.update_priorities(data.indices, td)

        def per_sample(batch: int = batch, last: dict = last) -> None:
            last["data"] = per.sample(batch)

        def per_update(td: np.ndarray = td, last: dict = last) -> None:
            per.update_priorities(last["data"].indices, td)

        def uniform_sample(batch: int = batch) -> None:
            uniform.sample(batch)

        t = interleaved({"uniform": uniform_sample, "per": per_step, "numpy": per_numpy_step}, calls, repeats)
        t_sample = best_of(per_sample, calls, repeats)
        t_update = best_of(per_update, calls, repeats)
        print(
            f"  {label:22s} {size:9.0e} {batch:5d} {t['uniform'] * 1e6:9.1f} {t['per'] * 1e6:9.1f} "
            f"{t['per'] / t['uniform']:6.2f}   ({t_sample * 1e6:.1f} / {t_update * 1e6:.1f})   "
            f"{t['numpy'] * 1e6:9.1f} {t['numpy'] / t['uniform']:6.2f}"
        )


def bench_sampling(quick: bool) -> None:
    print("\n(b) PER sample + update_priorities vs SB3 uniform ReplayBuffer.sample (microseconds per batch)")
    n_calls, repeats = (100, 3) if quick else (300, 7)
    cases = [
        ("vector (4,) float32", spaces.Box(-1, 1, (4,), np.float32), 100_000),
        ("vector (4,) float32", spaces.Box(-1, 1, (4,), np.float32), 1_000_000),
        ("frame 3x64x64 uint8", spaces.Box(0, 255, (3, 64, 64), np.uint8), 100_000),
    ]
    header = f"{'observation':22s} {'entries':>9s} {'batch':>5s} {'uniform':>9s} {'PER':>9s} {'ratio':>6s}"
    print(f"  {header}   (PER sample / update)   numpy tree, ratio")
    for label, obs_space, size in cases:
        _sampling_case(label, obs_space, size, n_calls, repeats)
        gc.collect()


# --- (c) memory of lazy frames ---------------------------------------------------------------------------------------
def _rss() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * 4096


def _stacked_stream(n: int, k: int, frame_shape: tuple[int, ...], episode: int, rng: np.random.Generator):
    """VecFrameStack-style (channel-first) stacked observations of one env: yields (obs, next_obs, done)."""
    c = frame_shape[0]
    stack = np.zeros((k * c, *frame_shape[1:]), dtype=np.uint8)
    stack[-c:] = rng.integers(1, 255, frame_shape, dtype=np.uint8)
    t = 0
    for _ in range(n):
        frame = rng.integers(1, 255, frame_shape, dtype=np.uint8)
        nxt = np.concatenate([stack[c:], frame])
        t += 1
        done = t % episode == 0
        yield stack, nxt, done
        if done:
            stack = np.zeros_like(stack)
            stack[-c:] = rng.integers(1, 255, frame_shape, dtype=np.uint8)
        else:
            stack = nxt


def bench_memory(quick: bool) -> None:
    k, frame_shape, n = 4, (3, 64, 64), (2_000 if quick else 5_000)
    target = 1_000_000
    print(f"\n(c) memory of {k} x 64x64x3 stacked frames: measured on {n} transitions, extrapolated to {target:.0e}")
    obs_space = spaces.Box(0, 255, (k * frame_shape[0], *frame_shape[1:]), np.uint8)
    action_space = spaces.MultiDiscrete([3, 36])
    rng = np.random.default_rng(0)
    stream = list(_stacked_stream(n, k, frame_shape, episode=200, rng=rng))
    action = np.zeros((1, 2), dtype=np.int64)
    SumTree(2).update(np.array([0]), np.array([1.0]))  # numba and its compiled kernels load outside the measurement
    results = {}
    for name in ("naive (SB3 ReplayBuffer)", "lazy frames (PrioritizedReplayBuffer, frame_stack=4)"):
        gc.collect()
        before = _rss()
        if name.startswith("naive"):
            buffer: ReplayBuffer = ReplayBuffer(n, obs_space, action_space, device="cpu")
        else:
            buffer = PrioritizedReplayBuffer(n, obs_space, action_space, device="cpu", frame_stack=k)
        for obs, nxt, done in stream:
            buffer.add(obs[None], nxt[None], action, np.zeros(1), np.array([done]), [{}])
        used = _rss() - before
        results[name] = used
        per_transition = used / n
        print(
            f"  {name:54s} {used / 1e6:8.1f} MB resident -> {per_transition:8.0f} B/transition "
            f"-> {per_transition * target / 1e9:6.1f} GB for {target:.0e}"
        )
        del buffer
        gc.collect()
    naive, lazy = results.values()
    # Allocation of a 1e6-row lazy buffer, from the sizes of two small ones (np.zeros pages are only resident once
    # written, so the full-size buffer is not built here): the frame ring, and the bytes per row of everything else.
    sizes = (10_000, 20_000)
    small, large = (PrioritizedReplayBuffer(n, obs_space, action_space, device="cpu", frame_stack=k) for n in sizes)
    assert small.frame_storage is not None and large.frame_storage is not None
    ring = small.frame_storage.frames[None]
    frame_bytes = ring[0].nbytes
    rest = [buffer.nbytes() - buffer.frame_storage.frames[None].nbytes for buffer in (small, large)]  # type: ignore[union-attr]
    per_row = (rest[1] - rest[0]) / (sizes[1] - sizes[0])
    frames_1e6 = target + target // 20 + 2 * k
    total = frames_1e6 * frame_bytes + per_row * target + (rest[0] - per_row * sizes[0])
    print(
        f"  ratio naive / lazy (resident): {naive / lazy:.1f}x; a 1e6-row lazy buffer allocates {total / 1e9:.2f} GB "
        f"({frames_1e6:.3g} frames x {frame_bytes} B + {per_row:.0f} B/row of index, actions, rewards, flags, sum tree)"
    )


# --- (e) learn() end to end on DoomNavigateDense-v0 ------------------------------------------------------------------
DOOM_ID = "sb3_branching/DoomNavigateDense-v0"
DOOM_BINS = [-10.0, 0.0, 10.0]  # the entry's DiscretizeActions bins (turn and look)
HYPERPARAMS = os.path.join(os.path.dirname(os.path.abspath(sb3_branching.__file__)), "hyperparams", "bdq.yml")
DEMO_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "campaign-250k", "demos", "nav")
#: the entry's constructor keywords that SB3's DQN has too (gradient_steps: 1, both defaults)
SHARED_KEYS = (
    "buffer_size",
    "learning_starts",
    "batch_size",
    "learning_rate",
    "gamma",
    "train_freq",
    "target_update_interval",
    "exploration_fraction",
)
DQFD_KEYS = ("n_step_horizon", "lambda_n", "lambda_margin", "l2_coef", "margin", "demo_priority_eps", "agent_priority_eps")
#: untimed: env steps learned past ``learning_starts`` before the timed calls, pretraining steps of BDQ_DEMO
WARM_UP_STEPS, PRETRAIN_STEPS = 200, 100
PHASES = ("env", "inference", "add", "sample", "priorities", "gradient", "target", "rest")


def doom_entry(variant: str | None = None) -> dict[str, Any]:
    """The ``sb3_branching/hyperparams/bdq.yml`` entry of DoomNavigateDense-v0 (``variant``: e.g. ``"demo"``)."""
    with open(HYPERPARAMS) as fh:
        table = yaml.safe_load(fh)
    return dict(table[DOOM_ID if variant is None else f"{DOOM_ID}:{variant}"])


class OneBranchActions(gym.ActionWrapper):
    """
    A ``Discrete`` relaxation of a ``MultiDiscrete`` action space, for SB3's ``DQN``: action 0 keeps every branch at
    its default choice, each other action moves exactly one branch to one of its other choices, so there are
    ``1 + sum_d (n_d - 1)`` actions (13 for Doom's 8 buttons and the 3-point turn and look).

    :param env: env with a ``MultiDiscrete`` action space
    :param defaults: the default choice of every branch
    """

    def __init__(self, env: gym.Env, defaults: Sequence[int]):
        super().__init__(env)
        assert isinstance(env.action_space, spaces.MultiDiscrete)
        base = np.asarray(defaults, dtype=np.int64)
        table = [base]
        for d, n in enumerate(env.action_space.nvec):
            for choice in range(int(n)):
                if choice != base[d]:
                    table.append(base.copy())
                    table[-1][d] = choice
        self.table = np.stack(table)
        self.action_space = spaces.Discrete(len(self.table))

    def action(self, action: Any) -> np.ndarray:
        return self.table[int(action)]


def doom_env(relaxed: bool = False) -> gym.Env:
    """
    The entry's env (Monitor, HybridActionWrapper, DiscretizeActions: 8 buttons and 3-point turn and look); relaxed:
    behind :class:`OneBranchActions` (buttons released, turn and look at 0 degrees by default).
    """
    env = DiscretizeActions(HybridActionWrapper(Monitor(gym.make(DOOM_ID), info_keywords=("is_success",))), bins=DOOM_BINS)
    if not relaxed:
        return env
    defaults = [0] * env.n_discrete + [int(np.argmin(np.abs(values))) for values in env.bin_values]
    return OneBranchActions(env, defaults)


def doom_venv(relaxed: bool, n_stack: int, seed: int = 0) -> VecEnv:
    """One env in a DummyVecEnv behind VecFrameStack, as rl-zoo3 builds the entry (``frame_stack``)."""
    venv = DummyVecEnv([lambda: doom_env(relaxed)])
    venv.seed(seed)
    return VecFrameStack(venv, n_stack)


#: the models of (e) by ``--models`` name (the first is the reference)
END_TO_END_MODELS = {
    "dqn": "SB3 DQN (uniform, Discrete relaxation)",
    "dqn-fused": "SB3 DQN (the same, fused Adam as BDQ)",
    "bdq": "BDQ (PER)",
    "bdq-no-double-q": "BDQ (PER, no double Q)",
    "bdq-demo": "BDQ_DEMO (DQfD, PER)",
}


def end_to_end_models(names: Sequence[str], epsilon: float | None) -> dict[str, BaseAlgorithm]:
    """
    The models of (e) (:data:`END_TO_END_MODELS`): SB3 DQN on the relaxation (stock, and with fused Adam), BDQ (PER)
    as the entry, BDQ without double Q, BDQ_DEMO (the demo entry, pretrained for a few steps).

    :param names: keys of :data:`END_TO_END_MODELS`
    :param epsilon: exploration rate held during learning; ``None``: each entry's final one
    """
    entry = doom_entry()
    assert entry["policy_kwargs"] == "dict(preset='thesis')", entry["policy_kwargs"]
    assert entry["replay_buffer_kwargs"] == f"dict(frame_stack={entry['frame_stack']})", entry["replay_buffer_kwargs"]
    n_stack = int(entry["frame_stack"])
    eps = entry["exploration_final_eps"] if epsilon is None else epsilon
    shared = {key: entry[key] for key in SHARED_KEYS}
    shared.update(exploration_initial_eps=eps, exploration_final_eps=eps, seed=0, device="cpu")
    bdq = dict(policy_kwargs=dict(preset="thesis"), replay_buffer_kwargs=dict(frame_stack=n_stack))
    probe = doom_env()
    n_streams = 1 + len(probe.action_space.nvec)  # V and one advantage stream per branch, 128 units each
    dqn_net = dict(
        features_extractor_class=BranchingCombinedExtractor,
        features_extractor_kwargs=dict(normalized_image=False),
        net_arch=[128 * n_streams],
    )
    models: dict[str, BaseAlgorithm] = {}
    for name in [n for n in END_TO_END_MODELS if n in names]:  # the reference (DQN) first
        if name.startswith("dqn"):
            net = dict(dqn_net, optimizer_kwargs=dict(fused=True)) if name == "dqn-fused" else dqn_net
            model: BaseAlgorithm = DQN("MultiInputPolicy", doom_venv(True, n_stack), policy_kwargs=net, **shared)
        elif name == "bdq-demo":
            demo_entry = doom_entry("demo")
            demo_eps = demo_entry["exploration_final_eps"] if epsilon is None else epsilon
            dqfd = {key: demo_entry[key] for key in DQFD_KEYS}
            demos = load_demonstrations(DEMO_DIR, DOOM_ID, env=probe)
            demo_shared = dict(shared, exploration_initial_eps=demo_eps, exploration_final_eps=demo_eps)
            model = BDQ("MultiInputPolicy", doom_venv(False, n_stack), demonstrations=demos, **dqfd, **bdq, **demo_shared)
            model.pretrain(gradient_steps=PRETRAIN_STEPS, log_interval=10**9)
            print(f"BDQ_DEMO: {len(demos)} demonstration transitions ({DEMO_DIR}), {PRETRAIN_STEPS} pretraining steps")
        else:
            double_q = name != "bdq-no-double-q"
            model = BDQ("MultiInputPolicy", doom_venv(False, n_stack), double_q=double_q, **bdq, **shared)
        models[END_TO_END_MODELS[name]] = model
    probe.close()
    return models


class LearnSplit(_PhaseTimer):
    """
    throughput.py's phase timer (env, ``collect_rollouts``, ``train``) plus action selection (``_sample_action``),
    replay add / sample / priority update and ``_on_step`` (target-network update and epsilon schedule), patched on
    the instances.
    """

    def __init__(self, model: BaseAlgorithm):
        super().__init__(model)
        buffer = model.replay_buffer  # type: ignore[attr-defined]
        methods = {"inference": (model, "_sample_action"), "target": (model, "_on_step")}
        methods.update(add=(buffer, "add"), sample=(buffer, "sample"))
        if hasattr(buffer, "update_priorities"):
            methods["priorities"] = (buffer, "update_priorities")
        for phase, (owner, name) in methods.items():
            self.times[phase] = 0.0
            setattr(owner, name, self._timed(phase, getattr(owner, name)))

    def reset(self) -> None:
        for phase in self.times:
            self.times[phase] = 0.0

    def split(self, wall: float) -> dict[str, float]:
        """Seconds of each of :data:`PHASES` (they add up to ``wall``)."""
        t = {phase: self.times.get(phase, 0.0) for phase in ("env", "inference", "add", "sample", "priorities", "target")}
        t["gradient"] = self.times["train"] - t["sample"] - t["priorities"]
        t["rest"] = wall - sum(t.values())
        return t


def _end_to_end_table(title: str, results: dict[str, dict[str, Any]], reference: str) -> None:
    ref = results[reference]
    print(f"\n## {title}")
    head = f"{'model':52s} {'params':>9s} {'steps/s':>7s} {'runs':>26s} {'ratio':>5s} {'paired':>6s} |"
    print(head + "".join(f"{p[:6]:>7s}" for p in PHASES) + f"{'total':>7s}   (us per env step)")
    for name, r in results.items():
        rate = statistics.median(r["rates"])
        paired = statistics.median(a / b for a, b in zip(r["rates"], ref["rates"]))
        runs = ", ".join(f"{v:.0f}" for v in r["rates"])
        split = {p: statistics.median(s[p] for s in r["splits"]) * 1e6 for p in PHASES}
        cells = "".join(f"{split[p]:7.0f}" for p in PHASES)
        ratio = rate / statistics.median(ref["rates"])
        print(f"{name:52s} {r['params']:9,d} {rate:7.1f} {runs:>26s} {ratio:5.2f} {paired:6.2f} |{cells}{1e6 / rate:7.0f}")
    print(
        f"ratio: median steps/s against '{reference}'; paired: median over repeats of the ratio in the same repeat.\n"
        "env: VecEnv.step (Doom, Monitor, frame stack); inference: _sample_action (batch-1 forward, epsilon-greedy);\n"
        "add / sample / priorities: replay buffer; gradient: train() minus sample and priorities (forward passes,\n"
        "loss, backward, clipping, Adam, logging); target: _on_step (target-network copy every target_update_interval\n"
        "steps, epsilon schedule); rest: the remainder of learn() (collect_rollouts' bookkeeping, callbacks, logger)"
    )


def bench_end_to_end(steps: int, repeats: int, epsilon: float | None, names: Sequence[str], profile: str | None) -> None:
    th.set_num_threads(1)
    models = end_to_end_models(names, epsilon)
    for model in models.values():  # fills the buffer (learning_starts random steps), then a few updates, untimed
        model.learn(model.learning_starts + WARM_UP_STEPS)  # type: ignore[attr-defined]
    if profile is not None:
        import cProfile
        import pstats

        name = END_TO_END_MODELS[profile]
        profiler = cProfile.Profile()
        profiler.runcall(models[name].learn, steps, reset_num_timesteps=False)
        print(f"\ncProfile of {name}: learn({steps}) after the warm-up")
        pstats.Stats(profiler).sort_stats("tottime").print_stats(40)
        return
    timers = {name: LearnSplit(model) for name, model in models.items()}
    results = {name: {"rates": [], "splits": [], "params": 0} for name in models}
    for _ in range(repeats):
        for name, model in models.items():
            timer = timers[name]
            timer.reset()
            before = model.num_timesteps
            start = time.perf_counter()
            model.learn(steps, reset_num_timesteps=False)
            wall = time.perf_counter() - start
            done = model.num_timesteps - before
            results[name]["rates"].append(done / wall)
            results[name]["splits"].append({p: t / done for p, t in timer.split(wall).items()})
            results[name]["params"] = sum(p.numel() for p in model.policy.q_net.parameters())  # type: ignore[union-attr]
    eps = "the entries' final epsilon" if epsilon is None else f"epsilon {epsilon}"
    title = (
        f"(e) learn() end to end, DoomNavigateDense-v0 (bdq.yml entry), {steps} env steps x {repeats} repeats, "
        f"interleaved, 1 thread, {eps}"
    )
    _end_to_end_table(title, results, next(iter(models)))
    for model in models.values():
        env = model.get_env()
        if env is not None:
            env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--only", choices=["a", "b", "c", "e"], help="run one part (e: not in the default run)")
    parser.add_argument("--steps", type=int, default=400, help="(e) env steps per timed learn() call")
    parser.add_argument("--repeats", type=int, default=5, help="(e) interleaved repeats per model")
    parser.add_argument("--epsilon", type=float, default=None, help="(e) exploration rate held (default: the entry's final)")
    parser.add_argument(
        "--models", nargs="+", default=list(END_TO_END_MODELS), choices=list(END_TO_END_MODELS), help="(e) the models"
    )
    parser.add_argument("--profile", choices=list(END_TO_END_MODELS), help="(e) cProfile one learn() of this model instead")
    args = parser.parse_args()
    th.set_num_threads(1)
    print(f"torch {th.__version__}, numpy {np.__version__}, threads {th.get_num_threads()}")
    if args.only in (None, "a"):
        bench_gradient_steps(args.quick)
        bench_gradient_steps_pixels(args.quick)
    if args.only in (None, "b"):
        bench_sampling(args.quick)
    if args.only in (None, "c"):
        bench_memory(args.quick)
    if args.only == "e":
        names = args.models if args.profile is None else [args.profile]
        bench_end_to_end(args.steps, args.repeats, args.epsilon, names, args.profile)


if __name__ == "__main__":
    main()
