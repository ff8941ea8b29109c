"""
Checkpoints that survive a failed save, and model files that fail to load with one clear error.

SB3 writes ``model.save(path)``, ``save_replay_buffer(path)`` and ``VecNormalize.save(path)`` in place: a save that
fails mid-write (disk full, file-size limit, the process interrupted) leaves a truncated file where the previous
checkpoint was. Here every save by path goes to a temporary file in the destination's folder
(``.NAME.<random>.tmp``), which is flushed, ``fsync``-ed and renamed over the destination (:func:`os.replace`, atomic
on POSIX and Windows); a save that fails leaves the previous file as it was and removes the temporary file. Only a
process killed outright (``SIGKILL``, power loss) can leave a ``.NAME.*.tmp`` behind, never a damaged ``NAME``.
A save to a file object the caller opened is written to that object unchanged (its owner decides where it goes).

A model zip or replay buffer that cannot be loaded (empty or truncated file, a member missing, a bad CRC-32, a
``data`` member that is not SB3's JSON, a pickle that is not a replay buffer) raises :class:`ModelLoadError`, naming
the file and what is wrong, instead of SB3's ``"No data found in the saved file"``, ``KeyError: 'policy.optimizer'``
or ``"wasn't a zip-file"``. Those checks (:mod:`sb3_branching.common.model_zip`) never unpickle; SB3's ``load``
then does (cloudpickle, for the spaces, the policy class and the schedules), and so do ``load_replay_buffer`` and
``VecNormalize.load``: a pickle runs any code it holds, so these files are to be loaded only from trusted sources. A
zip whose pickles name a module that cannot be imported (renamed, not installed) raises :class:`ModelLoadError`
naming the module and the fields. Each zip saved here records the package version (``_sb3_branching_version``); a
load by another version warns, naming both.

:class:`AtomicSaveMixin` gives an SB3 algorithm both (``save``, ``load``, and ``get_vec_normalize_env`` whose
``save`` is atomic, which is what SB3's ``CheckpointCallback`` and rl-zoo3 call); :class:`OffPolicyAtomicSaveMixin`
adds ``save_replay_buffer``/``load_replay_buffer``. The files written are SB3's own: a zip saved by ``BPPO`` or by
the mixin on ``PPO`` loads with stock ``PPO.load``.
"""

from __future__ import annotations

import contextlib
import io
import os
import pathlib
import secrets
import warnings
from collections.abc import Iterable, Iterator
from typing import IO, TYPE_CHECKING, Any, ClassVar, TypeVar, cast

import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecNormalize

from sb3_branching.common.model_zip import (
    CORRUPT_ZIP_ERRORS,
    ModelLoadError,
    ZipContents,
    check_model_zip,
    inspect_model_zip,
    package_version,
    write_package_version,
)

if TYPE_CHECKING:  # the mixins' methods call the algorithm's (``super()``); at run time they are plain mixins
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    _AlgorithmBase = BaseAlgorithm
    _OffPolicyBase = OffPolicyAlgorithm
else:
    _AlgorithmBase = object
    _OffPolicyBase = object

__all__ = [
    "AtomicSaveMixin",
    "AtomicSaveVecNormalize",
    "ModelLoadError",
    "OffPolicyAtomicSaveMixin",
    "atomic_path",
    "atomic_write",
    "check_model_zip",
    "resolve_save_path",
]

SelfAtomicSave = TypeVar("SelfAtomicSave", bound="AtomicSaveMixin")
PathOrFile = str | os.PathLike[str] | io.BufferedIOBase


# --- writing --------------------------------------------------------------------------------------------------------
def _temporary_beside(target: str) -> str:
    """Create an empty, uniquely named file next to ``target`` (mode ``0o666`` less the umask, like ``open``)."""
    folder, name = os.path.split(target)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = os.path.join(folder, f".{name[:200]}.{secrets.token_hex(4)}.tmp")
        try:
            os.close(os.open(tmp, flags, 0o666))
        except FileExistsError:
            continue
        return tmp
    raise FileExistsError(f"could not create a temporary file beside {target}")


