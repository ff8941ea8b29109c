"""
``train --vec-env {dummy,subproc,ray}``: the VecEnv class rl-zoo3's ``ExperimentManager`` builds the training and
evaluation envs with.

rl-zoo3's own ``--vec-env`` knows SB3's ``dummy`` and ``subproc``; here ``subproc`` is
:class:`sb3_branching.common.vec_env.SubprocVecEnv` (its ``close()`` survives dead workers) and ``ray`` is
:class:`~sb3_branching.common.vec_env.ray_vec_env.RayVecEnv` (envs in Ray actors, on a cluster). The class reaches rl-zoo3
through ``ExperimentManager.default_vec_env_cls``, the class attribute rl-zoo3 reads for custom VecEnv classes (its
``train`` and ``enjoy`` both honour it); :func:`zoo_vec_env` sets it for one run and restores it.

RayVecEnv's arguments come from the hyperparameter entry's ``ray_vec_env_kwargs`` (a mapping, or rl-zoo3's
``"dict(...)"`` string; ignored without ``--vec-env ray``, so MineRL entries can carry their resource hints), then
``--ray-kwargs KEY:VALUE ...``, ``--envs-per-actor N``, ``--ray-address ADDRESS`` (else ``RAY_ADDRESS``, a running
``ray start`` cluster, or a local one) and ``--ray-connect-timeout SECONDS``. Before anything is created, Ray must import,
the actor options pass Ray's own check, and a cluster must answer at the address within the connect timeout.
"""

from __future__ import annotations

import argparse
import inspect
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import gymnasium as gym
from stable_baselines3.common.vec_env import VecEnv

from sb3_branching.common.vec_env import SubprocVecEnv
from sb3_branching.common.vec_env.ray_runtime import check_reachable, require_ray
from sb3_branching.common.vec_env.ray_vec_env import RayVecEnv, check_arguments
from sb3_branching.zoo.registry import RAY_ENTRY_KEY, CLIError, parse_literal

__all__ = [
    "RAY_ENTRY_KEY",
    "VEC_ENV_CHOICES",
    "VecEnvChoice",
    "add_vec_env_flags",
    "drop_option",
    "vec_env_choice",
    "zoo_train_arguments",
    "zoo_vec_env",
]

VEC_ENV_CHOICES = ("dummy", "subproc", "ray")
_RAY_FLAGS = ("--envs-per-actor", "--ray-address", "--ray-kwargs", "--ray-connect-timeout")
#: seconds a Ray cluster gets to answer at the address (RayVecEnv's connect_timeout)
CONNECT_TIMEOUT = 60.0


def add_vec_env_flags(parser: argparse.ArgumentParser) -> None:
    """
    Add ``--vec-env``, ``--n-envs``, ``--envs-per-actor``, ``--ray-address``, ``--ray-kwargs`` and
    ``--ray-connect-timeout`` to ``parser``.

    :param parser: train's own parser
    """
    add = parser.add_argument
    add("--vec-env", choices=VEC_ENV_CHOICES, default=None, help="dummy (default), subproc or ray")
    add("--n-envs", type=int, default=None, metavar="N", help="number of envs (the entry's n_envs)")
    add("--envs-per-actor", type=int, default=None, metavar="N", help="--vec-env ray: envs stepped by each actor")
    add("--ray-address", default=None, metavar="ADDRESS", help="--vec-env ray: the cluster (default: RAY_ADDRESS)")
    add("--ray-kwargs", nargs="+", default=None, metavar="KEY:VALUE", help="--vec-env ray: RayVecEnv arguments")
    add(
        "--ray-connect-timeout",
        type=float,
        default=None,
        metavar="SECONDS",
        help=f"--vec-env ray: seconds the cluster gets to answer (default {CONNECT_TIMEOUT:g})",
    )


def _ray_parameters() -> list[str]:
    return [name for name in inspect.signature(RayVecEnv.__init__).parameters if name not in ("self", "env_fns")]


