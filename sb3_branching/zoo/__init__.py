"""
The rl-zoo3 front end, ``python -m sb3_branching {train,enjoy,report,record-video}`` (as rl-zoo3's own package holds
its ``train``, ``exp_manager`` and ``utils``):

* :mod:`~sb3_branching.zoo.registry`: this package's algorithms in ``rl_zoo3.ALGOS`` (with Optuna samplers), the
  packaged hyperparameter files and the checks of an entry and of the flags;
* :mod:`~sb3_branching.zoo.train`: ``train``, with :mod:`~sb3_branching.zoo.vec_env` (``--vec-env``),
  :mod:`~sb3_branching.zoo.resume` and :mod:`~sb3_branching.zoo.resume_checks` (``--checkpoint-every``,
  ``--resume``);
* :mod:`~sb3_branching.zoo.runs`: finding a trained run and its test env, for ``enjoy`` and ``record-video``
  (:mod:`~sb3_branching.zoo.video`);
* :mod:`~sb3_branching.zoo.cli`: the commands.
"""

from sb3_branching.zoo.cli import main
from sb3_branching.zoo.registry import HYPERPARAMS_DIR, CLIError, default_hyperparams_file, register_algorithms

__all__ = ["HYPERPARAMS_DIR", "CLIError", "default_hyperparams_file", "main", "register_algorithms"]
