"""
Learning from demonstrations as one training callback, for either algorithm of the package: the ``callback`` that
the demonstration variants of ``sb3_branching/hyperparams/*.yml`` name (BPPO_DEMO, thesis 4.2.3; BDQ_DEMO/DQfD, thesis 4.3.2).

It sits above both algorithm packages (it dispatches on what the model offers) and above the MineRL dataset reader
it loads the demonstrations with; neither algorithm imports it.
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper

from sb3_branching.bppo.callbacks import InterleavedBC

__all__ = ["LearnFromDemonstrations"]


class LearnFromDemonstrations(CallbackList):
    """
    The thesis' demonstration variants as an rl-zoo3 ``callback`` entry. At the start of training it loads a
    MineRL-format dataset (:func:`~sb3_branching.envs.minerl.load_demonstrations`, actions encoded through the
    training env's wrappers), then:

    * models with ``set_demonstrations`` (:class:`~sb3_branching.BDQ`, DQfD): the demonstrations go into the replay
      buffer for the whole training, then ``model.pretrain(gradient_steps=pretrain_steps, batch_size=batch_size)``,
      which ends the entry's ``learning_starts`` warm-up (the pretrained network acts from the first env step);
      ``every_episodes`` must be 0 (the DQfD loss weights are BDQ keyword arguments of the entry);
    * actor-critic models (:class:`~sb3_branching.BPPO`, stock PPO/A2C with ``BranchingPolicy``):
      ``model.pretrain(demos, gradient_steps=pretrain_steps, batch_size=batch_size, fit_value=fit_value)``
      (behaviour cloning, and with ``fit_value`` the critic fitted on the demonstrations' discounted returns, the
      BC -> RL handover; skipped when ``pretrain_steps`` is 0), then, when ``every_episodes > 0``, an
      :class:`~sb3_branching.InterleavedBC` child callback (thesis: c=2, m=500).

    This is a :class:`~stable_baselines3.common.callbacks.CallbackList` that starts empty and gets its children
    (the ``InterleavedBC``) once the model is known, so SB3 delivers every callback event to them.

    .. code-block:: yaml

        callback:
          - sb3_branching.callbacks.LearnFromDemonstrations:
              data_dir: null          # set by --demos DIR; else $MINERL_DATA_ROOT
              pretrain_steps: 50000   # M
              every_episodes: 2       # c
              gradient_steps: 500     # m
              fit_value: true         # pretraining also fits the critic (not in the thesis)
              learning_rate: 2.5e-4   # of the supervised steps (None: the model's)

    :param data_dir: the dataset root (``None``: ``$MINERL_DATA_ROOT``)
    :param env_name: the dataset's env folder (``None``: the training env's id without the ``sb3_branching/`` prefix)
    :param pretrain_steps: gradient steps before training (0: none)
    :param batch_size: minibatch size of the supervised steps
    :param every_episodes: ``c``: supervised phase after every ``c`` finished episodes (0: no interleaving)
    :param gradient_steps: ``m``: gradient steps of each supervised phase
    :param fit_value: actor-critic models: pretraining also fits the critic on the demonstrations' discounted
        returns (``BPPO.pretrain(fit_value=...)``); ignored by DQfD models
    :param learning_rate: actor-critic models: learning rate of the supervised steps, pretraining and interleaved
        phases (``None``: the model's, its initial one for pretraining and its current one in each phase), so that
        RL can run at a learning rate of its own after behaviour cloning; DQfD models pretrain with their own
        learning rate and refuse it
    :param load_kwargs: passed to ``load_demonstrations`` (``max_streams``, ``only_successful``, ``frame_skip``, ...)
    :param pretrain_checkpoint: actor-critic models: a file for checkpoints of the pretraining
        (``BPPO.pretrain(checkpoint=...)``), continued from when it exists (``None``: no checkpoints)
    :param verbose: verbosity
    :raises ValueError: for a negative count
    """

    def __init__(
        self,
        data_dir: str | None = None,
        env_name: str | None = None,
        pretrain_steps: int = 50_000,
        batch_size: int = 32,
        every_episodes: int = 2,
        gradient_steps: int = 500,
        fit_value: bool = True,
        learning_rate: float | None = None,
        load_kwargs: dict[str, Any] | None = None,
        pretrain_checkpoint: str | None = None,
        verbose: int = 1,
    ):
        super().__init__([])
        self.verbose = verbose
        counts = {"pretrain_steps": pretrain_steps, "every_episodes": every_episodes, "gradient_steps": gradient_steps}
        for name, value in counts.items():
            if int(value) < 0:
                raise ValueError(f"{type(self).__name__}: {name} must be >= 0, got {value}")
        self.data_dir = data_dir
        self.env_name = env_name
        self.pretrain_steps = int(pretrain_steps)
        self.batch_size = int(batch_size)
        self.every_episodes = int(every_episodes)
        self.gradient_steps = int(gradient_steps)
        self.fit_value = bool(fit_value)
        if learning_rate is not None and not float(learning_rate) > 0:
            raise ValueError(f"{type(self).__name__}: learning_rate must be > 0 or None, got {learning_rate}")
        self.learning_rate = None if learning_rate is None else float(learning_rate)
        self.load_kwargs = dict(load_kwargs or {})
        self.pretrain_checkpoint = pretrain_checkpoint
        self.demonstrations: Any = None

    @property
    def interleaves(self) -> bool:
        """Whether supervised phases are interleaved with training (``every_episodes`` and ``gradient_steps`` > 0)."""
        return self.every_episodes > 0 and self.gradient_steps > 0

    def data_root(self) -> str:
        """
        :return: the dataset root: ``data_dir``, else ``$MINERL_DATA_ROOT``
        :raises ValueError: when neither is set
        """
        data_dir = self.data_dir or os.environ.get("MINERL_DATA_ROOT")
        if not data_dir:
            raise ValueError(
                f"{type(self).__name__} has no dataset: pass --demos DIR (python -m sb3_branching train), set "
                "data_dir in the callback's hyperparameters, or set $MINERL_DATA_ROOT"
            )
        return data_dir

    def check_algorithm(self, algorithm: type) -> None:
        """
        Check that this callback's settings fit an algorithm class (before any training).

        :param algorithm: the class of the model to be trained
        :raises ValueError: interleaved behaviour cloning asked of a DQfD model, or pretraining of a model without
            ``pretrain``
        """
        if callable(getattr(algorithm, "set_demonstrations", None)):
            if self.interleaves:
                raise ValueError(
                    f"{type(self).__name__}: {algorithm.__name__} keeps the demonstrations in its replay buffer "
                    "(DQfD); interleaved behaviour cloning is for actor-critic models: set every_episodes: 0"
                )
            if self.learning_rate is not None:
                raise ValueError(
                    f"{type(self).__name__}: {algorithm.__name__} pretrains with its own learning_rate (DQfD); "
                    "learning_rate is for actor-critic models: leave it out"
                )
            if self.pretrain_checkpoint is not None:
                raise ValueError(
                    f"{type(self).__name__}: {algorithm.__name__} pretrains in its replay buffer (DQfD); "
                    "pretrain_checkpoint is for actor-critic models: leave it out"
                )
        elif self.pretrain_steps > 0 and not callable(getattr(algorithm, "pretrain", None)):
            raise ValueError(
                f"{algorithm.__name__} has no pretrain(demos, gradient_steps, batch_size): set pretrain_steps: 0 in "
                f"the {type(self).__name__} hyperparameters or use an algorithm that has it"
            )

    def _dataset_env_name(self) -> str:
        env_name = self.env_name
        if env_name is None:
            spec = self.training_env.get_attr("spec", [0])[0]
            env_name = spec.id if spec is not None else ""
        return env_name.split("/")[-1]

    def _single_env(self) -> gym.Env:
        """The training env's first gymnasium env: the demonstrations' actions are encoded through its wrappers."""
        dummy = self.training_env
        while isinstance(dummy, VecEnvWrapper):
            dummy = dummy.venv
        if not isinstance(dummy, DummyVecEnv):
            raise TypeError(
                f"{type(self).__name__} encodes the demonstrations through the training env's wrappers and needs a "
                f"DummyVecEnv (rl-zoo3: --vec-env dummy), got {type(self.training_env).__name__}"
            )
        return dummy.envs[0]

    def _on_training_start(self) -> None:
        from sb3_branching.envs.minerl import load_demonstrations

        self.check_algorithm(type(self.model))
        data_dir, env_name = self.data_root(), self._dataset_env_name()
        self.demonstrations = load_demonstrations(data_dir, env_name, env=self._single_env(), **self.load_kwargs)
        if self.verbose:
            print(f"{type(self).__name__}: {len(self.demonstrations)} transitions from {os.path.join(data_dir, env_name)}")
        model: Any = self.model
        if callable(getattr(model, "set_demonstrations", None)):
            model.set_demonstrations(self.demonstrations)
            if self.pretrain_steps > 0:
                model.pretrain(gradient_steps=self.pretrain_steps, batch_size=self.batch_size)
        else:
            if self.pretrain_steps > 0:
                model.pretrain(
                    self.demonstrations,
                    gradient_steps=self.pretrain_steps,
                    batch_size=self.batch_size,
                    learning_rate=self.learning_rate,
                    fit_value=self.fit_value,
                    checkpoint=self.pretrain_checkpoint,
                )
            if self.interleaves:
                self._add_child(
                    InterleavedBC(
                        self.demonstrations,
                        every_episodes=self.every_episodes,
                        gradient_steps=self.gradient_steps,
                        batch_size=self.batch_size,
                        learning_rate=self.learning_rate,
                    )
                )
        super()._on_training_start()

    def _add_child(self, callback: BaseCallback) -> None:
        """Initialise ``callback`` as :class:`CallbackList` does its children, then deliver it every later event."""
        callback.init_callback(self.model)
        callback.parent = self.parent
        self.callbacks.append(callback)
