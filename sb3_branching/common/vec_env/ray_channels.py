"""
The channels :class:`~sb3_branching.common.vec_env.ray_vec_env.RayVecEnv` talks to its actors
(:class:`~sb3_branching.common.vec_env.ray_actor.EnvHost`) through, and the authenticated connection they use.

A channel carries one command at a time to a host and brings back its outcome:

* :class:`SocketChannel` (the default): the actor opens a TCP connection back to the learner's :class:`Rendezvous`
  (authenticated with a random key, as ``multiprocessing`` does) and serves commands on it; Ray only places, watches
  and kills the actor. A step costs about what a ``SubprocVecEnv`` pipe costs.
* :class:`RayChannel`: each command is a Ray actor call (about a millisecond more per actor and step; works where
  the actors cannot reach the learner, e.g. through Ray Client).
* :class:`LostChannel`: the channel of an actor killed between steps; every call fails, so it is replaced next.

Outcomes are ``("ok", value)``, ``("failed", cause)`` (the actor died or did not answer in time) or
``("env error", exception)`` (the env raised). ``ray`` is imported only inside the functions that need it.
"""

from __future__ import annotations

import os
import re
import secrets
import socket
import struct
import threading
import time
from multiprocessing.connection import Connection, answer_challenge, deliver_challenge
from typing import Any

from sb3_branching.common.vec_env.restart import EnvTimeoutError

__all__ = [
    "ENV_ERROR",
    "FAILED",
    "HANDSHAKE_TIMEOUT",
    "OK",
    "LostChannel",
    "RayChannel",
    "Rendezvous",
    "SocketChannel",
    "authenticated",
    "describe",
]

OK, FAILED, ENV_ERROR = "ok", "failed", "env error"
#: seconds between checks that an actor we wait for is still alive
_WATCH_INTERVAL = 1.0
#: seconds a connecting peer gets for the authentication handshake
HANDSHAKE_TIMEOUT = 30.0


def describe(exc: BaseException) -> str:
    """``"Type: message"`` without the terminal colours of Ray's messages."""
    return f"{type(exc).__name__}: " + re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()


# --- the connection ---------------------------------------------------------------------------------------------
def _tune(sock: socket.socket) -> None:
    """No Nagle delay (a step's reply is often two writes); a receive timeout for the handshake."""
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", int(HANDSHAKE_TIMEOUT), 0))


def authenticated(sock: socket.socket, authkey: bytes, server: bool) -> Connection:
    """A ``Connection`` over ``sock`` once both sides proved they know ``authkey`` (nothing is unpickled before)."""
    sock.settimeout(None)  # blocking: Connection reads the descriptor directly
    _tune(sock)
    conn = Connection(sock.detach())
    if server:
        deliver_challenge(conn, authkey)
        answer_challenge(conn, authkey)
    else:
        answer_challenge(conn, authkey)
        deliver_challenge(conn, authkey)
    blocking = socket.socket(fileno=os.dup(conn.fileno()))
    blocking.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", 0, 0))  # no timeout from now on
    blocking.close()
    return conn


# --- the learner's side: outcomes of calls ------------------------------------------------------------------------
def _timed_out(what: str, limit: float | None) -> EnvTimeoutError:
    return EnvTimeoutError(f"{what} did not return within {limit} s" if limit is not None else f"{what} did not return")


def _ray_outcome(ref: Any, timeout: float | None, what: str, limit: float | None = None) -> tuple[str, Any]:
    """The outcome of a Ray call, waiting at most ``timeout`` seconds (``limit``: the timeout named on expiry)."""
    import ray
    from ray.exceptions import GetTimeoutError, RayActorError, RayTaskError

    try:
        return OK, ray.get(ref, timeout=timeout)
    except GetTimeoutError:
        return FAILED, _timed_out(what, limit)
    except RayActorError as exc:
        return FAILED, exc
    except RayTaskError as exc:
        return ENV_ERROR, exc.as_instanceof_cause()


def _remaining(deadline: float | None) -> float | None:
    return None if deadline is None else max(0.0, deadline - time.monotonic())


class RayChannel:
    """
    Commands as Ray actor calls.

    :param handle: the actor
    """

    def __init__(self, handle: Any):
        self.handle = handle
        self._ref: Any = None
        self._what = ""

    def call(self, command: str, *args: Any) -> None:
        self._what = command
        self._ref = getattr(self.handle, command).remote(*args)

    def result(self, deadline: float | None, limit: float | None = None) -> tuple[str, Any]:
        """The outcome of the last call, waiting until ``deadline`` (``limit``: the timeout it stands for)."""
        return _ray_outcome(self._ref, _remaining(deadline), self._what, limit)

    def shutdown(self) -> None:
        """Nothing to release (the actor is killed by its owner)."""


