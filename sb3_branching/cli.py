"""
The callback path of 0.1.0's hyperparameter files, nothing else: their demonstration entries name
``sb3_branching.cli.LearnFromDemonstrations`` (``callback:``), and so do a user's copy of them (``-conf FILE``) and
the ``config.yml`` of run folders trained from them; rl-zoo3 imports the callback by that path. The command line is
:mod:`sb3_branching.zoo.cli`.
"""

from sb3_branching.callbacks import LearnFromDemonstrations

__all__ = ["LearnFromDemonstrations"]