def _ray_kwargs(flags: argparse.Namespace, entry: dict[str, Any], source: str) -> dict[str, Any]:
    """RayVecEnv's arguments: the entry's, then ``--ray-kwargs``, ``--envs-per-actor``, ``--ray-address``; checked."""
    kwargs: dict[str, Any] = {}
    raw = entry.get(RAY_ENTRY_KEY)
    if isinstance(raw, str):
        try:
            raw = parse_literal(raw)
        except (SyntaxError, ValueError):
            raise CLIError(f"{source}: {RAY_ENTRY_KEY} {raw!r} is not a dict of literals") from None
    if raw is not None and not isinstance(raw, dict):
        raise CLIError(f"{source}: {RAY_ENTRY_KEY} must be a mapping of RayVecEnv arguments, got {raw!r}")
    items: list[tuple[str, Any, str]] = [(str(k), v, f"{source}: {RAY_ENTRY_KEY}") for k, v in (raw or {}).items()]
    for item in flags.ray_kwargs or []:
        key, sep, text = item.partition(":")
        try:
            if not sep or not key:
                raise ValueError("no ':'")
            items.append((key, parse_literal(text), f"--ray-kwargs {item}"))
        except (SyntaxError, ValueError):
            raise CLIError(f"--ray-kwargs {item}: expected KEY:VALUE with a Python literal (e.g. envs_per_actor:4)") from None
    if flags.envs_per_actor is not None:
        items.append(("envs_per_actor", flags.envs_per_actor, "--envs-per-actor"))
    if flags.ray_address is not None:
        items.append(("address", flags.ray_address, "--ray-address"))
    if flags.ray_connect_timeout is not None:
        items.append(("connect_timeout", flags.ray_connect_timeout, "--ray-connect-timeout"))
    valid = _ray_parameters()
    for key, value, where in items:
        if key not in valid:
            raise CLIError(f"{where}: RayVecEnv has no argument {key!r}; valid: {', '.join(valid)}")
        if key == "address" and not (value is None or isinstance(value, str)):
            raise CLIError(f"{where}: address must be a string such as 'auto' or 'host:port', got {value!r}")
        try:
            if key != "address":
                check_arguments(**{key: value})
        except ValueError as exc:
            raise CLIError(f"{where}: {exc}") from None
        kwargs[key] = value
    return kwargs


class VecEnvChoice:
    """
    What ``--vec-env`` and its companion flags select.

    :param kind: ``dummy``, ``subproc`` or ``ray``
    :param ray_kwargs: RayVecEnv's arguments (``kind == "ray"``)
    """

    def __init__(self, kind: str, ray_kwargs: dict[str, Any] | None = None):
        self.kind = kind
        self.ray_kwargs = dict(ray_kwargs or {})

    def vec_env_class(self) -> type[VecEnv] | None:
        """:return: the class for ``ExperimentManager.default_vec_env_cls`` (``None``: rl-zoo3's DummyVecEnv)"""
        if self.kind == "subproc":
            return SubprocVecEnv
        if self.kind != "ray":
            return None
        defaults = dict(self.ray_kwargs)

        class ConfiguredRayVecEnv(RayVecEnv):
            """RayVecEnv with this run's arguments (rl-zoo3 calls the class with the env factories only)."""

            def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], **kwargs: Any):
                super().__init__(env_fns, **{**defaults, **kwargs})
                where = defaults.get("address") or "RAY_ADDRESS / the running cluster / a local one"
                print(f"RayVecEnv: {len(self.actors)} actors x {self.envs_per_actor} envs ({self.num_envs} envs; {where})")

        return ConfiguredRayVecEnv


def vec_env_choice(
    flags: argparse.Namespace,
    entry: dict[str, Any],
    source: str,
    params: dict[str, str] | None = None,
    check_cluster: bool = True,
) -> VecEnvChoice:
    """
    Read the ``--vec-env`` flags (and the entry's :data:`RAY_ENTRY_KEY`, which is removed from ``entry``).

    :param flags: train's parsed flags (:func:`add_vec_env_flags`)
    :param entry: the hyperparameter entry (``{}`` for a non-YAML ``-conf``)
    :param source: where the entry comes from, for the messages
    :param params: the ``-params`` items (key -> item as typed)
    :param check_cluster: for ``--vec-env ray``, check that Ray imports and a cluster answers (``False``: the
        arguments only)
    :return: the choice
    :raises CLIError: for a Ray flag without ``--vec-env ray``, a bad ``--n-envs`` (or one next to ``-params n_envs``),
        ``-params ray_vec_env_kwargs``, an unknown RayVecEnv argument or a bad value (naming it); for ``--vec-env ray``
        without Ray installed, or without a cluster answering at the address within ``connect_timeout``
    """
    params = params or {}
    kind = flags.vec_env or "dummy"
    if RAY_ENTRY_KEY in params:
        raise CLIError(f"-params {params[RAY_ENTRY_KEY]}: pass RayVecEnv arguments with --ray-kwargs KEY:VALUE")
    if flags.n_envs is not None and flags.n_envs < 1:
        raise CLIError(f"--n-envs must be >= 1, got {flags.n_envs}")
    if flags.n_envs is not None and "n_envs" in params:
        raise CLIError(f"--n-envs {flags.n_envs} and -params {params['n_envs']}: give one of them")
    given = [name for name in _RAY_FLAGS if getattr(flags, name[2:].replace("-", "_")) is not None]
    if given and kind != "ray":
        raise CLIError(f"{', '.join(given)}: only with --vec-env ray (got --vec-env {kind})")
    ray_kwargs = _ray_kwargs(flags, entry, source) if kind == "ray" else {}
    entry.pop(RAY_ENTRY_KEY, None)
    if kind == "ray" and check_cluster:
        _check_cluster(ray_kwargs)
    return VecEnvChoice(kind, ray_kwargs)


