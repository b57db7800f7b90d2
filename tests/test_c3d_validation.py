"""The C3D header / parameter checks that run before ezc3d (occlu.formats.c3d.inspect_c3d), on hand-built tiny files.

ezc3d trusts every count and offset of a file; a few flipped bytes can make it read out of bounds and kill the
process. Each test here builds a small valid C3D byte by byte, breaks one field, and expects a one-line InputError
naming that field -- and never a crash.
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from occlu.core.errors import InputError
from occlu.formats.c3d import MAX_COORD_M, _floats, inspect_c3d, read_c3d

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


# ---------------------------------------------------------------------------------------------- a tiny C3D, by hand

def _group(gid: int, name: str, desc: bytes = b"") -> bytes:
    nm = name.encode()
    rest = struct.pack("<b", len(desc)) + desc
    return struct.pack("<bb", len(nm), -gid) + nm + struct.pack("<H", 2 + len(rest)) + rest


def _param(gid: int, name: str, ptype: int, dims: tuple, payload: bytes, desc: bytes = b"") -> bytes:
    nm = name.encode()
    rest = struct.pack("<bb", ptype, len(dims)) + bytes(dims) + payload + struct.pack("<b", len(desc)) + desc
    return struct.pack("<bb", len(nm), gid) + nm + struct.pack("<H", 2 + len(rest)) + rest


def _i16(v: int) -> tuple:
    return 2, (), struct.pack("<h", v)


def _f32(v: float) -> tuple:
    return 4, (), struct.pack("<f", v)


def _text(values: list[str]) -> tuple:
    width = max(1, max(len(v) for v in values))
    return -1, (width, len(values)), b"".join(v.ljust(width).encode() for v in values)


def tiny_c3d(points: int = 3, frames: int = 4, *, used: int | None = None, frames_param: int | None = None,
             header: dict | None = None, params: dict | None = None, processor: int = 84,
             coords: np.ndarray | None = None, truncate: int | None = None, extra: bytes = b"") -> bytes:
    """A valid Intel float C3D: ``points`` markers M0.. over ``frames`` frames at 100 Hz, mm, no analogs.

    ``header``: header words to override (1-based word index -> value, 7/11 as floats); ``params``: ``(group,
    name) -> (type, dims, payload)`` to override/add, or None to leave one out."""
    rng = np.random.default_rng(0)
    xyz = coords if coords is not None else rng.uniform(-500, 500, (frames, points, 3)) + [0, 0, 1000]
    n_used = points if used is None else used
    n_frames = frames if frames_param is None else frames_param
    spec = {
        ("POINT", "USED"): _i16(n_used), ("POINT", "FRAMES"): _i16(n_frames), ("POINT", "SCALE"): _f32(-0.1),
        ("POINT", "RATE"): _f32(100.0), ("POINT", "DATA_START"): _i16(3),
        ("POINT", "LABELS"): _text([f"M{i}" for i in range(points)]), ("POINT", "UNITS"): _text(["mm"]),
        ("ANALOG", "USED"): _i16(0), ("ANALOG", "RATE"): _f32(0.0), ("ANALOG", "GEN_SCALE"): _f32(1.0),
    }
    spec.update(params or {})
    gids = {"POINT": 1, "ANALOG": 2}
    body = _group(1, "POINT") + _group(2, "ANALOG")
    for (grp, name), val in spec.items():
        if val is not None:
            body += _param(gids.setdefault(grp, len(gids) + 1), name, *val)
    for grp, gid in gids.items():
        if gid > 2:
            body = _group(gid, grp) + body
    pblock = struct.pack("<BBBB", 1, 0x50, 1, processor) + body
    assert len(pblock) <= 512, "the test parameter section must fit one block"
    pblock = pblock.ljust(512, b"\0")

    words = {2: points, 3: 0, 4: 1, 5: frames, 6: 0, 7: -0.1, 9: 3, 10: 0, 11: 100.0}
    words.update(header or {})
    hdr = bytearray(512)
    hdr[0], hdr[1] = 2, 0x50
    for w, v in words.items():
        if w in (7, 11):
            hdr[2 * (w - 1):2 * (w - 1) + 4] = struct.pack("<f", v)
        else:
            hdr[2 * (w - 1):2 * w] = struct.pack("<H", v & 0xFFFF)
    data = np.zeros((frames, points, 4), "<f4")
    data[..., :3] = xyz
    data[..., 3] = 1.0
    out = bytes(hdr) + pblock + data.tobytes() + extra
    return out[:truncate] if truncate is not None else out


def _write(tmp_path, blob: bytes, name: str = "t.c3d") -> Path:
    p = tmp_path / name
    p.write_bytes(blob)
    return p


def _refused(tmp_path, blob: bytes, field: str) -> InputError:
    """Both the checker and the reader refuse ``blob`` with an InputError naming ``field`` (one line, with the
    file's path)."""
    p = _write(tmp_path, blob)
    with pytest.raises(InputError) as info:
        inspect_c3d(p)
    assert info.value.field == field, str(info.value)
    with pytest.raises(InputError) as again:
        read_c3d(p)
    msg = str(again.value)
    assert again.value.field == field and "\n" not in msg and str(p) in msg
    return again.value


# ---------------------------------------------------------------------------------------------- the valid file

def test_the_tiny_file_is_valid_and_reads_like_ezc3d(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    coords = np.arange(4 * 3 * 3, dtype=float).reshape(4, 3, 3) * 10 + 100
    p = _write(tmp_path, tiny_c3d(coords=coords))
    lay = inspect_c3d(p)
    assert (lay.points, lay.frames, lay.analog_channels, lay.float_data, lay.data_start) == (3, 4, 0, True, 3)
    assert lay.parameters["POINT"]["USED"].numbers(p.read_bytes())[0] == 3
    cap = read_c3d(p, up_axis="Z")
    np.testing.assert_allclose(cap.positions, coords / 1000.0, rtol=1e-6)
    assert cap.marker_names == ["M0", "M1", "M2"] and cap.fps == 100.0 and cap.visible.all()
    c = ezc3d.c3d(str(p))
    assert c["data"]["points"].shape == (4, 3, 4)


def test_dec_floats_are_converted_like_ezc3d():
    # VAX F 1.0 is stored as 80 40 00 00; -2.5 as 20 C1 00 00; zero stays zero
    np.testing.assert_array_equal(_floats(bytes([0x80, 0x40, 0, 0, 0x20, 0xC1, 0, 0, 0, 0, 0, 0]), 85),
                                  [1.0, -2.5, 0.0])
    np.testing.assert_array_equal(_floats(struct.pack("<2f", 1.5, -3.0), 84), [1.5, -3.0])


# ---------------------------------------------------------------------------------------------- refused, by field

def test_32000_points_in_a_tiny_file(tmp_path):
    err = _refused(tmp_path, tiny_c3d(used=32000), "POINT:USED")
    assert "32000 points" in err.message


def test_more_frames_than_the_file_holds(tmp_path):
    _refused(tmp_path, tiny_c3d(frames_param=5000), "POINT:FRAMES")
    _refused(tmp_path, tiny_c3d(truncate=1024 + 3 * 16 * 3), "POINT:FRAMES")  # the last frame cut off
    # without POINT:FRAMES the header's first/last frame count
    _refused(tmp_path, tiny_c3d(frames_param=0, header={5: 9000}), "header:last_frame")
    _refused(tmp_path, tiny_c3d(frames_param=0, header={4: 10, 5: 3}), "header:last_frame")


def test_header_fields(tmp_path):
    _refused(tmp_path, tiny_c3d()[:300], "header")
    blob = bytearray(tiny_c3d())
    blob[1] = 0x51
    _refused(tmp_path, bytes(blob), "header")
    blob = bytearray(tiny_c3d())
    blob[0] = 200  # parameter section far beyond the end
    _refused(tmp_path, bytes(blob), "header:parameter_block")
    blob[0] = 1
    _refused(tmp_path, bytes(blob), "header:parameter_block")
    blob[0] = 0  # leading zero padding
    _refused(tmp_path, bytes(blob), "header:parameter_block")
    _refused(tmp_path, tiny_c3d(header={9: 60000}), "header:data_start")
    _refused(tmp_path, tiny_c3d(params={("POINT", "DATA_START"): _i16(4)}), "POINT:DATA_START")
    _refused(tmp_path, tiny_c3d(header={9: 1}), "header:data_start")
    _refused(tmp_path, tiny_c3d(header={7: float("nan")}), "header:scale_factor")
    _refused(tmp_path, tiny_c3d(header={11: float("inf")}), "header:frame_rate")
    _refused(tmp_path, tiny_c3d(header={11: -100.0}), "header:frame_rate")


def test_processor_type(tmp_path):
    _refused(tmp_path, tiny_c3d(processor=99), "parameters:processor_type")
    err = _refused(tmp_path, tiny_c3d(processor=86), "parameters:processor_type")
    assert "MIPS" in err.message


def test_parameter_block_count_beyond_the_file(tmp_path):
    blob = bytearray(tiny_c3d())
    blob[512 + 2] = 200
    _refused(tmp_path, bytes(blob), "parameters:blocks")


def test_parameter_entries(tmp_path):
    # the values ezc3d indexes with [0] must not be empty, text, negative or non-finite
    _refused(tmp_path, tiny_c3d(params={("POINT", "USED"): (2, (0,), b"")}), "POINT:USED")
    _refused(tmp_path, tiny_c3d(params={("POINT", "USED"): _text(["3"])}), "POINT:USED")
    _refused(tmp_path, tiny_c3d(used=-5), "POINT:USED")
    _refused(tmp_path, tiny_c3d(params={("POINT", "RATE"): _f32(float("nan"))}), "POINT:RATE")
    _refused(tmp_path, tiny_c3d(params={("POINT", "SCALE"): (4, (0,), b"")}), "POINT:SCALE")
    _refused(tmp_path, tiny_c3d(params={("ANALOG", "GEN_SCALE"): (4, (0,), b"")}), "ANALOG:GEN_SCALE")
    _refused(tmp_path, tiny_c3d(params={("ANALOG", "USED"): _i16(-1)}), "ANALOG:USED")
    _refused(tmp_path, tiny_c3d(params={("POINT", "LABELS"): _i16(7)}), "POINT:LABELS")
    _refused(tmp_path, tiny_c3d(params={("POINT", "LABELS"): (-1, (1, 1, 1, 3), b"ABC")}), "POINT:LABELS")
    # a text parameter without dimensions, a bad type, too many dimensions
    _refused(tmp_path, tiny_c3d(params={("POINT", "UNITS"): (-1, (), b"")}), "POINT:UNITS")
    _refused(tmp_path, tiny_c3d(params={("POINT", "SCALE"): (3, (), b"\0\0\0")}), "POINT:SCALE")
    _refused(tmp_path, tiny_c3d(params={("POINT", "SCALE"): (4, (1,) * 8, b"\0\0\0\0")}), "POINT:SCALE")


def test_analog_channels_need_their_scales_and_data(tmp_path):
    analog = {("ANALOG", "USED"): _i16(2), ("ANALOG", "RATE"): _f32(200.0)}
    # 2 channels x 2 samples per frame, but no ANALOG:SCALE / OFFSET (ezc3d would index an empty vector)
    _refused(tmp_path, tiny_c3d(params=analog), "ANALOG:SCALE")
    full = {**analog, ("ANALOG", "SCALE"): (4, (2,), struct.pack("<2f", 1, 1)),
            ("ANALOG", "OFFSET"): (2, (2,), struct.pack("<2h", 0, 0))}
    # ... and with them, the data section must hold 4 frames x (3 points x 16 + 2 x 2 x 4 bytes)
    _refused(tmp_path, tiny_c3d(params=full), "POINT:FRAMES")
    lay = inspect_c3d(_write(tmp_path, tiny_c3d(params=full, extra=bytes(4 * 16))))
    assert (lay.analog_channels, lay.analog_per_frame) == (2, 2)
    _refused(tmp_path, tiny_c3d(params={**full, ("ANALOG", "RATE"): _f32(1e12)}), "ANALOG:RATE")


def test_entry_structure(tmp_path):
    good = tiny_c3d()
    start = 512 + 4
    # the first entry is the POINT group: name length 5, id -1, offset word at +7
    blob = bytearray(good)
    blob[start + 7:start + 9] = struct.pack("<H", 40)  # offset to the next entry does not match its size
    err = _refused(tmp_path, bytes(blob), "group 'POINT'")
    assert "offset" in err.message
    blob = bytearray(good)
    blob[start + 9] = 0xF0  # negative description length
    _refused(tmp_path, bytes(blob), "group 'POINT'")
    blob = bytearray(good)
    blob[start + 1] = 0  # group id 0
    with pytest.raises(InputError) as info:
        read_c3d(_write(tmp_path, bytes(blob)))
    assert "group id 0" in str(info.value)
    # a parameter list that runs off the end of the file
    with pytest.raises(InputError) as info:
        read_c3d(_write(tmp_path, good[:start + 40]))
    assert "past the end" in str(info.value)


def test_a_rotation_group_must_fit(tmp_path):
    rot = {("ROTATION", "USED"): _i16(2), ("ROTATION", "DATA_START"): _i16(3), ("ROTATION", "RATIO"): _i16(1)}
    _refused(tmp_path, tiny_c3d(params=rot), "ROTATION:DATA_START")
    _refused(tmp_path, tiny_c3d(params={("ROTATION", "USED"): _i16(1)}), "ROTATION:DATA_START")


# ---------------------------------------------------------------------------------------------- data values

def test_non_finite_and_absurd_coordinates_become_missing(tmp_path):
    coords = np.full((4, 3, 3), 800.0)
    coords[1, 0] = [np.nan, 0, 0]
    coords[2, 1] = [np.inf, 1, 1]
    coords[3, 2] = [1e30, 1, 1]  # 1e27 m
    coords[0, 2] = [MAX_COORD_M * 1000 * 0.5, 1, 1]  # far but possible
    cap = read_c3d(_write(tmp_path, tiny_c3d(coords=coords)), up_axis="Z")
    assert not cap.visible[1, 0] and not cap.visible[2, 1] and not cap.visible[3, 2]
    assert cap.visible[0, 2] and cap.visible.sum() == 12 - 3
    assert np.isfinite(cap.positions[cap.visible]).all() and np.isnan(cap.positions[~cap.visible]).all()


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(InputError):
        read_c3d(tmp_path / "nope.c3d")
    with pytest.raises(InputError):
        inspect_c3d(tmp_path)


# ---------------------------------------------------------------------------------------------- real files

def _real_files():
    return sorted(p for p in (SHARED / "c3d").rglob("*") if p.suffix.lower() == ".c3d") if SHARED.is_dir() else []


@pytest.mark.skipif(not SHARED.is_dir(), reason=f"real data not found at {SHARED}")
def test_every_real_file_passes_with_the_sizes_ezc3d_reads():
    ezc3d = pytest.importorskip("ezc3d")
    files = _real_files()
    assert len(files) >= 20
    for p in files:
        lay = inspect_c3d(p)
        c = ezc3d.c3d(str(p))
        assert c["data"]["points"].shape[1:] == (lay.points, lay.frames), p.name
        assert c["data"]["analogs"].shape[1:] == (lay.analog_channels, lay.frames * lay.analog_per_frame) or \
            lay.analog_channels == 0, p.name