class SocketChannel:
    """
    Commands over the TCP connection an actor opened back to the learner (:meth:`EnvHost.serve`).

    :param conn: the authenticated connection
    :param serve_ref: the actor's ``serve`` call (it fails when the actor dies, even where the connection hangs)
    """

    def __init__(self, conn: Connection, serve_ref: Any):
        self.conn = conn
        self.serve_ref = serve_ref
        self._broken: BaseException | None = None
        self._what = ""

    def _actor_error(self, fallback: BaseException) -> BaseException:
        """Ray's account of the actor's end (``ActorDiedError``...) when it has one within a moment, else ``fallback``."""
        outcome = _ray_outcome(self.serve_ref, _WATCH_INTERVAL, "serve")
        return outcome[1] if outcome[0] != OK else fallback

    def call(self, command: str, *args: Any) -> None:
        self._what = command
        try:
            self.conn.send((command, args))
        except (OSError, EOFError) as exc:
            self._broken = self._actor_error(ConnectionError(f"the connection to the actor broke: {exc!r}"))

    def result(self, deadline: float | None, limit: float | None = None) -> tuple[str, Any]:
        """The outcome of the last call, waiting until ``deadline`` (``limit``: the timeout it stands for)."""
        import ray

        if self._broken is not None:
            cause, self._broken = self._broken, None
            return FAILED, cause
        while True:
            remaining = _remaining(deadline)
            wait = _WATCH_INTERVAL if remaining is None else min(remaining, _WATCH_INTERVAL)
            try:
                if self.conn.poll(wait):
                    status, value = self.conn.recv()
                    return status, value
            except (EOFError, OSError) as exc:
                return FAILED, self._actor_error(ConnectionError(f"the actor closed its connection: {exc!r}"))
            ready, _ = ray.wait([self.serve_ref], timeout=0)
            if ready:  # the actor is gone (its node lost) while the connection looks open
                return FAILED, self._actor_error(ConnectionError("the actor ended"))
            if remaining is not None and remaining <= wait:
                return FAILED, _timed_out(self._what, limit)

    def shutdown(self) -> None:
        """Close the connection."""
        self.conn.close()


class LostChannel:
    """
    The channel of an actor that was killed between steps (a hung ``env_method``, say): every call fails with the
    cause, so the next ``step`` or ``reset`` replaces the actor (no late reply of the hung call is ever read).

    :param cause: why the actor was killed
    """

    def __init__(self, cause: BaseException):
        self.cause = cause

    def call(self, command: str, *args: Any) -> None:
        """Nothing is sent."""

    def result(self, deadline: float | None, limit: float | None = None) -> tuple[str, Any]:
        return FAILED, self.cause

    def shutdown(self) -> None:
        """Nothing to release."""


class Rendezvous:
    """
    Where the actors of a :class:`SocketChannel` connect: a TCP server on this node's Ray address, an authentication
    key, and the connections that arrived, by the token each actor sends first.

    A background thread accepts the connections and each one's handshake runs on a thread of its own (with a
    deadline of ``HANDSHAKE_TIMEOUT`` seconds), so a peer that connects and stays silent delays no actor's start;
    a peer without the key is dropped.

    :param host: the address to listen on (this node's Ray IP)
    """

    def __init__(self, host: str):
        self.server = socket.create_server((host, 0))
        self.address: tuple[str, int] = (host, self.server.getsockname()[1])
        self.authkey = secrets.token_bytes(32)
        self._arrived: dict[str, Connection] = {}
        self._changed = threading.Condition()
        self._closed = False
        self._acceptor = threading.Thread(target=self._accept, name="RayVecEnv-rendezvous", daemon=True)
        self._acceptor.start()

    @staticmethod
    def token() -> str:
        return secrets.token_hex(8)

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self.server.accept()
            except OSError:  # the server was closed
                return
            threading.Thread(target=self._handshake, args=(sock,), name="RayVecEnv-handshake", daemon=True).start()

    def _handshake(self, sock: socket.socket) -> None:
        conn: Connection | None = None
        try:
            conn = authenticated(sock, self.authkey, server=True)
            arrived = str(conn.recv())
        except Exception:  # not one of ours, silent past the deadline, or it gave up: drop it
            (sock if conn is None else conn).close()
            return
        with self._changed:
            if self._closed:
                conn.close()
                return
            self._arrived[arrived] = conn
            self._changed.notify_all()

    def connection(self, token: str, serve_ref: Any, deadline: float | None, limit: float | None) -> tuple[str, Any]:
        """Wait for the actor that was given ``token``: ``("ok", SocketChannel)`` or ``("failed", cause)``."""
        import ray

        while True:
            with self._changed:
                if token in self._arrived:
                    return OK, SocketChannel(self._arrived.pop(token), serve_ref)
            ready, _ = ray.wait([serve_ref], timeout=0)
            if ready:  # it ended before connecting: its envs failed to build, or it died
                outcome = _ray_outcome(serve_ref, 0, "start")
                return FAILED, outcome[1] if outcome[0] != OK else ConnectionError("the actor never connected")
            remaining = _remaining(deadline)
            if remaining is not None and remaining <= 0:
                return FAILED, _timed_out("start", limit)
            with self._changed:
                if token not in self._arrived:
                    self._changed.wait(_WATCH_INTERVAL if remaining is None else min(remaining, _WATCH_INTERVAL))

    def close(self) -> None:
        try:
            self.server.shutdown(socket.SHUT_RDWR)  # wakes the accepting thread
        except OSError:
            pass
        self.server.close()
        with self._changed:
            self._closed = True
            for conn in self._arrived.values():
                conn.close()
            self._arrived.clear()
