"""
Map edits for the ViZDoom tasks: read and write ``.wad`` files (:func:`read_wad`, :func:`write_wad`) and change the
things of a UDMF map (:func:`replace_udmf_things`), so that a task can play an edited copy of a map shipped with
vizdoom (:class:`~sb3_branching.envs.vizdoom.tasks.DoomChopEnv` turns ``my_way_home.wad``'s armor into a tree).

A WAD is a 12-byte header (``IWAD``/``PWAD``, the number of lumps, the offset of the directory), the lumps' data
and the directory: 16 bytes per lump (offset, size, name padded to 8 bytes), little-endian. A UDMF map is a marker
lump (``MAP01``) followed by ``TEXTMAP`` (the map as text: ``thing { x = ...; type = ...; }`` blocks and the like),
other lumps (``BEHAVIOR``, ``ZNODES``, ...) and ``ENDMAP``.
"""

from __future__ import annotations

import re
import struct

__all__ = ["read_wad", "replace_udmf_things", "write_wad"]

_HEADER = struct.Struct("<4sii")
_ENTRY = struct.Struct("<ii8s")
_KINDS = (b"IWAD", b"PWAD")
#: a ``thing`` block of a TEXTMAP (the keyword, an optional comment such as ``// 0``, the braces)
_THING = re.compile(r"\bthing\b(\s*(?://[^\n]*\n\s*)*)\{([^{}]*)\}", re.IGNORECASE)
#: an assignment of a block: ``key = value;`` (with the whitespace around it up to the line's end)
_ASSIGNMENT = re.compile(r'[ \t]*\b(\w+)\s*=\s*("(?:[^"\\]|\\.)*"|[^;"]*?)\s*;[ \t]*\n?')
#: what a thing must lose to leave the map's scripts: its tag (``id``) and its action special with the arguments
_SCRIPT_KEYS = frozenset({"id", "special", "arg0", "arg1", "arg2", "arg3", "arg4", "arg0str"})


def read_wad(path: str) -> tuple[bytes, list[tuple[str, bytes]]]:
    """
    Read a WAD file.

    :param path: the ``.wad`` file
    :return: ``(kind, lumps)``: ``b"IWAD"`` or ``b"PWAD"``, and the ``(name, data)`` of every lump in directory order
        (a name ends at its first NUL byte)
    :raises ValueError: naming the file, when it is not a WAD file (too short, another magic, a directory outside
        the file), or a lump lies outside the file or has a name that is not ASCII
    """
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < _HEADER.size:
        raise ValueError(f"{path} is not a WAD file: {len(data)} bytes, shorter than the {_HEADER.size}-byte header")
    kind, count, directory = _HEADER.unpack_from(data)
    if kind not in _KINDS or count < 0 or directory < 0 or directory + count * _ENTRY.size > len(data):
        raise ValueError(
            f"{path} is not a WAD file: header {kind!r} (IWAD or PWAD expected), {count} lumps, directory at byte "
            f"{directory} of {len(data)}"
        )
    lumps = []
    for k in range(count):
        offset, size, raw_name = _ENTRY.unpack_from(data, directory + k * _ENTRY.size)
        raw_name = raw_name.split(b"\0", 1)[0]
        try:
            name = raw_name.decode("ascii")
        except UnicodeDecodeError:
            raise ValueError(f"{path}: lump {k} has a name that is not ASCII: {raw_name!r}") from None
        if offset < 0 or size < 0 or offset + size > len(data):
            raise ValueError(
                f"{path}: lump {k} ({name!r}, {size} bytes at byte {offset}) lies outside the file ({len(data)} bytes)"
            )
        lumps.append((name, data[offset : offset + size]))
    return kind, lumps


def write_wad(path: str, kind: bytes, lumps: list[tuple[str, bytes]]) -> None:
    """
    Write a WAD file: the header, the lumps' data in order, then the directory.

    :param path: the ``.wad`` file to write
    :param kind: ``b"IWAD"`` or ``b"PWAD"``
    :param lumps: ``(name, data)`` of every lump, in directory order (names of at most 8 ASCII characters)
    :raises ValueError: naming the file (which is then not written), for another ``kind`` or a bad lump name
    """
    if kind not in _KINDS:
        raise ValueError(f"Cannot write {path}: the WAD kind must be b'IWAD' or b'PWAD', got {kind!r}")
    body, entries, offset = [], [], _HEADER.size
    for k, (name, data) in enumerate(lumps):
        try:
            raw_name = name.encode("ascii")
        except UnicodeEncodeError:
            raise ValueError(f"Cannot write {path}: lump {k}'s name {name!r} is not ASCII") from None
        if len(raw_name) > 8:
            raise ValueError(f"Cannot write {path}: lump names have at most 8 characters, lump {k}'s is {name!r}")
        entries.append(_ENTRY.pack(offset, len(data), raw_name))
        body.append(data)
        offset += len(data)
    with open(path, "wb") as f:
        f.write(_HEADER.pack(kind, len(lumps), offset))
        f.write(b"".join(body))
        f.write(b"".join(entries))


def replace_udmf_things(textmap: str, old_type: int, new_type: int) -> tuple[str, int]:
    """
    Change the type (doomednum) of the things of a UDMF ``TEXTMAP``, keeping their place and flags. The changed
    things also lose their tag (``id``) and action special, so that the map's scripts no longer act on them.

    :param textmap: the ``TEXTMAP`` lump's text
    :param old_type: the doomednum of the things to change
    :param new_type: their new doomednum
    :return: the edited text and the number of things changed
    """
    changed = 0

    def edit(block: re.Match[str]) -> str:
        nonlocal changed
        fields = {m.group(1).lower(): m.group(2) for m in _ASSIGNMENT.finditer(block.group(2))}
        if _integer(fields.get("type", "")) != old_type:
            return block.group(0)
        changed += 1

        def assignment(m: re.Match[str]) -> str:
            key = m.group(1).lower()
            if key in _SCRIPT_KEYS:
                return ""
            if key != "type":
                return m.group(0)
            start, end = m.start(2) - m.start(), m.end(2) - m.start()
            return f"{m.group(0)[:start]}{new_type}{m.group(0)[end:]}"

        return f"thing{block.group(1)}{{{_ASSIGNMENT.sub(assignment, block.group(2))}}}"

    return _THING.sub(edit, textmap), changed


def _integer(value: str) -> int | None:
    """A UDMF integer (decimal or ``0x`` hexadecimal), ``None`` for anything else."""
    try:
        return int(value, 0)
    except ValueError:
        return None
