"""
The rl-zoo3 side of ``python -m sb3_branching train``/``enjoy``: this package's algorithms in ``rl_zoo3.ALGOS`` (with
Optuna samplers), this package's hyperparameter files (``sb3_branching/hyperparams/<algo>.yml``, package data,
rl-zoo3 format, keyed by env id, ``"<env id>:<variant>"`` for variants), and the checks that turn a bad entry or
flag into a one-line :class:`CLIError` before rl-zoo3 creates a run folder.
"""

from __future__ import annotations

import ast
import builtins
import copy
import difflib
import importlib
import inspect
import os
from collections.abc import Sequence
from typing import Any

import yaml
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_branching.callbacks import LearnFromDemonstrations
from sb3_branching.common.save_util import AtomicSaveMixin

__all__ = [
    "CLI_KEYS",
    "HYPERPARAMS_DIR",
    "RAY_ENTRY_KEY",
    "ZOO_KEYS",
    "AtomicSaveA2C",
    "AtomicSavePPO",
    "CLIError",
    "algorithm_class",
    "check_env_id",
    "check_hyperparams",
    "check_key_values",
    "constructor_keywords",
    "default_hyperparams_file",
    "demo_callback_kwargs",
    "import_gym_packages",
    "parse_literal",
    "register_algorithms",
    "resolve_hyperparams",
]

_DEMO_CALLBACK = LearnFromDemonstrations.__name__
#: the entry keys rl-zoo3's ``ExperimentManager`` consumes itself (all others go to the algorithm's constructor)
ZOO_KEYS = frozenset(
    {
        "n_timesteps",
        "n_envs",
        "env_wrapper",
        "vec_env_wrapper",
        "frame_stack",
        "normalize",
        "monitor_kwargs",
        "env_kwargs",
        "callback",
        "noise_type",
        "noise_std",
    }
)
#: entry keys ``python -m sb3_branching train`` reads itself and never hands to rl-zoo3 (``--vec-env ray``'s arguments,
#: checked by :func:`sb3_branching.zoo.vec_env.vec_env_choice`)
RAY_ENTRY_KEY = "ray_vec_env_kwargs"
CLI_KEYS = frozenset({RAY_ENTRY_KEY})
#: constructor arguments ``ExperimentManager`` passes from its own flags (an entry must not set them)
_SET_BY_FLAGS = {"env": "--env", "seed": "--seed", "verbose": "--verbose", "device": "--device", "tensorboard_log": "-tb"}


class CLIError(ValueError):
    """A bad command line or hyperparameter file (the message names the flag or key)."""


# --- algorithms -----------------------------------------------------------------------------------------------------
def _sample_bppo_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna sampler for BPPO (the thesis trunk is kept: no ``net_arch`` search)."""
    params = {
        "n_steps_pow": trial.suggest_int("n_steps_pow", 6, 11),
        "batch_size_pow": trial.suggest_int("batch_size_pow", 5, 8),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.0001, 0.03, log=True),
        "one_minus_gae_lambda": trial.suggest_float("one_minus_gae_lambda", 0.0001, 0.1, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 2e-3, log=True),
        "ent_coef": trial.suggest_float("ent_coef", 1e-8, 0.1, log=True),
        "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3]),
        "n_epochs": trial.suggest_categorical("n_epochs", [1, 4, 10]),
        "max_grad_norm": trial.suggest_float("max_grad_norm", 0.3, 2.0),
        "segment_length": trial.suggest_categorical("segment_length", [0, 8, 32]),
        "branch_loss": trial.suggest_categorical("branch_loss", ["mean", "joint"]),
    }
    return _convert_bppo_params(params, n_envs)


def _convert_bppo_params(sampled_params: dict[str, Any], n_envs: int = 1) -> dict[str, Any]:
    out = dict(sampled_params)
    out["gamma"] = 1 - out.pop("one_minus_gamma")
    out["gae_lambda"] = 1 - out.pop("one_minus_gae_lambda")
    out["n_steps"] = 2 ** out.pop("n_steps_pow")
    out["batch_size"] = min(2 ** out.pop("batch_size_pow"), out["n_steps"] * max(1, n_envs))
    out["segment_length"] = int(out["segment_length"]) or None
    return out


def _sample_bdq_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Optuna sampler for BDQ."""
    params = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 1e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [32, 64, 128]),
        "buffer_size": trial.suggest_categorical("buffer_size", [10_000, 50_000, 200_000]),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.0001, 0.03, log=True),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.05, 0.5),
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.01, 0.2),
        "target_update_interval": trial.suggest_categorical("target_update_interval", [500, 1000, 5000, 10000]),
        "learning_starts": trial.suggest_categorical("learning_starts", [0, 1000, 10000]),
        "train_freq": trial.suggest_categorical("train_freq", [1, 4, 8]),
        "td_target": trial.suggest_categorical("td_target", ["mean", "max", "independent"]),
    }
    return _convert_bdq_params(params)