def _fsync(path: str, directory: bool = False) -> None:
    """Flush ``path``'s data (or a folder's entries) to the disk; folders that cannot be opened are skipped."""
    if directory and not hasattr(os, "O_DIRECTORY"):
        return  # Windows: folders cannot be opened, and a rename is durable once it returns
    flags = (os.O_RDONLY | os.O_DIRECTORY) if directory else (os.O_RDWR | getattr(os, "O_BINARY", 0))
    try:
        fd = os.open(path, flags)
    except OSError:
        if not directory:
            raise
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[str]:
    """
    Write a file all at once or not at all: the body writes to the temporary path yielded (a new empty file in the
    same folder as ``path``); when it returns, the file is ``fsync``-ed and renamed to ``path`` (:func:`os.replace`,
    replacing any file there). When the body raises (any exception, ``KeyboardInterrupt`` included), or the sync or
    rename fails, the temporary file is removed, ``path`` is left as it was, and the exception propagates.

    :param path: the destination (its folder must exist)
    :return: a context manager yielding the temporary path to write
    """
    target = os.path.abspath(os.fspath(path))
    tmp = _temporary_beside(target)
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync(os.path.dirname(target), directory=True)  # the rename itself


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str]) -> Iterator[io.BufferedWriter]:
    """
    :func:`atomic_path` with the temporary file opened for binary writing (closed before the rename).

    :param path: the destination (its folder must exist)
    :return: a context manager yielding the file to write
    """
    with atomic_path(path) as tmp, open(tmp, "wb") as file:
        yield file


def resolve_save_path(path: str | os.PathLike[str], suffix: str) -> pathlib.Path:
    """
    The file SB3's savers write for ``path`` (``stable_baselines3.common.save_util.open_path``): ``.<suffix>`` added
    to a name without suffix, ``_2`` appended to a name that is a folder (with a warning), missing parent folders
    created (with a warning).

    :param path: the path given to ``save``
    :param suffix: the default suffix, without the dot (``"zip"``, ``"pkl"``)
    :return: the destination
    """
    target = pathlib.Path(path)
    while True:
        if target.suffix == "" and suffix:
            target = pathlib.Path(f"{target}.{suffix}")
        if not target.is_dir():
            break
        warnings.warn(f"Path '{target}' is a folder. Will save instead to {target}_2")
        target = pathlib.Path(f"{target}_2")
    if not target.parent.exists():
        warnings.warn(f"Path '{target.parent}' does not exist. Will create it.")
        target.parent.mkdir(parents=True, exist_ok=True)
    return target


# --- reading --------------------------------------------------------------------------------------------------------
@contextlib.contextmanager
def _opened(path: PathOrFile, suffix: str) -> Iterator[tuple[IO[bytes], str]]:
    """The file to read and its name for messages: a path as SB3 opens it (``path``, else ``path.<suffix>``), or
    the caller's file object (left open, at the position it had)."""
    if not isinstance(path, (str, os.PathLike)):
        yield cast(IO[bytes], path), str(getattr(path, "name", repr(path)))
        return
    name = os.fspath(path)
    try:
        file = open(name, "rb")
    except FileNotFoundError:
        try:
            file = open(f"{name}.{suffix}", "rb")
        except FileNotFoundError:
            raise FileNotFoundError(2, f"No such file (nor {name}.{suffix})", name) from None
        name = f"{name}.{suffix}"
    with file:
        yield file, name


def _warn_if_other_version(contents: ZipContents, name: str) -> None:
    """One warning if the zip was saved by another version of sb3_branching (none for a zip without the record)."""
    if contents.version is not None and contents.version != package_version():
        warnings.warn(
            f"{name}: saved by sb3_branching {contents.version}, loaded by sb3_branching {package_version()}; "
            "check the CHANGELOG for changes between them",
            stacklevel=3,
        )


def _fields_importing(contents: ZipContents, module: str | None) -> list[str]:
    """The serialized fields whose pickles import from ``module`` (or a module inside it)."""
    if not module:
        return []
    return [key for key, names in contents.imports.items() if any(n.startswith(f"{module}.") for n in names)]


