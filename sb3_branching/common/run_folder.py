"""
A training run's folder, owned and read safely: one process trains in it at a time (:func:`lock_run_folder`), the
paths a checkpoint names stay inside it (:func:`confined_path`), and the YAML files rl-zoo3 writes into it
(``config.yml``, ``args.yml``) are read without building Python objects (:func:`zoo_yaml_loader`).

**The lock** is an exclusive ``flock`` on ``<run>/train.lock`` (which holds the holder's pid), taken by ``train``
once rl-zoo3 created the folder and by ``train --resume`` before it changes anything. The operating system releases
it when the process ends, however it ends, so a killed holder never blocks the next resume. The file is removed when
the holder releases the lock (a SIGKILLed holder leaves it, unlocked).

**The YAML files.** rl-zoo3 dumps its ``OrderedDict`` of the run's flags and hyperparameters with ``yaml.dump``
(``!!python/object/apply:collections.OrderedDict``) and reads them back with ``yaml.UnsafeLoader``, which runs any
``!!python/object/apply:`` tag a crafted run folder holds. :func:`zoo_yaml_loader` is a ``yaml.SafeLoader`` that reads
the ``OrderedDict`` as a dict and ``!!python/tuple`` as a tuple, and refuses every other ``!!python/`` tag (or, not
strict, reads its plain value). The model zips, replay buffers and ``VecNormalize`` statistics of a run folder are
pickles all the same: play or resume only run folders you trust.
"""

from __future__ import annotations

import errno
import fcntl
import os
from typing import Any

__all__ = [
    "LOCK_FILE",
    "RunFileError",
    "RunFolderBusyError",
    "RunFolderLock",
    "confined_path",
    "load_zoo_yaml",
    "lock_run_folder",
    "unlock_run_folder",
    "zoo_yaml_loader",
]

#: the lock file of a run folder being trained
LOCK_FILE = "train.lock"
#: the ``!!python/`` tags rl-zoo3's ``yaml.dump`` writes (read as a dict and a tuple; nothing is imported)
_ZOO_TAGS = ("object/apply:collections.OrderedDict", "tuple")


class RunFileError(ValueError):
    """A run folder's file that cannot be read as what it should be (the message names the file)."""


class RunFolderBusyError(RuntimeError):
    """Another process trains in the run folder (the message names the folder and the holder's pid)."""


# --- the lock -------------------------------------------------------------------------------------------------------
class RunFolderLock:
    """
    The exclusive lock of one run folder (module docstring).

    :param folder: the run folder (it must exist)
    """

    def __init__(self, folder: str):
        self.folder = folder
        self.path = os.path.join(folder, LOCK_FILE)
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        """:return: whether this object holds the lock"""
        return self._fd is not None

    def acquire(self) -> None:
        """
        Take the lock without waiting.

        :raises RunFolderBusyError: when another process holds it (naming its pid)
        :raises OSError: when the lock file cannot be created or opened (a read-only folder, ...)
        """
        while self._fd is None:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno not in (errno.EAGAIN, errno.EACCES):
                    raise
                raise RunFolderBusyError(
                    f"the run folder is being trained by process {self._holder()} (it holds {self.path}); wait for "
                    "it to end, or stop it"
                ) from None
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # its holder removed the file while we opened it: lock the new one
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            self._fd = fd

    def _holder(self) -> str:
        try:
            with open(self.path) as fh:
                return fh.read().strip() or "?"
        except OSError:
            return "?"

    def release(self) -> None:
        """Release the lock and remove its file (nothing when it is not held)."""
        if self._fd is None:
            return
        try:
            os.unlink(self.path)  # before the unlock: a process waiting on this file then retries on a new one
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None


_HELD: dict[str, RunFolderLock] = {}


def lock_run_folder(folder: str) -> RunFolderLock:
    """
    Lock ``folder`` for this process (a second call for the same folder returns the lock it holds).

    :param folder: the run folder
    :return: the lock (released by :func:`unlock_run_folder`, or by the OS when the process ends)
    :raises RunFolderBusyError: when another process holds it
    :raises OSError: when the lock file cannot be created (a read-only folder, ...)
    """
    key = os.path.realpath(folder)
    lock = _HELD.get(key)
    if lock is None or not lock.held:
        lock = RunFolderLock(folder)
        lock.acquire()
        _HELD[key] = lock
    return lock