def _convert_bdq_params(sampled_params: dict[str, Any], n_envs: int = 1) -> dict[str, Any]:
    out = dict(sampled_params)
    out["gamma"] = 1 - out.pop("one_minus_gamma")
    return out


class AtomicSavePPO(AtomicSaveMixin, PPO):
    """
    Stock PPO as ``--algo ppo`` trains it: saves (``model.save``, ``CheckpointCallback``, ``VecNormalize``
    statistics) are atomic and ``load`` raises :class:`~sb3_branching.ModelLoadError` for a damaged zip
    (:class:`~sb3_branching.common.save_util.AtomicSaveMixin`). Nothing else differs: its zips are PPO zips
    (``PPO.load`` reads them).
    """


class AtomicSaveA2C(AtomicSaveMixin, A2C):
    """Stock A2C as ``--algo a2c`` trains it, with the checkpoint contract of :class:`AtomicSavePPO`."""


def register_algorithms() -> dict[str, type[BaseAlgorithm]]:
    """
    Register ``bppo`` (:class:`~sb3_branching.BPPO`) and ``bdq`` (:class:`~sb3_branching.BDQ`) in rl-zoo3's
    algorithm table (``rl_zoo3.ALGOS``, the zoo's documented extension point, shared by its train and enjoy
    scripts and ``ExperimentManager``) and their Optuna samplers for ``-optimize``; ``ppo`` and ``a2c`` become
    :class:`AtomicSavePPO` and :class:`AtomicSaveA2C` (the zoo's samplers stay). Safe to call more than once.

    :return: the algorithms registered: algo name -> class
    """
    import rl_zoo3
    from rl_zoo3 import hyperparams_opt

    from sb3_branching.bdq import BDQ
    from sb3_branching.bppo import BPPO

    samplers: dict[str, tuple[type[BaseAlgorithm], Any, Any]] = {
        "bppo": (BPPO, _sample_bppo_params, _convert_bppo_params),
        "bdq": (BDQ, _sample_bdq_params, _convert_bdq_params),
    }
    for name, (cls, sampler, converter) in samplers.items():
        rl_zoo3.ALGOS[name] = cls
        hyperparams_opt.HYPERPARAMS_SAMPLER[name] = sampler
        hyperparams_opt.HYPERPARAMS_CONVERTER[name] = converter
    stock: dict[str, type[BaseAlgorithm]] = {"ppo": AtomicSavePPO, "a2c": AtomicSaveA2C}
    rl_zoo3.ALGOS.update(stock)
    return {**{name: cls for name, (cls, _, _) in samplers.items()}, **stock}


def algorithm_class(algo: str) -> type[BaseAlgorithm]:
    """
    :param algo: the ``--algo`` name (this package's algorithms are registered first)
    :return: the class rl-zoo3 trains under that name
    :raises CLIError: for an unknown name, listing the known ones
    """
    import rl_zoo3

    register_algorithms()
    if algo not in rl_zoo3.ALGOS:
        raise CLIError(f"--algo {algo}: unknown algorithm; choose from {sorted(rl_zoo3.ALGOS)}")
    return rl_zoo3.ALGOS[algo]


