"""
What a model zip holds, read without unpickling anything.

SB3's ``load`` unpickles (cloudpickle) every ``{":serialized:": "<base64>"}`` field of the zip's ``data`` JSON
(the observation and action spaces, the policy class, the schedules, ...): a pickle can run any code while it is
loaded, so a model zip is a program, to be loaded only from a source one trusts. The checks here run before SB3's
``load`` and never unpickle: they read the zip's directory and members, the ``data`` JSON, and each serialized
field's pickle *opcodes* (:func:`pickletools.genops`, which decodes a pickle without running it). A field whose
pickle is damaged is refused before any field is unpickled; the names a field would import are listed
(:func:`serialized_imports`) without importing them.

A zip saved by this package holds one more member, ``_sb3_branching_version`` (the package version, as
``_stable_baselines3_version`` holds SB3's); SB3's ``load`` reads only ``data`` and the ``.pth`` members, so stock
SB3 loads these zips as before.
"""

from __future__ import annotations

import base64
import binascii
import functools
import io
import json
import pathlib
import pickle
import pickletools
import zipfile
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import IO, Any

__all__ = [
    "VERSION_MEMBER",
    "ModelLoadError",
    "ZipContents",
    "check_model_zip",
    "inspect_model_zip",
    "package_version",
    "pickle_imports",
    "serialized_imports",
    "write_package_version",
]

#: the zip member holding the version of sb3_branching that saved the model
VERSION_MEMBER = "_sb3_branching_version"
#: what each required member of a model zip holds (for the error messages)
_MEMBER_ROLES = {"data": "the model's class parameters (JSON)", "policy.pth": "the policy weights"}
#: keys SB3's ``load`` needs in the ``data`` member
_DATA_KEYS = ("policy_class", "observation_space", "action_space")
#: errors of reading a damaged zip member or pickle
CORRUPT_ZIP_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, pickle.UnpicklingError)
#: errors of reading an archive whose directory is damaged (zip version, compression method, encryption flag, offsets)
_DAMAGED_ZIP_ERRORS = (*CORRUPT_ZIP_ERRORS, NotImplementedError, RuntimeError, ValueError, OSError)
#: opcodes that store the top of the stack in the memo (the stack is unchanged)
_MEMO_PUTS = frozenset({"PUT", "BINPUT", "LONG_BINPUT", "MEMOIZE"})
#: opcodes that push a memo entry
_MEMO_GETS = frozenset({"GET", "BINGET", "LONG_BINGET"})


