"""
Checkpoints of behaviour-cloning pretraining (``BPPO.pretrain(checkpoint=PATH)``), so that a long pretraining (the
thesis' M = 50,000 steps take hours on a CPU with the thesis network) killed part of the way continues where its last
checkpoint left it instead of starting again.

The file holds the policy's parameters, the BC and critic optimizers' states, their mini-batch generators' states and
the number of steps done, with the settings they were taken under (steps asked for, batch size, learning rate, BC
loss, critic fit, number of demonstration transitions). It is written atomically (a temporary file, then a rename),
so a process killed while writing leaves the previous checkpoint. It is read with ``torch.load(weights_only=True)``:
tensors, numbers, strings and containers of them only, never arbitrary pickled objects. A pretraining that finished
leaves its last checkpoint (all steps done): started again with the same file, it loads the pretrained policy and
runs no step.
"""

from __future__ import annotations

import os
from typing import Any

import torch as th

#: the layout of the file; a file of another version is refused
PRETRAIN_CHECKPOINT_VERSION = 1


class PretrainCheckpointError(ValueError):
    """A pretraining checkpoint that cannot be resumed: unreadable, of another version, or of other settings."""


def save_pretrain_checkpoint(
    path: str, steps_done: int, settings: dict[str, Any], policy: th.nn.Module, trainers: dict[str, Any]
) -> None:
    """
    Write the state of a pretraining after ``steps_done`` gradient steps (atomically).

    :param path: the checkpoint file
    :param steps_done: gradient steps done so far
    :param settings: the settings of the pretraining (compared when it is resumed)
    :param policy: the policy being pretrained
    :param trainers: name -> trainer (``optimizer`` and ``rng``) or ``None``
    """
    state = {
        "version": PRETRAIN_CHECKPOINT_VERSION,
        "steps_done": int(steps_done),
        "settings": dict(settings),
        "policy": policy.state_dict(),
        "trainers": {
            name: None
            if trainer is None
            else {"optimizer": trainer.optimizer.state_dict(), "rng": trainer.rng.bit_generator.state}
            for name, trainer in trainers.items()
        },
    }
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "wb") as fh:
        th.save(state, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load_pretrain_checkpoint(path: str, settings: dict[str, Any], policy: th.nn.Module, trainers: dict[str, Any]) -> int:
    """
    Restore a pretraining from its checkpoint.

    :param path: the checkpoint file (written by :func:`save_pretrain_checkpoint`)
    :param settings: the settings of the pretraining that resumes (must equal the checkpoint's)
    :param policy: the policy to restore
    :param trainers: name -> trainer (``optimizer`` and ``rng``) or ``None``, as at the checkpoint
    :return: the gradient steps done at the checkpoint
    :raises PretrainCheckpointError: for an unreadable file, another version, other settings or other trainers
    """
    try:
        state = th.load(path, map_location=next(policy.parameters()).device, weights_only=True)
    except Exception as exc:  # a truncated, foreign or unsafe file
        raise PretrainCheckpointError(f"pretraining checkpoint {path}: unreadable ({type(exc).__name__}: {exc})") from exc
    if not isinstance(state, dict) or state.get("version") != PRETRAIN_CHECKPOINT_VERSION:
        found = state.get("version") if isinstance(state, dict) else type(state).__name__
        raise PretrainCheckpointError(
            f"pretraining checkpoint {path}: version {found!r}, expected {PRETRAIN_CHECKPOINT_VERSION}"
        )
    saved = state.get("settings", {})
    for key, value in settings.items():
        if saved.get(key) != value:
            raise PretrainCheckpointError(
                f"pretraining checkpoint {path} was taken with {key}={saved.get(key)!r}, this pretraining has "
                f"{key}={value!r}: remove the file to pretrain from the start"
            )
    saved_trainers = state.get("trainers", {})
    if {k: v is None for k, v in saved_trainers.items()} != {k: v is None for k, v in trainers.items()}:
        raise PretrainCheckpointError(f"pretraining checkpoint {path}: its optimizers are not this pretraining's")
    steps_done = int(state["steps_done"])
    if not 0 <= steps_done <= int(settings.get("gradient_steps", steps_done)):
        raise PretrainCheckpointError(f"pretraining checkpoint {path}: {steps_done} steps done is out of range")
    try:  # the trainers first (their optimizers and generators are fresh): the policy is only changed once they load
        for name, trainer in trainers.items():
            if trainer is not None:
                trainer.optimizer.load_state_dict(saved_trainers[name]["optimizer"])
                trainer.rng.bit_generator.state = saved_trainers[name]["rng"]
        policy.load_state_dict(state["policy"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise PretrainCheckpointError(
            f"pretraining checkpoint {path}: does not fit this policy ({type(exc).__name__}: {exc})"
        ) from exc
    return steps_done


class PretrainCheckpoints:
    """
    The checkpoints of one pretraining: restored at its start, written at the log dumps every ``every`` steps
    and at its end. With ``path=None`` it does nothing.

    :param path: the checkpoint file, or ``None``
    :param every: gradient steps between checkpoints
    :param settings: the pretraining's settings (``gradient_steps`` among them)
    :param policy: the policy being pretrained
    :param trainers: name -> trainer (``optimizer`` and ``rng``) or ``None``
    :raises ValueError: for ``every`` < 1
    """

    def __init__(self, path: str | None, every: int, settings: dict[str, Any], policy: th.nn.Module, trainers: dict[str, Any]):
        if int(every) < 1:
            raise ValueError(f"pretrain: checkpoint_every must be >= 1, got {every}")
        self.path, self.every, self.settings = path, int(every), settings
        self.policy, self.trainers = policy, trainers
        self.total = int(settings["gradient_steps"])
        self.saved = 0

    def restore(self, verbose: int = 0) -> int:
        """:return: the steps done at the checkpoint (0: none, or no file yet)"""
        if self.path is not None and os.path.exists(self.path):
            self.saved = load_pretrain_checkpoint(self.path, self.settings, self.policy, self.trainers)
            if verbose:
                print(f"pretrain: continuing from {self.path} after {self.saved} of {self.total} steps")
        return self.saved

    def after_dump(self, step: int) -> None:
        """:param step: the steps done at a log dump: a checkpoint when ``every`` steps passed since the last one"""
        if self.path is not None and (step - self.saved >= self.every or step == self.total):
            save_pretrain_checkpoint(self.path, step, self.settings, self.policy, self.trainers)
            self.saved = step

    def finish(self) -> None:
        """The last checkpoint (every step done), unless the last dump wrote it."""
        if self.path is not None and self.saved < self.total:
            save_pretrain_checkpoint(self.path, self.total, self.settings, self.policy, self.trainers)
            self.saved = self.total
