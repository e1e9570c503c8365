"""Damaged, hostile and half-written record files.

``Record.load`` either returns a record that passes every check or raises one
``RecordFormatError`` line naming what is wrong: never another exception, never an unpickled
object, never more inflating than its limit. ``Record.save`` is atomic: a failed save leaves the
previous file byte-identical and no temporary file behind. ``eshpc show`` of a damaged file
exits 2 with one line on stderr.
"""

from __future__ import annotations

import io
import json
import os
import struct
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import eshpc
from eshpc.sim import record as record_mod
from eshpc.sim.record import Record, RecordFormatError

# deterministic (the project requires it), no example database written into the repository
FUZZ = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# -- the real record every test damages ------------------------------------------
@dataclass(frozen=True)
class Good:
    rec: Record
    data: bytes  # the file Record.save wrote (deflated)
    members: dict  # entry name -> raw .npy bytes
    meta: dict  # the parsed metadata_json document

    @property
    def n(self) -> int:
        return len(self.rec)


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Good:
    p = eshpc.SystemParams()
    rec = eshpc.simulate(eshpc.QuadrotorSE3Controller(p), eshpc.swing_state(p), 0.2)
    path = rec.save(tmp_path_factory.mktemp("good") / "good.npz")
    data = path.read_bytes()
    members = _members(data)
    meta = json.loads(str(np.load(io.BytesIO(members["metadata_json.npy"]))))
    assert len(rec) > 10 and rec.controller and meta["events"] is not None
    return Good(rec, data, members, meta)


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """One file the property tests overwrite for each example (hypothesis and function-scoped
    fixtures do not mix)."""
    return tmp_path_factory.mktemp("fuzz") / "case.npz"


def _members(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        return {i.filename: zf.read(i) for i in zf.infolist()}


def _zip(members: dict[str, bytes], compression: int = zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=compression) as zf:
        for name, raw in members.items():
            zf.writestr(name, raw)
    return buf.getvalue()


def _npy(a, allow_pickle: bool = False) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asanyarray(a), allow_pickle=allow_pickle)
    return buf.getvalue()


def _arr(good: Good, name: str) -> np.ndarray:
    return np.load(io.BytesIO(good.members[name + ".npy"]))


def _with(good: Good, compression: int = zipfile.ZIP_DEFLATED, **replace) -> bytes:
    """The good record's zip with entries replaced (an array, a JSON text for metadata_json,
    raw bytes, or None to drop the entry)."""
    members = dict(good.members)
    for name, v in replace.items():
        key = name + ".npy"
        if v is None:
            members.pop(key, None)
        elif isinstance(v, bytes):
            members[key] = v
        elif name == "metadata_json" and isinstance(v, str):
            members[key] = _npy(np.array(v))
        else:
            members[key] = _npy(v)
    return _zip(members, compression)


def _meta_text(good: Good, **changes) -> str:
    meta = json.loads(json.dumps(good.meta))
    meta.update(changes)
    return json.dumps(meta)


def _load_or_refuse(path: Path, fuzzing: bool = True) -> Record | None:
    """A record that passes every documented check, or None for a one-line RecordFormatError;
    any other exception propagates (and fails the calling test)."""
    try:
        rec = Record.load(path)
    except RecordFormatError as exc:
        msg = str(exc)
        assert msg.strip() and "\n" not in msg and "Traceback" not in msg, msg
        if fuzzing:  # hypothesis --hypothesis-show-statistics shows what was refused and why
            event("refused: " + " ".join(msg[len(str(path)) + 2:].split()[:3]))
        return None
    if fuzzing:
        event("loaded")
    k = len(rec)
    assert k >= 1
    shapes = {"t": (k,), "x": (k, 22), "u": (k, 4), "s": (k,), "tension": (k,), "F_L": (k, 3),
              "F_Q": (k, 3), "tau_ext": (k, 3)}
    for name, shape in shapes.items():
        a = getattr(rec, name)
        assert isinstance(a, np.ndarray) and a.shape == shape, name
        assert a.dtype.kind == ("i" if name == "s" else "f"), name
    for name in ("t", "x", "u", "F_L", "F_Q", "tau_ext"):
        assert np.isfinite(getattr(rec, name)).all(), name
    assert set(np.unique(rec.s).tolist()) <= {0, 1}
    assert (np.diff(rec.t) >= 0).all()
    assert isinstance(rec.metadata, dict) and isinstance(rec.events, list)
    assert all(isinstance(e, dict) and isinstance(e.get("kind"), str) for e in rec.events)
    rec.impacts()
    if rec.controller:
        kc = rec.controller["t"].shape
        assert len(kc) == 1 and np.isfinite(rec.controller["t"]).all()
        for key, v in rec.controller.items():
            assert isinstance(key, str) and v.dtype.kind == "f" and v.shape[:1] == kc, key
    return rec