def _check_cluster(ray_kwargs: dict[str, Any]) -> None:
    """
    Check that Ray imports and that a cluster answers at the run's address within its connect timeout.

    :param ray_kwargs: RayVecEnv's arguments (``connect_timeout`` set to :data:`CONNECT_TIMEOUT` if missing)
    :raises CLIError: naming what is missing or the address that did not answer
    """
    try:
        require_ray()
    except ImportError as exc:
        raise CLIError(f"--vec-env ray: {exc}") from None
    ray_kwargs.setdefault("connect_timeout", CONNECT_TIMEOUT)
    try:
        check_reachable(ray_kwargs.get("address"), ray_kwargs["connect_timeout"])
    except ConnectionError as exc:
        raise CLIError(f"--vec-env ray: {exc} (--ray-address, RAY_ADDRESS; --ray-connect-timeout)") from None


@contextmanager
def zoo_vec_env(choice: VecEnvChoice) -> Iterator[None]:
    """
    Let rl-zoo3's ``ExperimentManager`` build its envs with ``choice``'s class, for the duration of the block.

    :param choice: what ``--vec-env`` selected
    """
    from rl_zoo3.exp_manager import ExperimentManager

    saved = ExperimentManager.default_vec_env_cls
    cls = choice.vec_env_class()
    if cls is not None:
        ExperimentManager.default_vec_env_cls = cls
    try:
        yield
    finally:
        ExperimentManager.default_vec_env_cls = saved


def zoo_train_arguments(forwarded: list[str], flags: argparse.Namespace, params: dict[str, str], kind: str) -> list[str]:
    """
    rl-zoo3's train arguments for ``--n-envs`` (an ``n_envs`` item of ``-params``) and ``--vec-env``.

    :param forwarded: the arguments handed to rl-zoo3 so far
    :param flags: train's parsed flags (:func:`add_vec_env_flags`)
    :param params: the ``-params`` items (key -> item as typed)
    :param kind: the ``--vec-env`` choice
    :return: the arguments to hand to rl-zoo3
    """
    if flags.n_envs is not None:
        forwarded = drop_option(forwarded, ("-params", "--hyperparams"), nargs=True)
        forwarded += ["-params", *params.values(), f"n_envs:{flags.n_envs}"]
    if kind == "ray":  # the actors' working directory may differ: their Monitor files need an absolute path
        log_folder = _zoo_log_folder(forwarded)
        return drop_option(forwarded, ("-f", "--log-folder")) + ["-f", os.path.abspath(log_folder)]
    if flags.vec_env is not None:
        return forwarded + ["--vec-env", flags.vec_env]  # rl-zoo3's own flag (its args.yml records it)
    return forwarded


def drop_option(argv: list[str], names: tuple[str, ...], nargs: bool = False) -> list[str]:
    """
    :param argv: command-line arguments
    :param names: an option's spellings (``-f``, ``--log-folder``)
    :param nargs: the option takes several values (all up to the next option are dropped)
    :return: ``argv`` without the option and its value(s)
    """
    out, dropping = [], False
    for arg in argv:
        if dropping:
            if nargs and arg.startswith("-"):
                dropping = False  # the next option: kept
            else:
                dropping = nargs
                continue
        if arg in names:
            dropping = True
            continue
        if any(arg.startswith(n + "=") for n in names):
            continue
        out.append(arg)
    return out


def _zoo_log_folder(argv: Sequence[str]) -> str:
    """rl-zoo3's ``-f``/``--log-folder`` in ``argv`` (its default: ``logs``)."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("-f", "--log-folder", default="logs")
    return parser.parse_known_args(list(argv))[0].log_folder
