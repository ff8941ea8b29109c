"""
What :class:`~sb3_branching.common.vec_env.ray_vec_env.RayVecEnv` needs of Ray before its first actor: its arguments
checked (the actor options by Ray's own rules), Ray installed, a cluster answering at the address within a deadline
(``ray.init`` itself retries a refused or silent address for many minutes), and the connection RayVecEnvs opened
themselves.

``ray`` is imported only inside the functions that need it.
"""

from __future__ import annotations

import socket
import time
from typing import Any

import numpy as np

__all__ = [
    "RAY_MISSING",
    "TRANSPORTS",
    "RayRuntime",
    "check_actor_options",
    "check_arguments",
    "check_reachable",
    "require_ray",
]

#: how the learner talks to the actors: a TCP connection each actor opens back to it, or Ray actor calls
TRANSPORTS = ("socket", "ray")
#: Ray actor options that :class:`RayVecEnv` manages itself (it replaces failed actors with fresh ones)
_RESERVED_OPTIONS = ("max_restarts", "max_task_retries")
#: what to do where Ray is not installed
RAY_MISSING = "RayVecEnv needs Ray: pip install 'sb3-branching[ray]' (ray==2.60.*)"
#: the HTTP/2 client preface and an empty SETTINGS frame: a gRPC server (Ray's GCS, a Ray Client server) answers
#: with a SETTINGS frame of its own
_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
_SETTINGS = 0x04
#: seconds between tries at an address that refuses connections
_RETRY_INTERVAL = 0.5


def require_ray() -> None:
    """:raises ImportError: (:data:`RAY_MISSING`) where ``import ray`` fails"""
    try:
        import ray  # noqa: F401
    except ImportError as exc:
        raise ImportError(RAY_MISSING) from exc


def check_arguments(
    envs_per_actor: int = 1,
    actor_options: dict[str, Any] | None = None,
    max_restarts: int = 3,
    step_timeout: float | None = None,
    reset_timeout: float | None = None,
    close_timeout: float = 10.0,
    transport: str = "socket",
    start_timeout: float | None = 300.0,
    call_timeout: float | None = 60.0,
    connect_timeout: float | None = 60.0,
) -> None:
    """
    Check :class:`RayVecEnv`'s arguments (the CLI calls it before anything is created); ``actor_options`` get Ray's
    own check of the keys and types ``.options()`` accepts, where Ray is installed.

    :raises ValueError: naming the argument and the value
    """
    if transport not in TRANSPORTS:
        raise ValueError(f"transport must be one of {list(TRANSPORTS)}, got {transport!r}")
    if isinstance(envs_per_actor, bool) or not isinstance(envs_per_actor, (int, np.integer)) or envs_per_actor < 1:
        raise ValueError(f"envs_per_actor must be an integer >= 1, got {envs_per_actor!r}")
    if isinstance(max_restarts, bool) or not isinstance(max_restarts, (int, np.integer)) or max_restarts < 0:
        raise ValueError(f"max_restarts must be an integer >= 0, got {max_restarts!r}")
    timeouts = {
        "step_timeout": step_timeout,
        "reset_timeout": reset_timeout,
        "start_timeout": start_timeout,
        "call_timeout": call_timeout,
        "connect_timeout": connect_timeout,
    }
    for name, value in timeouts.items():
        if value is not None and (isinstance(value, bool) or not (isinstance(value, (int, float)) and value > 0)):
            raise ValueError(f"{name} must be a positive number of seconds or None, got {value!r}")
    if not (isinstance(close_timeout, (int, float)) and close_timeout >= 0):
        raise ValueError(f"close_timeout must be >= 0 seconds, got {close_timeout!r}")
    if actor_options is not None:
        if not isinstance(actor_options, dict):
            raise ValueError(f"actor_options must be a dict of Ray actor options, got {actor_options!r}")
        reserved = sorted(set(actor_options) & set(_RESERVED_OPTIONS))
        if reserved:
            raise ValueError(
                f"actor_options {reserved}: RayVecEnv replaces failed actors itself; use its max_restarts argument"
            )
        check_actor_options(actor_options)