# --- hyperparameter files -------------------------------------------------------------------------------------------
#: the folder of the packaged hyperparameter files (``bppo.yml``, ``bdq.yml``, ``ppo.yml``, ``a2c.yml``)
HYPERPARAMS_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "hyperparams")


def default_hyperparams_file(algo: str) -> str | None:
    """
    The hyperparameter file ``train`` uses when no ``-conf`` is given: ``<algo>.yml`` of the package's own
    :data:`HYPERPARAMS_DIR` (``sb3_branching/hyperparams/``, package data, so an installed wheel has it). The
    current directory is not searched: a ``./hyperparams/`` folder never shadows the packaged file; pass
    ``-conf FILE`` to train with another file.

    :param algo: algorithm name
    :return: the path, or ``None`` when the package has no file for ``algo`` (the zoo's own file is used then)
    """
    path = os.path.join(HYPERPARAMS_DIR, f"{algo}.yml")
    return path if os.path.isfile(path) else None


def demo_callback_kwargs(entry: dict[str, Any]) -> list[dict[str, Any]]:
    """
    :param entry: a hyperparameter entry; its ``callback`` value is normalised in place (a bare class name becomes
        ``{name: {}}``) so that the returned dicts are the entry's own
    :return: the keyword-argument dicts of the entry's ``...LearnFromDemonstrations`` callbacks
    """
    callbacks = entry.get("callback")
    if callbacks is None:
        return []
    items = callbacks if isinstance(callbacks, list) else [callbacks]
    found = []
    for i, item in enumerate(items):
        if isinstance(item, str) and item.rsplit(".", 1)[-1] == _DEMO_CALLBACK:
            items[i] = item = {item: {}}
        if isinstance(item, dict) and len(item) == 1:
            name = next(iter(item))
            if str(name).rsplit(".", 1)[-1] == _DEMO_CALLBACK:
                if item[name] is None:
                    item[name] = {}
                found.append(item[name])
    entry["callback"] = items if isinstance(callbacks, list) else items[0]
    return found


def resolve_hyperparams(
    conf: str, env_id: str, variant: str | None = None, demos: str | None = None
) -> tuple[str, dict[str, Any]]:
    """
    Look up the entry of ``env_id`` (``"<env_id>:<variant>"`` for a variant) in an rl-zoo3 YAML file, as the zoo
    does (falling back to ``default``), and put ``demos`` into its :class:`LearnFromDemonstrations` callback.

    :param conf: path of the YAML file
    :param env_id: the env id (the key of the entry)
    :param variant: the variant name (``None``: the plain entry)
    :param demos: the dataset folder for the demonstration callback
    :return: the key found and a copy of the entry
    :raises CLIError: naming the missing key and the keys the file has, or the entry without demonstration callback
    """
    with open(conf) as fh:
        table = yaml.safe_load(fh) or {}
    if not isinstance(table, dict):
        raise CLIError(f"{conf}: expected a mapping of env ids to hyperparameters, got {type(table).__name__}")
    key = f"{env_id}:{variant}" if variant else env_id
    if key in table:
        found = key
    elif not variant and "default" in table:
        found = "default"
    else:
        same_env = sorted(k for k in table if str(k) == env_id or str(k).startswith(env_id + ":"))
        hint = f"; entries for this env: {same_env}" if same_env else f"; the file has {sorted(map(str, table))}"
        flag = f" (--env {env_id} --variant {variant})" if variant else f" (--env {env_id})"
        raise CLIError(f"{conf} has no hyperparameter entry '{key}'{flag}{hint}")
    entry = copy.deepcopy(table[found])
    if not isinstance(entry, dict):
        raise CLIError(f"{conf}: entry '{found}' must be a mapping of hyperparameters, got {entry!r}")
    if "n_timesteps" not in entry:
        raise CLIError(f"{conf}: entry '{found}' has no 'n_timesteps' (rl-zoo3 needs it; -n overrides it)")
    if demos is not None:
        callbacks = demo_callback_kwargs(entry)
        if not callbacks:
            raise CLIError(
                f"--demos given, but entry '{found}' of {conf} has no {_DEMO_CALLBACK} callback: use a demonstration "
                "variant (--variant demo or demo-reduced) or add the callback to the entry"
            )
        for kwargs in callbacks:
            kwargs["data_dir"] = os.path.abspath(demos)
    return found, entry


