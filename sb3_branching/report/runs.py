"""
Training runs in rl-zoo3 log folders (``logs/<algo>/<env>_<n>/``) and their generic labels.

A run is a folder holding ``*.monitor.csv`` files, or an rl-zoo3 run folder (``<run>/<env>/args.yml``) without them
(a run that failed before its env was made). ``<run>/tests/<name>/`` holds test episodes (written by ``enjoy``),
not runs. A run without a finished episode is *failed*: :func:`find_runs` leaves it out unless asked for it. A run's
SB3 logger records (``progress.csv`` or ``progress.csv.gz``, :mod:`~sb3_branching.report.progress`) are read when it
has them.

Labels are generic, from the run's saved ``config.yml`` / ``args.yml``: the algorithm (``BPPO``, ``PPO``, ...), then
``+ <class>`` for each ``env_wrapper`` other than ``HybridActionWrapper`` and each ``callback`` (e.g.
``PPO + ContinuousRelaxation``, ``BPPO + LearnFromDemonstrations``). ``ReduceActionDims`` (thesis 4.3.5) sets
:attr:`RunInfo.reduced` instead, so a model's original and reduced runs can be compared. Runs of one env whose
labels agree but whose other hyperparameters differ get those differences appended (``BPPO (branch_loss=joint)``),
so that only runs with the same hyperparameters are averaged as seeds of one model. ``labels`` renames runs:
experiment scripts map their own names onto runs there (``benchmarks/experiments.py`` does for the thesis' names).
"""

from __future__ import annotations

import glob
import os
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from sb3_branching.common.run_folder import zoo_yaml_loader
from sb3_branching.report.monitor import check_on_error, monitor_files, read_episodes
from sb3_branching.report.progress import ProgressLogError, progress_log_file, read_progress_log

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["RunInfo", "find_runs", "load_run_config", "model_name"]

#: ``env_wrapper`` entries that do not set a run apart (every hybrid-action run has it)
_PLAIN_WRAPPERS = ("HybridActionWrapper",)
#: the wrapper of the reduced action space (thesis 4.3.5): :attr:`RunInfo.reduced`
_REDUCED_WRAPPER = "ReduceActionDims"
#: keys that are part of the model name already, or are no hyperparameter of the model
_NOT_COMPARED = ("env_wrapper", "callback")


def _empty_episodes() -> pd.DataFrame:
    import pandas as pd

    return pd.DataFrame({"r": [], "l": [], "t": [], "timesteps": []})


@dataclass
class RunInfo:
    """
    One training run: its folder, the episodes of its ``Monitor`` logs and its labels.

    :param path: the run folder (holds the ``*.monitor.csv`` files)
    :param algo: algorithm name (``bppo``, ``bdq``, ``ppo``, ...)
    :param env: env id
    :param model: model name (generic, see the module docstring, or given through ``labels``)
    :param reduced: whether the run used the reduced action space (``ReduceActionDims``)
    :param seed: the run's seed (``None`` if unknown)
    :param episodes: training episodes (see :func:`~sb3_branching.report.monitor.load_episodes`)
    :param tests: test episodes by test name (``<run>/tests/<name>/*.monitor.csv``, written by ``enjoy``)
    :param config: the saved hyperparameters (``config.yml``; empty when there is none)
    :param args: the saved command-line arguments (``args.yml``; empty when there is none)
    :param problems: why files of the run were skipped (unreadable monitor logs, no monitor log at all)
    :param progress: the SB3 logger records of its training (``progress.csv``), ``None`` when it has none (or an
        unreadable one, skipped with a warning naming it)
    """

    path: str
    algo: str
    env: str
    model: str
    reduced: bool = False
    seed: int | None = None
    episodes: pd.DataFrame = field(default_factory=_empty_episodes)
    tests: dict[str, pd.DataFrame] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    args: dict[str, Any] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    progress: pd.DataFrame | None = None

    @property
    def label(self) -> str:
        """The model name, with `` (reduced)`` for the reduced action space."""
        return f"{self.model} (reduced)" if self.reduced else self.model

    @property
    def failed(self) -> bool:
        """Whether the run has no finished training episode."""
        return len(self.episodes) == 0

    @property
    def failure(self) -> str:
        """Why the run has no episodes (empty for a run that has some)."""
        if not self.failed:
            return ""
        return "; ".join(self.problems) or "no finished episode"