# --- VecNormalize ---------------------------------------------------------------------------------------------------
class AtomicSaveVecNormalize:
    """
    A model's ``VecNormalize`` as :meth:`AtomicSaveMixin.get_vec_normalize_env` returns it: every attribute and
    method is the wrapper's own (reads and writes go to it, ``isinstance(view, VecNormalize)`` holds, it pickles as
    the wrapper), except :meth:`save`, which writes through :func:`atomic_path`. The callers that save statistics
    (SB3's ``CheckpointCallback``, rl-zoo3's ``SaveVecNormalizeCallback`` and end-of-training save) all reach them
    through ``model.get_vec_normalize_env()``.

    :param vec_normalize: the wrapper
    """

    __slots__ = ("_vec_normalize",)

    def __init__(self, vec_normalize: VecNormalize):
        object.__setattr__(self, "_vec_normalize", vec_normalize)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._vec_normalize, name)

    def __setattr__(self, name: str, value: Any) -> None:
        setattr(self._vec_normalize, name, value)

    @property  # type: ignore[misc]
    def __class__(self) -> type:  # isinstance() falls back to __class__
        return type(self._vec_normalize)

    def __reduce_ex__(self, protocol: Any) -> Any:
        return self._vec_normalize.__reduce_ex__(protocol)

    def __repr__(self) -> str:
        return repr(self._vec_normalize)

    def save(self, save_path: str | os.PathLike[str]) -> None:
        """
        ``VecNormalize.save``, written to a temporary file renamed into place (:func:`atomic_path`): a failed save
        leaves the previous statistics file intact.

        :param save_path: the destination
        """
        with atomic_path(save_path) as tmp:
            self._vec_normalize.save(tmp)