# --- checks before anything is built --------------------------------------------------------------------------------
def constructor_keywords(cls: type) -> set[str] | None:
    """
    The keyword arguments ``cls(...)`` accepts: the parameters of its ``__init__`` and, while an ``__init__``
    forwards ``**kwargs``, those of the next ``__init__`` up the MRO (``BPPO`` -> ``PPO``).

    :param cls: a class
    :return: the names (``self``, ``*args`` and ``**kwargs`` excluded), or ``None`` when the signature cannot be read
    """
    names: set[str] = set()
    keyword_kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    for klass in cls.__mro__[:-1]:  # object.__init__ takes no keywords
        if "__init__" not in vars(klass):
            continue
        try:
            parameters = inspect.signature(vars(klass)["__init__"]).parameters
        except (TypeError, ValueError):
            return None
        names |= {name for name, p in list(parameters.items())[1:] if p.kind in keyword_kinds}
        if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
            break
    return names


def _did_you_mean(word: str, choices: Sequence[str]) -> str:
    close = difflib.get_close_matches(word, choices, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _check_expression(text: str, where: str) -> None:
    """``text`` is what rl-zoo3's ``StoreDict`` will evaluate: a Python expression whose names it can resolve."""
    import rl_zoo3.utils

    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError:
        raise CLIError(f"{where}: {text!r} is not a Python value (strings need quotes: KEY:\"'text'\")") from None
    bound = {node.arg for node in ast.walk(tree) if isinstance(node, ast.arg)}
    bound |= {node.id for node in ast.walk(tree) if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store)}
    known = set(vars(builtins)) | set(vars(rl_zoo3.utils)) | bound
    unknown = sorted({node.id for node in ast.walk(tree) if isinstance(node, ast.Name)} - known)
    if unknown:
        raise CLIError(f"{where}: {', '.join(unknown)} is not defined (strings need quotes: KEY:\"'text'\")")


def check_key_values(items: Sequence[str] | None, flag: str) -> dict[str, str]:
    """
    Check ``KEY:VALUE`` items before rl-zoo3's ``StoreDict`` evaluates them: split at the first ``:`` as it does,
    each value a Python expression whose names rl-zoo3 can resolve (``n_steps:64``, ``policy_kwargs:"dict(...)"``).

    :param items: the items after the flag (``None``: the flag was not given)
    :param flag: the flag, for the messages (``-params``, ``--env-kwargs``)
    :return: key -> the item as typed
    :raises CLIError: naming the item (no ``:``, a syntax error, an undefined name such as an unquoted string)
    """
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise CLIError(f"{flag} {item}: expected KEY:VALUE (e.g. n_steps:64)")
        _check_expression(value, f"{flag} {item}")
        out[key] = item
    return out


def parse_literal(text: str) -> Any:
    """
    Read a Python literal, or ``dict(key=literal, ...)`` (rl-zoo3's notation for ``*_kwargs`` strings), without
    evaluating code.

    :param text: the text
    :return: the value
    :raises SyntaxError, ValueError: for anything else
    """

    def value(node: ast.expr) -> Any:
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args:
            if any(keyword.arg is None for keyword in node.keywords):
                raise ValueError("dict(**...) is not a literal")
            return {keyword.arg: value(keyword.value) for keyword in node.keywords}
        return ast.literal_eval(node)

    return value(ast.parse(text.strip(), mode="eval").body)