class ModelLoadError(ValueError):
    """
    A model zip or replay-buffer file that cannot be loaded: truncated, damaged or incomplete.

    :param path: the file (its path, or the file object's name)
    :param reason: what is missing or corrupt
    """

    def __init__(self, path: str, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path = path
        self.reason = reason


@functools.cache
def package_version() -> str:
    """:return: the version of the installed sb3_branching (its ``version.txt``, read as ``__init__`` reads it)"""
    return (pathlib.Path(__file__).resolve().parents[1] / "version.txt").read_text().strip()


# --- pickles, read without running them ------------------------------------------------------------------------------
def pickle_imports(raw: bytes) -> list[str]:
    """
    The names (``module.qualname``) a pickle imports when it is loaded, read from its opcodes
    (:func:`pickletools.genops`): nothing is imported or run. A name built at load time instead of written in the
    pickle (a ``STACK_GLOBAL`` of strings that are not constants) is listed as ``"?"``.

    :param raw: the pickle's bytes
    :return: the names, in the order the pickle imports them
    :raises ValueError: for bytes that are not one complete pickle (unknown opcode, truncated, no ``STOP``)
    """
    stack: list[Any] = []  # the constants pushed (strings), ``None`` for any other object
    marks: list[int] = []
    memo: dict[Any, Any] = {}  # memo index (an int) -> constant
    names = []
    for opcode, arg, _ in pickletools.genops(raw):
        if opcode.name in _MEMO_PUTS:
            memo[len(memo) if opcode.name == "MEMOIZE" else arg] = stack[-1] if stack else None
        elif opcode.name in _MEMO_GETS:
            stack.append(memo.get(arg))
        elif opcode.name == "MARK":
            marks.append(len(stack))
        elif opcode.name == "STACK_GLOBAL":
            qualname, module = (stack.pop() if stack else None), (stack.pop() if stack else None)
            names.append(f"{module}.{qualname}" if isinstance(module, str) and isinstance(qualname, str) else "?")
            stack.append(None)
        else:
            if opcode.name in ("GLOBAL", "INST"):
                module, _, qualname = str(arg).partition(" ")
                names.append(f"{module}.{qualname}")
            before = opcode.stack_before
            if pickletools.markobject in before:  # the objects above the mark, then those below it in ``before``
                del stack[marks.pop() if marks else 0 :]
                before = before[: before.index(pickletools.markobject)]
            del stack[max(len(stack) - len(before), 0) :]
            constant = arg if isinstance(arg, str) and opcode.stack_after == [pickletools.pyunicode] else None
            stack.extend([constant] * len(opcode.stack_after))
    return names


def _serialized_fields(data: dict[str, Any], name: str) -> dict[str, list[str]]:
    """Each ``:serialized:`` field of ``data`` -> the names its pickle imports; a field that is not base64 of one
    complete pickle raises :class:`ModelLoadError` (SB3's ``load`` would fail on it after unpickling the fields
    before it)."""
    fields = {}
    for key, item in data.items():
        if not (isinstance(item, dict) and ":serialized:" in item):
            continue
        text = item[":serialized:"]
        try:
            if not isinstance(text, str):
                raise ValueError(f"a JSON {type(text).__name__}, not a base64 string")
            fields[key] = pickle_imports(base64.b64decode(text.encode()))
        except (ValueError, binascii.Error) as exc:
            raise ModelLoadError(name, f"member 'data': field {key!r} is not a serialized object ({exc})") from None
    return fields


# --- the zip ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ZipContents:
    """
    What :func:`inspect_model_zip` read from a model zip (nothing unpickled).

    :param members: the members' names
    :param imports: each serialized field of ``data`` -> the names (``module.qualname``) its pickle imports
    :param version: the sb3_branching version that saved it (``None``: not saved by this package, or by a version
        that did not write it)
    """

    members: list[str] = field(default_factory=list)
    imports: dict[str, list[str]] = field(default_factory=dict)
    version: str | None = None


def _check_members(archive: zipfile.ZipFile, name: str) -> None:
    """Read every member to its end, so that :mod:`zipfile` checks its CRC-32 and header."""
    for info in archive.infolist():
        try:
            with archive.open(info) as member:
                while member.read(1 << 20):
                    pass
        except _DAMAGED_ZIP_ERRORS as exc:
            raise ModelLoadError(name, f"member {info.filename!r} is corrupt ({exc})") from None


def _check_data(archive: zipfile.ZipFile, name: str) -> dict[str, list[str]]:
    try:
        data = json.loads(archive.read("data"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ModelLoadError(name, f"member 'data' is not SB3's JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ModelLoadError(name, f"member 'data' holds a JSON {type(data).__name__}, not SB3's mapping")
    missing = [key for key in _DATA_KEYS if key not in data]
    if missing:
        raise ModelLoadError(name, f"member 'data' has no {', '.join(map(repr, missing))}")
    return _serialized_fields(data, name)


def _ends_with_directory(file: IO[bytes], end: int, comment: bytes = b"") -> bool:
    """Whether the file ends with a zip end-of-directory record (followed by ``comment``)."""
    record = end - 22 - len(comment)
    if record < 0:
        return False
    file.seek(record)
    return file.read(4) == b"PK\x05\x06"


def _open_archive(file: IO[bytes], name: str, start: int) -> zipfile.ZipFile:
    """The zip archive in ``file`` from ``start``, or :class:`ModelLoadError` if it is empty or not a whole zip."""
    size = file.seek(0, io.SEEK_END) - start
    file.seek(start)
    if size == 0:
        raise ModelLoadError(name, "is empty (0 bytes), not a model zip")
    try:
        archive: zipfile.ZipFile | None = zipfile.ZipFile(file)
    except _DAMAGED_ZIP_ERRORS as exc:
        if _ends_with_directory(file, start + size):
            raise ModelLoadError(name, f"its zip directory is damaged ({exc})") from None
        archive = None
    # a truncated model zip can still end with the directory of a torch zip stored inside it: zipfile finds that
    if archive is None or not _ends_with_directory(file, start + size, archive.comment):
        if archive is not None:
            archive.close()
        reason = f"is not a complete zip archive: {size} bytes not ending with a zip directory (truncated?)"
        raise ModelLoadError(name, reason)
    return archive


def inspect_model_zip(file: IO[bytes], name: str, state_dicts: Iterable[str] = ("policy", "policy.optimizer")) -> ZipContents:
    """
    Check that ``file`` is a complete SB3 model zip before SB3 reads it, without unpickling anything: a zip archive
    (not empty, not truncated), every member intact (CRC-32 and local header), members ``data`` (JSON with
    ``policy_class``, ``observation_space`` and ``action_space``, each ``:serialized:`` field base64 of one complete
    pickle) and ``<name>.pth`` for each of ``state_dicts``. This reads the whole file once (SB3 reads it again); the
    file is left at the position it had.

    This is no safety check: a well-formed pickle can still run any code when SB3's ``load`` unpickles it.

    :param file: the zip, opened for binary reading (seekable)
    :param name: its name, for the messages
    :param state_dicts: the state dicts the algorithm saves (``_get_torch_save_params()[0]``)
    :return: the members, the names each serialized field imports, the saving package version
    :raises ModelLoadError: naming ``name`` and what is missing or corrupt
    """
    start = file.tell()
    try:
        with _open_archive(file, name, start) as archive:
            _check_members(archive, name)
            members = archive.namelist()
            roles = {**_MEMBER_ROLES, **{f"{s}.pth": f"the {s} state" for s in state_dicts if s != "policy"}}
            for member, role in roles.items():
                if member not in members:
                    raise ModelLoadError(name, f"no {member!r} member ({role}); the zip has {sorted(members)}")
            imports = _check_data(archive, name)
            version = None
            if VERSION_MEMBER in members:
                version = archive.read(VERSION_MEMBER).decode("utf-8", errors="replace").strip()
            return ZipContents(members, imports, version)
    finally:
        file.seek(start)


def check_model_zip(file: IO[bytes], name: str, state_dicts: Iterable[str] = ("policy", "policy.optimizer")) -> None:
    """
    :func:`inspect_model_zip`, for its errors only: nothing is unpickled.

    :param file: the zip, opened for binary reading (seekable)
    :param name: its name, for the messages
    :param state_dicts: the state dicts the algorithm saves (``_get_torch_save_params()[0]``)
    :raises ModelLoadError: naming ``name`` and what is missing or corrupt
    """
    inspect_model_zip(file, name, state_dicts)


def serialized_imports(path: str | pathlib.Path) -> dict[str, list[str]]:
    """
    What SB3's ``load`` of a model zip would import: each ``:serialized:`` field of its ``data`` -> the names
    (``module.qualname``) its pickle imports (the classes and functions it builds its object with), read from the
    pickles' opcodes without importing or running anything. The keys are the fields to pass as ``custom_objects``
    for a ``load`` that unpickles nothing. A name such as ``posix.system`` or ``builtins.eval`` in a space or a
    schedule is a payload; a list of familiar names (``gymnasium``, ``numpy``, ``stable_baselines3``, ...) is no
    proof of safety, since familiar functions can be combined to run code.

    :param path: the zip
    :return: field -> names
    :raises ModelLoadError: for a damaged or incomplete zip
    """
    with open(path, "rb") as file:
        return inspect_model_zip(file, str(path), state_dicts=("policy",)).imports


def write_package_version(file: IO[bytes]) -> None:
    """
    Add the :data:`VERSION_MEMBER` member (this package's version) to the model zip SB3 has just written to
    ``file`` (opened for reading and writing); SB3's ``load`` ignores the member.

    :param file: the zip
    """
    file.seek(0)
    with zipfile.ZipFile(file, "a") as archive:
        archive.writestr(VERSION_MEMBER, package_version())