def unlock_run_folder(folder: str) -> None:
    """
    Release this process' lock of ``folder`` (nothing when it holds none).

    :param folder: the run folder
    """
    lock = _HELD.pop(os.path.realpath(folder), None)
    if lock is not None:
        lock.release()


# --- paths ----------------------------------------------------------------------------------------------------------
def confined_path(folder: str, relative: Any, what: str) -> str:
    """
    A path read from a file of ``folder`` (a checkpoint's model, ...), checked to stay inside it.

    :param folder: the run folder
    :param relative: the path as read
    :param what: the file and key it was read from, for the message (``".../checkpoint.json: 'zip'"``)
    :return: ``folder`` joined with it
    :raises RunFileError: for a path that is not a relative one inside the folder: absolute, with ``..``, or leading
        out of it through a symbolic link
    """
    if not isinstance(relative, str) or not relative:
        raise RunFileError(f"{what}: expected a path relative to the run folder, got {relative!r}")
    parts = relative.replace("\\", "/").split("/")
    if os.path.isabs(relative) or ".." in parts:
        raise RunFileError(f"{what}: {relative!r} leads out of the run folder (expected a relative path inside it)")
    path = os.path.join(folder, relative)
    root = os.path.realpath(folder)
    if os.path.commonpath([root, os.path.realpath(path)]) != root:
        raise RunFileError(f"{what}: {relative!r} leads out of the run folder through a symbolic link")
    return path


# --- rl-zoo3's YAML files -------------------------------------------------------------------------------------------
def zoo_yaml_loader(strict: bool = True) -> type:
    """
    A safe YAML loader for the files rl-zoo3 writes (module docstring): ``OrderedDict`` (a list of pairs) becomes a
    dict, ``!!python/tuple`` a tuple. Nothing is imported or executed, whatever the file holds.

    :param strict: refuse any other ``!!python/`` tag (a ``yaml.constructor.ConstructorError`` naming it and its
        line); not strict: read its plain value (the mapping, sequence or scalar under the tag)
    :return: the loader class (for ``yaml.load(stream, Loader=...)``)
    """
    import yaml

    class ZooLoader(yaml.SafeLoader):
        pass

    def construct(loader: yaml.SafeLoader, suffix: str, node: yaml.Node) -> Any:
        if strict and suffix not in _ZOO_TAGS:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"the tag !!python/{suffix} is not one rl-zoo3 writes (a run folder's YAML is read without building "
                "Python objects)",
                node.start_mark,
            )
        if isinstance(node, yaml.MappingNode):
            return loader.construct_mapping(node, deep=True)
        if isinstance(node, yaml.SequenceNode):
            items = loader.construct_sequence(node, deep=True)
            if suffix.endswith("OrderedDict") and len(items) == 1 and isinstance(items[0], list):
                return {key: value for key, value in items[0]}
            return tuple(items) if suffix == "tuple" else items
        return loader.construct_scalar(node)  # type: ignore[arg-type]

    ZooLoader.add_multi_constructor("tag:yaml.org,2002:python/", construct)
    return ZooLoader


def load_zoo_yaml(path: str) -> dict[str, Any]:
    """
    Read a YAML file rl-zoo3 wrote into a run folder (``config.yml``, ``args.yml``) with the strict
    :func:`zoo_yaml_loader`.

    :param path: the file
    :return: its mapping (an ``OrderedDict``'s pairs as a dict)
    :raises RunFileError: naming the file, for one that cannot be read, is no YAML, holds a tag rl-zoo3 does not
        write (``!!python/object/apply:os.system``, ...) or is not a mapping
    """
    import yaml

    try:
        with open(path, encoding="utf-8") as fh:
            data = yaml.load(fh, Loader=zoo_yaml_loader())
    except (OSError, UnicodeDecodeError) as exc:
        raise RunFileError(f"{path}: cannot be read ({exc})") from None
    except yaml.YAMLError as exc:
        raise RunFileError(f"{path}: {' '.join(str(exc).split())}") from None
    if isinstance(data, list) and all(isinstance(item, (list, tuple)) and len(item) == 2 for item in data):
        data = dict(data)
    if not isinstance(data, dict):
        raise RunFileError(f"{path}: expected a mapping of rl-zoo3's, got {type(data).__name__}")
    return data