# --- observations ---------------------------------------------------------------------------------------------


def check_actor_options(actor_options: dict[str, Any]) -> None:
    """
    Ray's own check of actor options (the keys and types ``ActorClass.options()`` accepts), where Ray is installed.

    :param actor_options: the options
    :raises ValueError: naming the option and what Ray expects
    """
    try:
        from ray._common.ray_option_utils import validate_actor_options
    except ImportError:  # no Ray (RayVecEnv says so when one is created) or another layout: Ray checks them later
        return
    try:
        validate_actor_options(actor_options, in_options=True)
    except (TypeError, ValueError) as exc:
        message = " ".join(str(exc).split())
        raise ValueError(f"actor_options {actor_options!r}: {message}") from None


def _cluster_address(address: str | None) -> str | None:
    """The ``host:port`` ``ray.init(address=address)`` connects to (``None``: it starts a local cluster)."""
    from ray._private.services import canonicalize_bootstrap_address

    if address is not None and address.startswith("ray://"):
        return address[len("ray://") :]
    return canonicalize_bootstrap_address(address)  # type: ignore[arg-type]  # None: RAY_ADDRESS or a local one


def _answers(host: str, port: int, timeout: float) -> str | None:
    """``None`` where a gRPC server at ``host:port`` answers the HTTP/2 preface within ``timeout``, else why not."""
    try:
        sock = socket.create_connection((host, port), timeout=max(timeout, 0.01))
    except TimeoutError:
        return "no connection"
    except OSError as exc:
        return exc.strerror or repr(exc)
    with sock:
        try:
            sock.sendall(_HTTP2_PREFACE)
            header = sock.recv(9)
        except TimeoutError:
            return "it accepted the connection, but nothing answered"
        except OSError as exc:
            return exc.strerror or repr(exc)
    if len(header) < 4 or header[3] != _SETTINGS:
        return "it accepted the connection, but does not speak gRPC"
    return None


def check_reachable(address: str | None, timeout: float | None) -> None:
    """
    Check, within ``timeout`` seconds, that a Ray cluster answers where ``ray.init(address=address)`` would connect
    (``RAY_ADDRESS``, the cluster ``ray start`` started on this machine, or ``address``); nothing to check where it
    would start a local cluster. A refused connection is retried until the deadline (a head may be starting).

    :param address: ``None``, ``"auto"``, ``"host:port"`` or ``"ray://host:port"``
    :param timeout: seconds (``None``: no check)
    :raises ConnectionError: naming the address, the timeout and the last reason
    """
    if timeout is None:
        return
    try:
        target = _cluster_address(address)
    except (ConnectionError, ValueError) as exc:  # "auto" without a running cluster, a malformed address
        raise ConnectionError(f"Ray address {address!r}: {' '.join(str(exc).split())}") from None
    if target is None:
        return
    host, _, port = target.rpartition(":")
    if not port.isdigit():
        raise ConnectionError(f"Ray address {target!r}: expected host:port")
    deadline = time.monotonic() + timeout
    while True:
        reason = _answers(host.strip("[]"), int(port), deadline - time.monotonic())
        if reason is None:
            return
        if time.monotonic() + _RETRY_INTERVAL >= deadline:
            raise ConnectionError(f"no Ray cluster answered at {target} within {timeout} s ({reason})")
        time.sleep(_RETRY_INTERVAL)


class RayRuntime:
    """The Ray connection RayVecEnvs opened themselves: shut down when the last of them closes."""

    owned = False
    users = 0

    @classmethod
    def acquire(cls, address: str | None, connect_timeout: float | None) -> bool:
        """
        Connect (:func:`check_reachable` first) unless Ray is initialised in this process.

        :return: whether the connection is this class's
        """
        import ray

        if not ray.is_initialized():
            check_reachable(address, connect_timeout)
            ray.init(address=address)
            cls.owned, cls.users = True, 0
        if cls.owned:
            cls.users += 1
        return cls.owned

    @classmethod
    def release(cls) -> None:
        import ray

        cls.users -= 1
        if cls.users <= 0 and cls.owned:
            cls.owned, cls.users = False, 0
            ray.shutdown()