def _callback_items(callbacks: Any) -> list[tuple[str, dict[str, Any]]]:
    """The ``(class name, kwargs)`` of an entry's ``callback`` value, in rl-zoo3's notation."""
    out: list[tuple[str, dict[str, Any]]] = []
    for item in callbacks if isinstance(callbacks, list) else [] if callbacks is None else [callbacks]:
        if isinstance(item, str):
            out.append((item, {}))
        elif isinstance(item, dict) and len(item) == 1:
            name, kwargs = next(iter(item.items()))
            out.append((str(name), dict(kwargs or {})))
        elif isinstance(item, dict):
            raise CLIError(f"callback {item!r}: each item must be one CLASS or one {{CLASS: {{kwargs}}}}")
    return out


def _check_callback(name: str, kwargs: dict[str, Any], algorithm: type, source: str) -> None:
    module, _, class_name = name.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module), class_name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise CLIError(f"{source}: callback {name} cannot be imported ({exc})") from None
    accepted = constructor_keywords(cls)
    for key in kwargs:
        if accepted is not None and key not in accepted:
            valid = sorted(accepted)
            raise CLIError(
                f"{source}: callback {class_name} has no argument {key!r}{_did_you_mean(key, valid)}; "
                f"valid: {', '.join(valid)}"
            )
    if isinstance(cls, type) and issubclass(cls, LearnFromDemonstrations):
        try:
            callback = cls(**kwargs)
            callback.check_algorithm(algorithm)
            root = callback.data_root()
        except ValueError as exc:
            raise CLIError(f"{source}: {exc}") from None
        if not os.path.isdir(root):
            raise CLIError(f"{source}: the {class_name} dataset {root} is not a directory")


def check_hyperparams(algorithm: type, entry: dict[str, Any], source: str, params: dict[str, str] | None = None) -> None:
    """
    Check a hyperparameter entry as rl-zoo3 will use it, before any run folder, env or model is made: every key is
    one ``ExperimentManager`` consumes (:data:`ZOO_KEYS`) or a constructor argument of the algorithm, and every
    callback imports and accepts its arguments (a :class:`~sb3_branching.callbacks.LearnFromDemonstrations` also
    has a dataset and fits the algorithm).

    :param algorithm: the algorithm class (``rl_zoo3.ALGOS[algo]``)
    :param entry: the entry of the hyperparameter file (``{}`` when the file is not YAML)
    :param source: where the entry comes from, for the messages (e.g. ``".../hyperparams/bppo.yml entry 'ENV'"``)
    :param params: the ``-params`` overrides: key -> the ``KEY:VALUE`` item as typed (named in their messages)
    :raises CLIError: naming the key and the valid keys
    """
    params = params or {}
    accepted = constructor_keywords(algorithm)
    valid = sorted(ZOO_KEYS | CLI_KEYS | {k for k in accepted or () if k not in _SET_BY_FLAGS and not k.startswith("_")})
    for key in [*(k for k in entry if k not in params), *params]:
        where = f"-params {params[key]}" if key in params else source
        if key in _SET_BY_FLAGS:
            raise CLIError(f"{where}: {key!r} comes from the {_SET_BY_FLAGS[key]} flag, not from the hyperparameters")
        if key not in ZOO_KEYS | CLI_KEYS and accepted is not None and key not in accepted:
            raise CLIError(
                f"{where}: unknown hyperparameter {key!r}{_did_you_mean(key, valid)}; valid keys for "
                f"{algorithm.__name__}: {', '.join(valid)}"
            )
    if "callback" not in params:
        for name, kwargs in _callback_items(entry.get("callback")):
            _check_callback(name, kwargs, algorithm, source)


def import_gym_packages(modules: Sequence[str]) -> None:
    """
    :param modules: ``--gym-packages``: modules to import (they register env ids)
    :raises CLIError: for one that cannot be imported
    """
    for module in modules:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise CLIError(f"--gym-packages {module}: {exc}") from None


def check_env_id(env_id: str) -> None:
    """
    :param env_id: ``--env``
    :raises CLIError: when it is not a registered gymnasium id (suggesting a close one of this package)
    """
    import gymnasium as gym

    if env_id not in gym.envs.registry:
        ours = sorted(k for k in gym.envs.registry if k.startswith("sb3_branching/"))
        raise CLIError(f"--env {env_id}: not a registered gymnasium id{_did_you_mean(env_id, ours)}")