# --- the algorithms' side -------------------------------------------------------------------------------------------
class AtomicSaveMixin(_AlgorithmBase):
    """
    Put first among an SB3 algorithm's bases (``class BPPO(AtomicSaveMixin, PPO)``): ``save`` by path is atomic
    (:func:`atomic_write`), ``load`` checks the zip first (:func:`check_model_zip`) and raises
    :class:`ModelLoadError`, and the ``VecNormalize`` statistics that callbacks save through
    ``get_vec_normalize_env()`` are written atomically too. Files and arguments are SB3's.
    """

    #: the state dicts the zip must hold (``_get_torch_save_params()[0]`` of the on- and off-policy algorithms here)
    _zip_state_dicts: ClassVar[tuple[str, ...]] = ("policy", "policy.optimizer")

    def save(
        self,
        path: PathOrFile,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """
        Save the model in SB3's zip format. A path is resolved as SB3 does (``.zip`` added to a name without suffix,
        missing folders created); the zip is written to a temporary file in that folder, flushed, synced and renamed
        over the destination. A save that fails (``OSError`` such as a full disk or a file-size limit, an
        interruption, an object that cannot be serialised) leaves any previous file at the destination intact and
        no temporary file behind. A file object is written as SB3 writes it. The zip holds one member more than
        SB3's, ``_sb3_branching_version`` (this package's version), which SB3's ``load`` ignores.

        :param path: the destination path, or a binary file object opened for writing
        :param exclude: attributes to leave out, in addition to the default ones
        :param include: attributes to save even though they are excluded by default
        """
        if not isinstance(path, (str, os.PathLike)):
            staged = io.BytesIO()
            super().save(staged, exclude=exclude, include=include)
            write_package_version(staged)
            path.write(staged.getbuffer())
            return
        with atomic_path(resolve_save_path(path, "zip")) as tmp, open(tmp, "w+b") as file:
            super().save(file, exclude=exclude, include=include)
            write_package_version(file)

    @classmethod
    def load(
        cls: type[SelfAtomicSave],
        path: PathOrFile,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfAtomicSave:
        """
        SB3's ``load``, after :func:`~sb3_branching.common.model_zip.check_model_zip`: a file that is empty,
        truncated, not a zip, with a member missing (``data``, ``policy.pth``, ``policy.optimizer.pth``) or damaged
        (bad CRC-32), or with a ``data`` member that is not SB3's JSON (a ``:serialized:`` field included) raises
        :class:`ModelLoadError` naming the file and the problem; nothing of it is unpickled or loaded then. A zip
        whose pickles name a module that cannot be imported raises :class:`ModelLoadError` naming the module and the
        fields. A zip saved by another version of sb3_branching loads with one warning naming both versions. A path
        is opened as SB3 does (``path``, else ``path.zip``); a missing file raises ``FileNotFoundError``. The other
        errors are SB3's (e.g. ``ValueError`` for an env whose spaces differ).

        **Unsafe for files from strangers**: SB3's ``load`` unpickles the zip's serialized fields (cloudpickle),
        and a pickle runs any code it holds; the checks before it do not make a hostile zip safe.

        :param path: the zip's path, or a binary file object opened for reading
        :param env: the env to run the model on (``None``: the saved one, if any)
        :param device: PyTorch device
        :param custom_objects: objects to use instead of the saved ones (SB3's ``custom_objects``)
        :param print_system_info: print the saved and the current system info
        :param force_reset: reset the env before training
        :param kwargs: attributes to set on the loaded model (SB3's ``**kwargs``)
        :return: the model
        :raises ModelLoadError: for a damaged or incomplete zip
        """
        with _opened(path, "zip") as (file, name):
            contents = inspect_model_zip(file, name, cls._zip_state_dicts)
            _warn_if_other_version(contents, name)
            try:
                return super().load(
                    cast(io.BufferedIOBase, file),
                    env=env,
                    device=device,
                    custom_objects=custom_objects,
                    print_system_info=print_system_info,
                    force_reset=force_reset,
                    **kwargs,
                )
            except CORRUPT_ZIP_ERRORS as exc:
                raise ModelLoadError(name, f"a member cannot be read ({type(exc).__name__}: {exc})") from exc
            except ModuleNotFoundError as exc:
                fields = _fields_importing(contents, exc.name)
                if not fields:
                    raise
                reason = (
                    f"its pickled {', '.join(map(repr, fields))} name module {exc.name!r}, which cannot be imported "
                    "(renamed, removed or not installed); install it, or pass custom_objects for these fields"
                )
                raise ModelLoadError(name, reason) from exc

    def get_vec_normalize_env(self) -> VecNormalize | None:
        """
        :return: the ``VecNormalize`` wrapper of the training env (``None`` if there is none), whose ``save`` is
            atomic (:class:`AtomicSaveVecNormalize`)
        """
        vec_normalize = super().get_vec_normalize_env()
        return None if vec_normalize is None else cast(VecNormalize, AtomicSaveVecNormalize(vec_normalize))


class OffPolicyAtomicSaveMixin(AtomicSaveMixin, _OffPolicyBase):
    """:class:`AtomicSaveMixin` for off-policy algorithms, with the replay buffer saved and loaded the same way."""

    def save_replay_buffer(self, path: PathOrFile) -> None:
        """
        Save the replay buffer as SB3 does (a pickle; ``.pkl`` added to a name without suffix), written to a
        temporary file renamed into place: a failed save leaves any previous file intact and no temporary file.

        :param path: the destination path, or a binary file object opened for writing
        """
        if not isinstance(path, (str, os.PathLike)):
            super().save_replay_buffer(path)
            return
        with atomic_write(resolve_save_path(path, "pkl")) as file:
            super().save_replay_buffer(file)

    def load_replay_buffer(self, path: PathOrFile, truncate_last_traj: bool = True) -> None:
        """
        SB3's ``load_replay_buffer``. A file that is truncated or not a pickle, or a pickle that is not a replay
        buffer, raises :class:`ModelLoadError` naming the file; on any error the model keeps the replay buffer it
        had. (A pickle has no checksum: a flipped bit inside the stored arrays is not detected.) **Unsafe for files
        from strangers**: the file is unpickled, and a pickle runs any code it holds.

        :param path: the pickle's path (``path``, else ``path.pkl``), or a binary file object opened for reading
        :param truncate_last_traj: SB3's argument (``HerReplayBuffer`` only)
        :raises ModelLoadError: for a file that does not hold a replay buffer
        """
        previous = self.replay_buffer
        with _opened(path, "pkl") as (file, name):
            try:
                super().load_replay_buffer(cast(io.BufferedIOBase, file), truncate_last_traj)
            except Exception as exc:
                loaded, self.replay_buffer = self.replay_buffer, previous
                if loaded is previous:  # unpickling failed: a damaged pickle fails in many ways (a zoo of types)
                    reason = f"cannot be unpickled: truncated or not a replay buffer ({type(exc).__name__}: {exc})"
                    raise ModelLoadError(name, reason) from exc
                if not isinstance(loaded, ReplayBuffer):
                    raise ModelLoadError(name, f"holds a {type(loaded).__name__}, not a replay buffer") from None
                raise