def test_the_good_record_loads(good, scratch):
    scratch.write_bytes(good.data)
    back = _load_or_refuse(scratch, fuzzing=False)
    assert back is not None and len(back) == good.n
    np.testing.assert_array_equal(back.x, good.rec.x)
    scratch.write_bytes(_zip(good.members, zipfile.ZIP_STORED))  # np.savez (uncompressed) is fine too
    assert _load_or_refuse(scratch, fuzzing=False) is not None
    scratch.write_bytes(_with(good, x=_arr(good, "x").astype(">f4"), s=_arr(good, "s").astype(np.uint16)))
    back = _load_or_refuse(scratch, fuzzing=False)  # other float / integer widths are still numbers
    assert back is not None and back.x.dtype == np.float64 and back.s.dtype == np.int8


# -- property-based: random damage ------------------------------------------------
_positions = st.one_of(st.integers(0, 2**31), st.integers(-400, -1), st.integers(0, 200))
_byte_damage = st.one_of(
    st.tuples(st.just("xor"), st.lists(st.tuples(_positions, st.integers(1, 255)), min_size=1, max_size=6)),
    st.tuples(st.just("overwrite"), _positions, st.binary(min_size=1, max_size=48)),
    st.tuples(st.just("truncate"), _positions),
    st.tuples(st.just("insert"), _positions, st.binary(min_size=1, max_size=16)),
)


def _damage(data: bytes, how) -> bytes:
    b = bytearray(data)
    n = len(b)
    kind = how[0]
    if kind == "xor":
        for pos, mask in how[1]:
            b[pos % n] ^= mask
    elif kind == "overwrite":
        pos = how[1] % n
        b[pos:pos + len(how[2])] = how[2]
    elif kind == "truncate":
        del b[how[1] % n:]
    else:
        pos = how[1] % n
        b[pos:pos] = how[2]
    return bytes(b)


@FUZZ
@given(how=_byte_damage, stored=st.booleans())
def test_random_byte_damage_loads_cleanly_or_is_refused(good, scratch, how, stored):
    data = _zip(good.members, zipfile.ZIP_STORED) if stored else good.data
    damaged = _damage(data, how)
    scratch.write_bytes(damaged)
    rec = _load_or_refuse(scratch)
    if rec is not None and damaged != data:  # what survives damage is the original, or passes every check
        assert len(rec) >= 1


_DTYPES = ["int8", "int16", "int64", "uint8", "float16", "float32", ">f8", "longdouble", "complex128", "bool",
           "U4", "S4", "datetime64[s]", "object"]
_SPECIALS = [np.nan, np.inf, -np.inf, 300, -1, 2, 1e308, 0.5]


@st.composite
def _array_damage(draw, good_names):
    name = draw(st.sampled_from(good_names))
    op = draw(st.sampled_from(["dtype", "shape", "value", "s300", "empty", "all_empty", "drop", "extra",
                               "junk_bytes", "scalar"]))
    return name, op, draw(st.sampled_from(_DTYPES)), draw(st.integers(0, 10**6)), \
        draw(st.sampled_from(_SPECIALS)), draw(st.binary(max_size=64))


