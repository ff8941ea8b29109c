"""The WAD reader and writer and the UDMF thing edit of ``sb3_branching.envs.vizdoom.wad`` (no vizdoom needed)."""

from __future__ import annotations

import struct
from typing import Any

import pytest

from sb3_branching.envs.vizdoom.wad import read_wad, replace_udmf_things, write_wad

#: a small UDMF map: an armor with a tag and a special, a second armor with a hexadecimal type, a thing of another
#: type, and a sector whose fields look like a thing's
TEXTMAP = """namespace = "zdoom";
thing // 0
{
id = 22;
x = 1040.000;
y = -352.000;
angle = 180;
type = 2018;
special = 80;
arg0 = 3;
skill1 = true;
}

THING
{
x = 64.000;
y = 32.000;
type = 0x7e2;
}

thing // 2
{
x = 0.000;
y = 0.000;
type = 1;
id = 5;
}

sector // 0
{
type = 2018;
texturefloor = "FLOOR0_1";
}
"""


def _wad(lumps: list[tuple[bytes, bytes]], kind: bytes = b"PWAD") -> bytes:
    """A WAD file's bytes written by hand: header, the lumps' data, the directory."""
    body = b"".join(data for _, data in lumps)
    directory, offset = b"", 12
    for name, data in lumps:
        directory += struct.pack("<ii8s", offset, len(data), name)
        offset += len(data)
    return struct.pack("<4sii", kind, len(lumps), 12 + len(body)) + body + directory


def test_read_wad_gives_the_lumps_in_directory_order_and_write_wad_writes_the_same_bytes(tmp_path: Any) -> None:
    raw = _wad([(b"MAP01", b""), (b"TEXTMAP", TEXTMAP.encode()), (b"ENDMAP", b"")])
    source = tmp_path / "map.wad"
    source.write_bytes(raw)
    kind, lumps = read_wad(str(source))
    assert kind == b"PWAD"
    assert lumps == [("MAP01", b""), ("TEXTMAP", TEXTMAP.encode()), ("ENDMAP", b"")]
    write_wad(str(tmp_path / "copy.wad"), kind, lumps)
    assert (tmp_path / "copy.wad").read_bytes() == raw
    assert raw[:12] == struct.pack("<4sii", b"PWAD", 3, 12 + len(TEXTMAP))  # the directory follows the data


def test_a_lump_name_ends_at_its_first_nul_byte(tmp_path: Any) -> None:
    source = tmp_path / "map.wad"
    source.write_bytes(_wad([(b"MAP01\0xy", b"abc")], kind=b"IWAD"))
    assert read_wad(str(source)) == (b"IWAD", [("MAP01", b"abc")])


def test_replace_udmf_things_changes_the_type_and_drops_the_tag_and_special_only() -> None:
    text, changed = replace_udmf_things(TEXTMAP, 2018, 54)
    assert changed == 2  # the decimal and the hexadecimal armor, not the sector
    expected = TEXTMAP.replace(
        "id = 22;\nx = 1040.000;\ny = -352.000;\nangle = 180;\ntype = 2018;\nspecial = 80;\narg0 = 3;\n",
        "x = 1040.000;\ny = -352.000;\nangle = 180;\ntype = 54;\n",
    ).replace("type = 0x7e2;", "type = 54;")
    assert text == expected.replace("THING\n{", "thing\n{")
    assert replace_udmf_things(TEXTMAP, 9999, 54) == (TEXTMAP, 0)


def test_read_wad_rejects_what_is_not_a_wad_naming_the_file(tmp_path: Any) -> None:
    short = tmp_path / "short.wad"
    short.write_bytes(b"PWAD")
    with pytest.raises(ValueError, match=r"short.wad is not a WAD file: 4 bytes, shorter than the 12-byte header"):
        read_wad(str(short))
    text = tmp_path / "notes.wad"
    text.write_bytes(b"namespace = zdoom; thing {}")
    with pytest.raises(ValueError, match=r"notes.wad is not a WAD file: header b'name' \(IWAD or PWAD expected\)"):
        read_wad(str(text))
    beyond = tmp_path / "beyond.wad"
    beyond.write_bytes(_wad([(b"MAP01", b"")])[:-1])  # the directory's last byte is missing
    with pytest.raises(ValueError, match=r"beyond.wad is not a WAD file: .*1 lumps, directory at byte 12 of 27"):
        read_wad(str(beyond))


def test_read_wad_rejects_a_lump_outside_the_file_naming_the_file_and_the_lump(tmp_path: Any) -> None:
    raw = bytearray(_wad([(b"MAP01", b""), (b"TEXTMAP", b"thing {}")]))
    struct.pack_into("<i", raw, len(raw) - 12, 100)  # TEXTMAP's size: 100 bytes from byte 12, in a 52-byte file
    broken = tmp_path / "broken.wad"
    broken.write_bytes(bytes(raw))
    outside = r"broken.wad: lump 1 \('TEXTMAP', 100 bytes at byte 12\) lies outside the file \(52 bytes\)"
    with pytest.raises(ValueError, match=outside):
        read_wad(str(broken))
    odd = tmp_path / "odd.wad"
    odd.write_bytes(_wad([(b"MAP\xe901", b"")]))
    with pytest.raises(ValueError, match=r"odd.wad: lump 0 has a name that is not ASCII: b'MAP\\xe901'"):
        read_wad(str(odd))


def test_write_wad_rejects_bad_names_and_kinds_naming_the_file_and_writes_nothing(tmp_path: Any) -> None:
    path = tmp_path / "out.wad"
    with pytest.raises(ValueError, match=r"Cannot write .*out.wad: lump names have at most 8 characters, lump 1's"):
        write_wad(str(path), b"PWAD", [("MAP01", b""), ("TEXTMAPXX", b"")])
    with pytest.raises(ValueError, match=r"Cannot write .*out.wad: lump 0's name 'KARTÉ' is not ASCII"):
        write_wad(str(path), b"PWAD", [("KARTÉ", b"")])
    with pytest.raises(ValueError, match=r"Cannot write .*out.wad: the WAD kind must be b'IWAD' or b'PWAD', got b'ZWAD'"):
        write_wad(str(path), b"ZWAD", [])
    assert not path.exists()
