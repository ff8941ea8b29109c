"""Draws ``docs/_static/img/encoding.png``: how a Dict action space becomes one flat ``HybridBox`` and its branches.

    python docs/figures/encoding.py                # writes docs/_static/img/encoding.png
    python docs/figures/encoding.py --out FILE.png

The leaves, their order, the branch names and the bounds in the picture are computed with
:class:`sb3_branching.HybridActionWrapper` on the action space drawn, so the figure cannot drift from the code.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from gymnasium import spaces
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

from sb3_branching import HybridActionWrapper

DEFAULT_OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "_static", "img", "encoding.png")
DISCRETE, CONTINUOUS = "#cfe2f3", "#fce5cd"


class _DrawnEnv(gym.Env):
    """An env with the action space of the figure (never stepped)."""

    def __init__(self) -> None:
        # a plain dict: gymnasium sorts its keys, so the visiting order is alphabetical (camera, forward, jump)
        self.action_space = spaces.Dict(
            {
                "forward": spaces.Discrete(2),
                "jump": spaces.Discrete(2),
                "camera": spaces.Box(-180.0, 180.0, (2,), np.float32),
            }
        )
        self.observation_space = spaces.Box(0.0, 1.0, (1,), np.float32)


def _box(ax: Any, x: float, y: float, w: float, h: float, text: str, color: str, size: float = 9.0) -> None:
    ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02,rounding_size=0.08", fc=color, ec="#444444"))
    ax.text(x + w / 2, y + h / 2, text, ha="center", va="center", fontsize=size, family="monospace")


def _arrow(ax: Any, start: tuple[float, float], end: tuple[float, float]) -> None:
    ax.add_patch(FancyArrowPatch(start, end, arrowstyle="-|>", mutation_scale=10, color="#555555", lw=1.0))


def draw(out: str) -> str:
    """
    Draw the figure and save it as a PNG.

    :param out: path of the PNG
    :return: ``out``
    """
    env = HybridActionWrapper(_DrawnEnv())
    box = env.action_space
    names = env.branch_names  # discrete coordinates first, then continuous ones
    native = env.env.action_space
    n_discrete = box.n_discrete

    fig, ax = plt.subplots(figsize=(9.9, 4.2), dpi=100)
    ax.set_xlim(0, 12.4)
    ax.set_ylim(0, 5.25)
    ax.axis("off")
    left = 2.7  # the drawing starts here; the row titles sit to its left

    def row_title(y: float, title: str, detail: str) -> None:
        ax.text(0.05, y + 0.12, title, fontsize=9.5, weight="bold", va="bottom")
        ax.text(0.05, y + 0.08, detail, fontsize=8, va="top", color="#333333")

    # top row: the native leaves, in the wrapper's visiting order
    row_title(4.35, "native action", "Dict (env.env.action_space)")
    leaf_x = {}
    x = left
    for key, leaf in native.spaces.items():
        if isinstance(leaf, spaces.Discrete):
            label, color, width = f"'{key}': Discrete({leaf.n})", DISCRETE, 2.4
        else:
            low, high = float(leaf.low.flat[0]), float(leaf.high.flat[0])
            label, color, width = f"'{key}': Box({low:.0f}, {high:.0f}, {leaf.shape})", CONTINUOUS, 3.5
        _box(ax, x, 4.1, width, 0.55, label, color, 8.0)
        leaf_x[key] = (x, width)
        x += width + 0.35

    # middle row: the flat HybridBox vector, one cell per coordinate
    row_title(2.55, "HybridBox", "env.action_space, float32:\ndiscrete indices first,\nthen continuous in [-1, 1]")
    cell_w, gap = 2.1, 0.3
    cell_centres = []
    for i, name in enumerate(names):
        cx = left + i * (cell_w + gap)
        if i < n_discrete:
            text, color = f"{name}\nindex 0 .. {int(box.nvec[i]) - 1}", DISCRETE
        else:
            j = i - n_discrete
            text = (
                f"{name}\n[{box.low[i]:.0f}, {box.high[i]:.0f}] maps to\n"
                f"[{box.native_low[j]:.0f}, {box.native_high[j]:.0f}] native"
            )
            color = CONTINUOUS
        _box(ax, cx, 2.2, cell_w, 0.95, text, color, 7.5)
        cell_centres.append(cx + cell_w / 2)
        lx, lw = leaf_x[name.split("[")[0]]
        _arrow(ax, (lx + lw / 2, 4.08), (cx + cell_w / 2, 3.18))
        ax.text(cx + cell_w / 2, 2.05, f"coordinate {i}", ha="center", va="top", fontsize=7, color="#555555")

    # bottom row: one policy branch per coordinate
    row_title(0.75, "BranchingPolicy", "one branch per coordinate,\non a shared trunk")
    for i, cx in enumerate(cell_centres):
        discrete = i < n_discrete
        text = f"Categorical({int(box.nvec[i])})" if discrete else "Gaussian(mean, std)"
        _box(ax, cx - cell_w / 2, 0.5, cell_w, 0.55, text, DISCRETE if discrete else CONTINUOUS, 7.5)
        _arrow(ax, (cx, 1.75), (cx, 1.08))
    ax.text(
        left,
        0.12,
        "decode: discrete indices rounded and clipped; continuous values clipped to [-1, 1] and mapped onto the native bounds",
        fontsize=8,
        style="italic",
    )

    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, format="png", dpi=100, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.normpath(DEFAULT_OUT), help="PNG to write")
    print(draw(parser.parse_args().out))


if __name__ == "__main__":
    main()