def _mutate_arrays(good: Good, damage) -> bytes:
    name, op, dtype, i, special, junk = damage
    members = dict(good.members)
    key = name + ".npy"
    a = np.load(io.BytesIO(members[key]))
    if op == "dtype":
        b = a.astype(dtype) if dtype != "object" else a.astype(object)
        members[key] = _npy(b, allow_pickle=dtype == "object")
    elif op == "shape":
        variants = [a[:-1], np.concatenate([a, a[:1]]), a.T, a.reshape(-1), a[..., None], a[:, :-1] if a.ndim > 1
                    else a[None], np.stack([a, a])]
        members[key] = _npy(variants[i % len(variants)])
    elif op == "value":
        b = a.astype(float) if a.dtype.kind != "f" else a.copy()
        if b.size:
            b.reshape(-1)[i % b.size] = special
        members[key] = _npy(b.astype(a.dtype) if a.dtype.kind in "iu" and np.isfinite(special)
                            and abs(special) < 128 else b)
    elif op == "s300":
        members["s.npy"] = _npy(np.full(good.n, 300, dtype=np.int16))
    elif op == "empty":
        members[key] = _npy(a[:0])
    elif op == "all_empty":
        for n in ("t", "x", "u", "s", "tension", "F_L", "F_Q", "tau_ext"):
            members[n + ".npy"] = _npy(_arr(good, n)[:0])
    elif op == "drop":
        members.pop(key)
    elif op == "extra":
        extra = ["ctrl__extra.npy", "junk.npy", "readme.txt", "x.npy/", "ctrl__t.npy.npy"][i % 5]
        members[extra] = _npy(a)
    elif op == "junk_bytes":
        members[key] = members[key][:i % 200] + junk
    elif op == "scalar":
        members[key] = _npy(np.float64(special))
    return _zip(members)


_JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                     lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=6), kids, max_size=4),
                     max_leaves=12)


@st.composite
def _meta_damage(draw, meta: dict):
    m = json.loads(json.dumps(meta))
    op = draw(st.sampled_from(["top", "key", "metadata_key", "plant_params", "event", "event_field", "controller_keys",
                               "deep", "text", "truncate", "not_a_string"]))
    if op == "top":
        return json.dumps(draw(_JSON))
    if op == "key":
        m[draw(st.sampled_from(["format", "events", "metadata", "controller_keys", "other"]))] = draw(_JSON)
    elif op == "metadata_key":
        m["metadata"][draw(st.sampled_from([*m["metadata"], "plant_params", "seed"]))] = draw(_JSON)
    elif op == "plant_params":
        m["metadata"]["plant_params"][draw(st.sampled_from([*m["metadata"]["plant_params"], "new"]))] = draw(_JSON)
    elif op == "event":
        m["events"].insert(draw(st.integers(0, len(m["events"]))), draw(_JSON))
    elif op == "event_field":
        m["events"].append({"kind": "impact", "t": 0.1})
        e = m["events"][draw(st.integers(0, len(m["events"]) - 1))]
        e[draw(st.sampled_from(["kind", "t", "other"]))] = draw(_JSON)
    elif op == "controller_keys":
        keys = m["controller_keys"]
        what = draw(st.sampled_from(["append", "drop", "dup", "replace"]))
        if what == "append":
            keys.append(draw(_JSON))
        elif what == "drop" and keys:
            keys.pop(draw(st.integers(0, len(keys) - 1)))
        elif what == "dup" and keys:
            keys.append(keys[0])
        else:
            keys[:] = draw(st.lists(st.text(max_size=6), max_size=3))
    elif op == "deep":
        depth = draw(st.sampled_from([70, 1000, 100_000]))
        opener, closer = draw(st.sampled_from([("[", "]"), ('{"a":', "}")]))
        inner = opener * depth + "1" + closer * depth
        if draw(st.booleans()):
            return inner if draw(st.booleans()) else opener * depth
        m["metadata"]["deep"] = "@@"
        return json.dumps(m).replace('"@@"', inner)
    elif op == "text":
        return draw(st.text(max_size=40))
    elif op == "truncate":
        text = json.dumps(m)
        return text[:draw(st.integers(0, len(text) - 1))]
    else:
        return draw(st.sampled_from([np.arange(3), np.array(b"{}"), np.array(["{}", "{}"]), np.float64(1)]))
    return json.dumps(m)