def _load_yaml(path: str) -> dict[str, Any]:
    import yaml

    if not os.path.isfile(path):
        return {}
    with open(path, encoding="utf-8", errors="replace") as fh:
        try:
            data = yaml.load(fh, Loader=zoo_yaml_loader(strict=False))  # display only
        except yaml.YAMLError:
            return {}
    if isinstance(data, list) and all(isinstance(item, (list, tuple)) and len(item) == 2 for item in data):
        data = dict(data)
    return dict(data) if isinstance(data, dict) else {}


def load_run_config(run_dir: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """
    :param run_dir: an rl-zoo3 run folder (``<run>/<env>/config.yml`` and ``args.yml``)
    :return: the saved hyperparameters and command-line arguments (empty dicts where missing or unreadable)
    """
    for sub in sorted(glob.glob(os.path.join(run_dir, "*", "config.yml"))):
        return _load_yaml(sub), _load_yaml(os.path.join(os.path.dirname(sub), "args.yml"))
    for sub in sorted(glob.glob(os.path.join(run_dir, "*", "args.yml"))):
        return {}, _load_yaml(sub)
    return {}, {}


def _class_names(value: Any) -> list[str]:
    """Class names (without module) in an ``env_wrapper`` / ``callback`` hyperparameter (str, dict or list)."""
    if value is None:
        return []
    if isinstance(value, str):
        return [value.rsplit(".", 1)[-1]]
    if isinstance(value, dict):
        return [str(k).rsplit(".", 1)[-1] for k in value]
    if isinstance(value, (list, tuple)):
        return [n for v in value for n in _class_names(v)]
    return [getattr(value, "__name__", str(value))]


def model_name(algo: str, config: Mapping[str, Any]) -> tuple[str, bool]:
    """
    The generic model name of a run and whether it used the reduced action space.

    :param algo: the algorithm (rl-zoo3's ``--algo``)
    :param config: the saved hyperparameters
    :return: e.g. ``("BPPO + LearnFromDemonstrations", False)``, ``("PPO + ContinuousRelaxation", False)``
    """
    wrappers = _class_names(config.get("env_wrapper"))
    extras = [w for w in wrappers if w not in _PLAIN_WRAPPERS and w != _REDUCED_WRAPPER]
    extras += _class_names(config.get("callback"))
    return " + ".join([algo.upper(), *extras]), _REDUCED_WRAPPER in wrappers


def _distinguish(runs: list[RunInfo]) -> None:
    """Append ``(key=value, ...)`` to the models of runs of one env and name whose other hyperparameters differ."""
    groups: dict[tuple[str, str], list[RunInfo]] = {}
    for run in runs:
        groups.setdefault((run.env, run.model), []).append(run)
    for group in groups.values():
        keys = sorted({k for run in group for k in run.config if k not in _NOT_COMPARED}, key=str)
        differ = [k for k in keys if len({repr(run.config.get(k, "<unset>")) for run in group}) > 1]
        for run in group:
            shown = [f"{k}={run.config[k]}" for k in differ if k in run.config]
            if shown:
                run.model += f" ({', '.join(shown)})"


def _custom_label(run: RunInfo, labels: Mapping[str, str]) -> str | None:
    """``labels`` by run folder (the run's or the deepest folder above it), else by model name."""
    here = os.path.abspath(run.path)
    best, depth = None, -1
    for key, name in labels.items():
        folder = os.path.abspath(key)
        if (here == folder or here.startswith(folder.rstrip(os.sep) + os.sep)) and len(folder) > depth:
            best, depth = name, len(folder)
    return best if best is not None else labels.get(run.model)


def _read_run(run_dir: str, on_error: str) -> RunInfo:
    config, args = load_run_config(run_dir)
    base = os.path.basename(os.path.abspath(run_dir))
    algo = str(args.get("algo") or os.path.basename(os.path.dirname(os.path.abspath(run_dir))))
    env = args.get("env")
    if env is None:
        env = base.rsplit("_", 1)[0] if base.rsplit("_", 1)[-1].isdigit() else base
    model, reduced = model_name(algo, config)
    seed = args.get("seed")
    run = RunInfo(path=run_dir, algo=algo, env=str(env), model=model, reduced=reduced, config=config, args=args)
    try:
        run.seed = None if seed is None else int(seed)
    except (TypeError, ValueError):
        run.problems.append(f"args.yml: seed {seed!r} is not an integer")
    run.episodes, problems = _episodes(run_dir, on_error)
    run.problems += problems
    run.progress = _progress(run_dir)
    for tdir in sorted(glob.glob(os.path.join(run_dir, "tests", "*"))):
        if os.path.isdir(tdir) and monitor_files(tdir):
            episodes, _ = _episodes(tdir, on_error)
            if len(episodes):
                run.tests[os.path.basename(tdir)] = episodes
    return run


def _episodes(folder: str, on_error: str) -> tuple[pd.DataFrame, list[str]]:
    """The episodes of a folder, and why files were skipped (``no Monitor log`` when it has none)."""
    if not monitor_files(folder):
        return _empty_episodes(), ["no Monitor log (*monitor.csv)"]
    return read_episodes(folder, on_error=on_error)


def _progress(run_dir: str) -> pd.DataFrame | None:
    """The run's progress log, ``None`` when it has none or an unreadable one (skipped with a warning naming it)."""
    path = progress_log_file(run_dir)
    if path is None:
        return None
    try:
        return read_progress_log(path)
    except ProgressLogError as exc:
        warnings.warn(f"{exc}; not plotted", stacklevel=4)
        return None


def _is_run(folder: str) -> bool:
    return bool(monitor_files(folder)) or bool(glob.glob(os.path.join(folder, "*", "args.yml")))


def find_runs(
    paths: Iterable[str],
    labels: Mapping[str, str] | None = None,
    on_error: str = "skip",
    include_failed: bool = False,
) -> list[RunInfo]:
    """
    Find training runs under ``paths`` (see the module docstring).

    :param paths: run folders or folders above them (e.g. ``logs/``)
    :param labels: model names to use instead of the generic ones, keyed by run folder (a run's folder or one above
        it; the deepest wins) or by generic model name (``{"BPPO": "BPPO (ours)"}``)
    :param on_error: an unreadable ``*.monitor.csv``: ``"skip"`` it with a warning or ``"raise"``
        :class:`~sb3_branching.report.monitor.MonitorFileError`
    :param include_failed: also return the runs without a finished episode (:attr:`RunInfo.failed`)
    :return: the runs, sorted by env, label and path
    :raises FileNotFoundError: for a path that does not exist or holds no run
    """
    check_on_error(on_error)
    runs: list[RunInfo] = []
    for root in paths:
        if not os.path.exists(root):
            raise FileNotFoundError(f"{root} does not exist")
        found = False
        candidates = [root] if os.path.isfile(root) else [d for d, _, _ in os.walk(root)]
        for d in sorted(candidates):
            if os.path.isfile(d) or "tests" in os.path.relpath(d, root).split(os.sep) or not _is_run(d):
                continue
            found = True
            runs.append(_read_run(d, on_error))
        if not found:
            raise FileNotFoundError(f"No training run (folder with *monitor.csv files) under {root}")
    _distinguish([r for r in runs if not r.failed])
    _distinguish([r for r in runs if r.failed])
    for run in runs:
        custom = _custom_label(run, labels or {})
        if custom is not None:
            run.model = custom
    return sorted((r for r in runs if include_failed or not r.failed), key=lambda run: (run.env, run.label, run.path))