@FUZZ
@given(data=st.data())
def test_damaged_arrays_load_cleanly_or_are_refused(good, scratch, data):
    names = sorted(n[:-4] for n in good.members if n != "metadata_json.npy")
    damage = data.draw(_array_damage(names))
    scratch.write_bytes(_mutate_arrays(good, damage))
    _load_or_refuse(scratch)


@FUZZ
@given(data=st.data())
def test_damaged_metadata_loads_cleanly_or_is_refused(good, scratch, data):
    text = data.draw(_meta_damage(good.meta))
    scratch.write_bytes(_with(good, metadata_json=text))
    _load_or_refuse(scratch)


# -- each problem once, by name -----------------------------------------------------
def _deflate_damaged(good: Good) -> bytes:
    """The good file with x.npy's deflate stream made invalid (block type 3 at its start)."""
    b = bytearray(good.data)
    with zipfile.ZipFile(io.BytesIO(good.data)) as zf:
        info = zf.getinfo("x.npy")
    name_len, extra_len = struct.unpack("<HH", b[info.header_offset + 26:info.header_offset + 30])
    start = info.header_offset + 30 + name_len + extra_len
    b[start:start + 4] = b"\xff\xff\xff\xff"
    return bytes(b)


def _cases():
    """name -> (build the damaged file from the Good record, what the error must say)."""
    return {
        "deflate_stream": (lambda g: _deflate_damaged(g), r"'x'.*damaged.*(zlib|Error)"),
        "truncated": (lambda g: g.data[:len(g.data) // 2], "not a readable"),
        "deep_json": (lambda g: _with(g, metadata_json="[" * 100_000), "metadata_json.*nests"),
        "deep_json_inside": (lambda g: _with(g, metadata_json=_meta_text(g).replace(
            '"metadata": {', '"metadata": {"deep": ' + "[" * 5000 + "]" * 5000 + ", ")), "nests"),
        "events_not_a_list": (lambda g: _with(g, metadata_json=_meta_text(g, events="boom")), "events"),
        "event_not_an_object": (lambda g: _with(g, metadata_json=_meta_text(g, events=[1, 2])), "event 0"),
        "event_kind_not_a_string": (lambda g: _with(g, metadata_json=_meta_text(g, events=[{"kind": 3}])), "kind"),
        "event_t_not_a_number": (lambda g: _with(g, metadata_json=_meta_text(g, events=[{"kind": "x", "t": "0"}])),
                                 "event 0.*t"),
        "controller_keys_a_string": (lambda g: _with(g, metadata_json=_meta_text(g, controller_keys="t")),
                                     "controller_keys"),
        "controller_keys_numbers": (lambda g: _with(g, metadata_json=_meta_text(g, controller_keys=[1])),
                                    "controller_keys"),
        "controller_keys_twice": (lambda g: _with(g, metadata_json=_meta_text(g, controller_keys=["t", "t"])),
                                  "controller_keys"),
        "controller_key_without_entry": (lambda g: _with(g, metadata_json=_meta_text(
            g, controller_keys=[*g.meta["controller_keys"], "ghost"])), "ghost"),
        "controller_entry_without_key": (lambda g: _with(g, ctrl__ghost=np.zeros(3)), "ghost"),
        "controller_wrong_length": (lambda g: _with(g, ctrl__step_ms=_arr(g, "ctrl__step_ms")[:-1]), "step_ms"),
        "metadata_a_list": (lambda g: _with(g, metadata_json=_meta_text(g, metadata=[1, 2])),
                            "metadata is a JSON list"),
        "document_a_list": (lambda g: _with(g, metadata_json="[1, 2]"), "metadata_json.*list"),
        "plant_params_a_list": (lambda g: _with(g, metadata_json=_meta_text(
            g, metadata={**g.meta["metadata"], "plant_params": [1]})), "plant_params"),
        "plant_length_a_string": (lambda g: _with(g, metadata_json=_meta_text(
            g, metadata={**g.meta["metadata"], "plant_params": {**g.meta["metadata"]["plant_params"], "l": "long"}})),
            "plant_params 'l'"),
        "metadata_not_json": (lambda g: _with(g, metadata_json="{nope"), "not valid JSON"),
        "metadata_numbers": (lambda g: _with(g, metadata_json=np.arange(3)), "metadata_json"),
        "zero_length": (lambda g: _with(g, **{n: _arr(g, n)[:0] for n in ("t", "x", "u", "s", "tension", "F_L",
                                                                           "F_Q", "tau_ext")}), "'t' is empty"),
        "string_data": (lambda g: _with(g, x=_arr(g, "x").astype("U8")), "'x'.*dtype"),
        "bytes_data": (lambda g: _with(g, t=_arr(g, "t").astype("S8")), "'t'.*dtype"),
        "complex_data": (lambda g: _with(g, u=_arr(g, "u").astype(complex)), "'u'.*dtype"),
        "s_is_300": (lambda g: _with(g, s=np.full(g.n, 300, dtype=np.int16)), "'s'.*300"),
        "s_is_float": (lambda g: _with(g, s=_arr(g, "s").astype(float)), "'s'.*integer"),
        "nan_in_x": (lambda g: _with(g, x=np.where(np.arange(22) == 3, np.nan, _arr(g, "x"))), "'x'.*finite"),
        "inf_in_t": (lambda g: _with(g, t=np.r_[_arr(g, "t")[:-1], np.inf]), "'t'.*finite"),
        "x_overflows_float64": (lambda g: _with(g, x=_arr(g, "x").astype(np.longdouble) * np.longdouble("1e400")),
                                "'x'.*finite"),
        "nan_in_u": (lambda g: _with(g, u=_arr(g, "u") * np.nan), "'u'.*finite"),
        "t_backwards": (lambda g: _with(g, t=_arr(g, "t")[::-1].copy()), "'t' goes backwards"),
        "x_wrong_width": (lambda g: _with(g, x=_arr(g, "x")[:, :21]), r"'x'.*shape"),
        "u_short": (lambda g: _with(g, u=_arr(g, "u")[:-1]), r"'u'.*shape"),
        "t_two_dim": (lambda g: _with(g, t=_arr(g, "t")[:, None]), r"'t'.*shape"),
        "missing_array": (lambda g: _with(g, tension=None), "lacks"),
        "extra_entry": (lambda g: _with(g, junk=np.zeros(2)), "unexpected entry 'junk'"),
        "empty_entry_name": (lambda g: _nameless_entry(g), "unexpected entry ''"),
        "folder_entry": (lambda g: _zip({**g.members, "x.npy/": b""}), "unexpected entry 'x.npy/'"),
        "non_npy_entry": (lambda g: _zip({**g.members, "notes.txt": b"hi"}), "unexpected entry"),
        "wrong_format": (lambda g: _with(g, metadata_json=_meta_text(g, format="eshpc-record/9")), "unsupported"),
        "header_lies": (lambda g: _with(g, x=_lying_npy()), r"'x'.*declares"),
    }


def _nameless_entry(good: Good) -> bytes:
    """The good zip plus an entry whose name is empty in the zip's directory (zipfile cannot write
    one: the one-letter name is turned into a one-byte extra field)."""
    b = bytearray(_zip({**good.members, "Z": b"?"}))
    with zipfile.ZipFile(io.BytesIO(bytes(b))) as zf:
        pos = zf.start_dir
    while True:
        n, m = struct.unpack("<HH", b[pos + 28:pos + 32])
        if b[pos + 46:pos + 46 + n] == b"Z":
            b[pos + 28:pos + 32] = struct.pack("<HH", 0, m + 1)
            return bytes(b)
        pos += 46 + n + m + struct.unpack("<H", b[pos + 32:pos + 34])[0]


def _lying_npy() -> bytes:
    """A .npy header declaring 10**12 float64 (8 TB) followed by 8 bytes: np.load alone would
    try to allocate it all."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)})
    return buf.getvalue() + b"\0" * 8


CASES = _cases()


@pytest.mark.parametrize("case", sorted(CASES))
def test_each_known_problem_is_one_clear_record_format_error(good, tmp_path, case):
    build, words = CASES[case]
    path = tmp_path / "damaged.npz"
    path.write_bytes(build(good))
    with pytest.raises(RecordFormatError, match=words) as err:
        Record.load(path)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(str(path)), msg


def test_folder_and_missing_file_say_so(tmp_path):
    with pytest.raises(RecordFormatError, match="is a folder"):
        Record.load(tmp_path)
    with pytest.raises(RecordFormatError, match="no such file"):
        Record.load(tmp_path / "absent.npz")


# -- no pickle, ever --------------------------------------------------------------
def _plant_marker(path: str) -> int:
    """What unpickling the planted object would run: it leaves a marker file."""
    Path(path).write_text("unpickled")
    return 0


class _Planted:
    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return _plant_marker, (self.marker,)


@pytest.mark.parametrize("entry", ["t", "x", "metadata_json", "ctrl__t"])
def test_a_planted_pickle_is_never_unpickled(good, tmp_path, entry):
    control, marker = tmp_path / "control", tmp_path / "marker"
    evil = _npy(np.array([_Planted(control)] * good.n, dtype=object), allow_pickle=True)
    np.load(io.BytesIO(evil), allow_pickle=True)  # the payload is live: unpickling it runs code
    assert control.exists()
    evil = _npy(np.array([_Planted(marker)] * good.n, dtype=object), allow_pickle=True)
    path = tmp_path / "evil.npz"
    path.write_bytes(_with(good, **{entry: evil}))
    with pytest.raises(RecordFormatError, match="Python objects"):
        Record.load(path)
    assert not marker.exists()


# -- decompression bombs ----------------------------------------------------------
def _opened_entries(monkeypatch) -> list[str]:
    opened: list[str] = []
    real_open = zipfile.ZipFile.open

    def spy(self, name, *args, **kwargs):
        opened.append(getattr(name, "filename", name))
        return real_open(self, name, *args, **kwargs)

    monkeypatch.setattr(zipfile.ZipFile, "open", spy)
    return opened


def test_a_decompression_bomb_is_refused_before_inflating(good, tmp_path, monkeypatch):
    monkeypatch.setattr(record_mod, "MAX_UNCOMPRESSED_BYTES", 2**20)
    bomb = tmp_path / "bomb.npz"
    bomb.write_bytes(_with(good, x=np.zeros((60_000, 22))))  # 10.6 MB of zeros
    assert bomb.stat().st_size < 200_000
    opened = _opened_entries(monkeypatch)
    with pytest.raises(RecordFormatError, match=r"'x' would inflate to \d+ bytes, more than the limit of 1048576"):
        Record.load(bomb)
    assert opened == []  # refused from the zip's directory, nothing inflated


def test_many_entries_over_the_total_are_refused_before_inflating(good, tmp_path, monkeypatch):
    monkeypatch.setattr(record_mod, "MAX_UNCOMPRESSED_BYTES", 2**20)
    path = tmp_path / "many.npz"
    path.write_bytes(_with(good, ctrl__a=np.zeros(80_000), ctrl__b=np.zeros(80_000)))  # 0.64 MB each
    opened = _opened_entries(monkeypatch)
    with pytest.raises(RecordFormatError, match="more than the limit of 1048576 bytes"):
        Record.load(path)
    assert opened == []


def test_a_declared_huge_size_is_refused_at_the_real_limit(good, tmp_path, monkeypatch):
    """The zip directory claims x.npy inflates to 600 MiB (over the 512 MiB default)."""
    assert record_mod.MAX_UNCOMPRESSED_BYTES == 512 * 2**20
    b = bytearray(good.data)
    with zipfile.ZipFile(io.BytesIO(good.data)) as zf:
        pos = zf.start_dir
        for _ in zf.infolist():
            assert b[pos:pos + 4] == b"PK\x01\x02"
            n, m, k = struct.unpack("<HHH", b[pos + 28:pos + 34])
            if b[pos + 46:pos + 46 + n] == b"x.npy":
                # zip64 entries keep the real size in the extra field: patch it there too
                b[pos + 24:pos + 28] = struct.pack("<I", 600 * 2**20)
                extra = pos + 46 + n
                end = extra + m
                while extra < end:
                    tag, size = struct.unpack("<HH", b[extra:extra + 4])
                    if tag == 1:
                        b[extra + 4:extra + 12] = struct.pack("<Q", 600 * 2**20)
                    extra += 4 + size
            pos += 46 + n + m + k
    path = tmp_path / "claims.npz"
    path.write_bytes(bytes(b))
    with zipfile.ZipFile(path) as zf:
        assert zf.getinfo("x.npy").file_size == 600 * 2**20
    opened = _opened_entries(monkeypatch)
    with pytest.raises(RecordFormatError, match="'x' would inflate to 629145600 bytes"):
        Record.load(path)
    assert opened == []


# -- atomic save ------------------------------------------------------------------
def test_a_failed_save_keeps_the_previous_file(good, tmp_path, monkeypatch):
    target = good.rec.save(tmp_path / "run.npz")
    before = target.read_bytes()
    real = np.lib.format.write_array
    calls, seen_partial = [], []

    def failing(fp, array, *args, **kwargs):
        calls.append(1)
        if len(calls) == 4:  # three arrays written, then the disk fills up
            seen_partial.extend(p.stat().st_size for p in tmp_path.iterdir() if p.name.endswith(".tmp"))
            raise OSError(28, "No space left on device")
        return real(fp, array, *args, **kwargs)

    monkeypatch.setattr(np.lib.format, "write_array", failing)
    with pytest.raises(OSError, match="No space left"):
        good.rec.save(target)
    assert seen_partial and seen_partial[0] > 0  # a partial temporary file existed mid-save
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.npz"]


def test_a_failed_first_save_leaves_nothing(good, tmp_path, monkeypatch):
    def broken(fh, *args, **kwargs):
        fh.write(b"PK\x03\x04 half a zip")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(KeyboardInterrupt):
        good.rec.save(tmp_path / "run")
    assert list(tmp_path.iterdir()) == []


def test_save_replaces_the_previous_file_and_keeps_the_suffix_rule(good, tmp_path):
    old = tmp_path / "run.npz"
    old.write_bytes(b"an older, unreadable record")
    assert good.rec.save(tmp_path / "run") == old
    assert len(Record.load(old)) == good.n
    assert good.rec.save(tmp_path / "run.v2") == tmp_path / "run.v2.npz"
    assert good.rec.save(tmp_path / "sub" / "r.npz") == tmp_path / "sub" / "r.npz"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.npz", "run.v2.npz", "sub"]


def test_save_refuses_what_load_would_refuse(good, tmp_path):
    target = good.rec.save(tmp_path / "run.npz")
    before = target.read_bytes()
    bad = Record(**{n: getattr(good.rec, n) for n in ("t", "x", "u", "s", "tension", "F_L", "F_Q", "tau_ext")},
                 controller=dict(good.rec.controller), events=[{"kind": 1}], metadata={})
    with pytest.raises(RecordFormatError, match="cannot save record: event 0"):
        bad.save(target)
    bad.events = []
    bad.x = bad.x.copy()
    bad.x[0, 0] = np.nan
    with pytest.raises(RecordFormatError, match="cannot save record: field 'x'"):
        bad.save(target)
    assert target.read_bytes() == before
    with pytest.raises(RecordFormatError, match="'s'.*300"):  # no silent int8 wrap to 44
        Record(**{n: getattr(good.rec, n) for n in ("t", "x", "u", "tension", "F_L", "F_Q", "tau_ext")},
               s=np.full(good.n, 300))


# -- the command line -------------------------------------------------------------
@pytest.mark.parametrize("damage", ["truncated", "s_is_300", "plant_length_a_string", "folder"])
def test_show_of_a_damaged_record_exits_2_with_one_line(good, tmp_path, damage):
    path = tmp_path / "damaged.npz"
    if damage == "folder":
        path.mkdir()
    else:
        path.write_bytes(CASES[damage][0](good))
    r = subprocess.run([sys.executable, "-m", "eshpc", "show", str(path)], check=False, capture_output=True, text=True,
                       timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("eshpc show: error:"), r.stderr


def test_show_of_the_good_record_summarises_it(good, tmp_path):
    path = tmp_path / "good.npz"
    path.write_bytes(good.data)
    r = subprocess.run([sys.executable, "-m", "eshpc", "show", str(path)], check=False, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["samples"] == good.n
