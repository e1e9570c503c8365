"""A flight's record: what happened, saved as ``.npz`` with JSON metadata inside.

Only plain numeric arrays and one JSON string are stored (``allow_pickle=False``
on both save and load), so loading a record never executes code.

:meth:`Record.load` trusts nothing in the file: it checks the zip's entries (names, compression,
declared sizes, at most :data:`MAX_UNCOMPRESSED_BYTES` in all) and every array's ``.npy`` header
(dtype, shape, that the declared data matches the entry's size) before inflating anything, then
every field's type, shape, length and values; whatever is wrong is reported as one
:class:`RecordFormatError` line naming the field. :meth:`Record.save` runs the same checks (so it
never writes a file ``load`` would refuse) and writes atomically: the previous file survives a
failed save and no partial file is left behind.
"""

from __future__ import annotations

import json
import math
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from eshpc.atomic import atomic_write
from eshpc.state import NU, NX

__all__ = [
    "FORMAT",
    "MAX_ENTRIES",
    "MAX_JSON_DEPTH",
    "MAX_METADATA_BYTES",
    "MAX_UNCOMPRESSED_BYTES",
    "Record",
    "RecordFormatError",
]

#: format tag written into every saved record; :meth:`Record.load` refuses any other
FORMAT = "eshpc-record/1"
#: most bytes a record may inflate to, per entry and in total (512 MiB, about 50 minutes of a
#: 500 Hz flight); :meth:`Record.load` refuses a larger file before decompressing anything
MAX_UNCOMPRESSED_BYTES = 512 * 2**20
#: most bytes the ``metadata_json`` entry may inflate to (64 MiB: 16 M characters)
MAX_METADATA_BYTES = 64 * 2**20
#: most entries (arrays) a record's zip may hold
MAX_ENTRIES = 4096
#: deepest nesting of ``[`` / ``{`` allowed in the metadata JSON document (the whole document,
#: so ``metadata`` itself may nest one level less)
MAX_JSON_DEPTH = 64

_ARRAYS = {"t": 1, "x": NX, "u": NU, "s": 1, "tension": 1, "F_L": 3, "F_Q": 3, "tau_ext": 3}
#: plant-rate arrays that must hold finite numbers only (``tension`` may be inf / NaN on a
#: diverging flight; controller diagnostics other than their ``t`` are NaN-padded by design)
_FINITE = ("t", "x", "u", "F_L", "F_Q", "tau_ext")
_CTRL = "ctrl__"
_META = "metadata_json"
#: what reading a damaged zip / .npy can raise: zipfile.BadZipFile, zlib.error, EOFError, OSError,
#: struct.error, UnicodeDecodeError, ValueError, KeyError, RuntimeError (encrypted entries),
#: RecursionError, OverflowError, MemoryError, and from numpy's header parser also
#: tokenize.TokenError and SyntaxError: the set is not documented, so the few lines that hand
#: untrusted bytes to zipfile / numpy catch any Exception and name the entry
_READ_ERRORS = (Exception,)
#: a JSON string (the closing quote optional, so an unterminated one cannot make the scan quadratic)
_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"?', re.DOTALL)


class RecordFormatError(ValueError):
    """A file is not a readable eshpc record."""


def _one_line(text: object, limit: int = 300) -> str:
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[:limit - 3] + "..."


def _exc_text(exc: BaseException) -> str:
    msg = _one_line(exc)
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__


@dataclass
class Record:
    """Time series at the plant rate plus controller diagnostics at the control rate.

    t [s], x (N, 22) true states, u (N, 4) inputs applied from t[k] on, s (N,) true
    mode, tension (N,) [N], F_L, F_Q (N, 3) [N] and tau_ext (N, 3) [N m] disturbances,
    ``controller``: dict of arrays sampled at ``controller['t']``, ``events``: list of
    dicts (impacts, mode switches, controller failures), ``metadata``: parameters,
    seed, versions and anything the experiment adds.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    s: np.ndarray
    tension: np.ndarray
    F_L: np.ndarray
    F_Q: np.ndarray
    tau_ext: np.ndarray
    controller: dict = field(default_factory=dict)
    events: list = field(default_factory=list)
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = None
        for name, width in _ARRAYS.items():
            if name == "s":
                flat = np.asarray(self.s).reshape(-1)
                wrong = ~np.isin(flat, (0, 1))
                if wrong.any():  # the cast to int8 would wrap 300 to 44 silently
                    bad = flat[wrong][:1].tolist()[0]
                    raise RecordFormatError(f"record field 's' holds {bad!r}; the mode must be 0 (slack) or 1 (taut)")
            a = np.asarray(getattr(self, name), dtype=np.int8 if name == "s" else float)
            if width == 1:
                a = a.reshape(-1)
            if n is None:
                n = a.shape[0]
            expected = (n,) if width == 1 else (n, width)
            if a.shape != expected:
                raise RecordFormatError(f"record field {name!r} has shape {a.shape}, expected {expected}")
            setattr(self, name, a)
        if self.controller:
            tc = np.asarray(self.controller.get("t", []), dtype=float)
            for k, v in list(self.controller.items()):
                v = np.asarray(v, dtype=float)
                if v.shape[:1] != tc.shape[:1]:
                    raise RecordFormatError(
                        f"controller diagnostic {k!r} has {v.shape[:1]} samples, controller 't' has {tc.shape[:1]}")
                self.controller[k] = v

    def __len__(self) -> int:
        return self.t.shape[0]

    def impacts(self) -> list[dict]:
        """The events of kind ``impact`` (slack -> taut) among ``events``."""
        return [e for e in self.events if e.get("kind") == "impact"]

    # -- persistence ---------------------------------------------------------
    def save(self, path: Path | str) -> Path:
        """Write ``path`` (``.npz`` appended if missing) atomically; returns the path.

        The record is first checked as :meth:`load` would check it (a record ``load`` would
        refuse raises :class:`RecordFormatError` and nothing is written), then written to a
        temporary file beside ``path`` and renamed onto it: a failed save leaves any previous
        file untouched and no temporary file behind."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        bad_keys = [k for k in self.controller if not isinstance(k, str)]
        if bad_keys:
            raise RecordFormatError(f"cannot save record: controller keys must be strings, got {bad_keys[0]!r}")
        meta = {"format": FORMAT, "events": self.events, "metadata": self.metadata,
                "controller_keys": sorted(self.controller)}
        try:
            meta_json = json.dumps(meta, allow_nan=True, default=_json_default)
        except (TypeError, ValueError, RecursionError) as exc:
            raise ValueError(f"record metadata is not JSON-serialisable: {_one_line(exc)}") from None
        arrays = {name: np.asarray(getattr(self, name)) for name in _ARRAYS}
        ctrl = {k: np.asarray(v) for k, v in self.controller.items()}
        try:
            if len(meta_json) * 4 > MAX_METADATA_BYTES:
                raise RecordFormatError(f"metadata is {len(meta_json) * 4} bytes as stored, more than the "
                                        f"{MAX_METADATA_BYTES} bytes Record.load accepts")
            _parse_meta(meta_json)
            for name, a in arrays.items():
                _check_header(name, a.dtype, a.shape)
            for k, v in ctrl.items():
                _check_header(_CTRL + k, v.dtype, v.shape)
            _check_shapes({n: a.shape for n, a in arrays.items()}, {k: v.shape for k, v in ctrl.items()})
            _check_values(arrays, ctrl)
            total = sum(a.nbytes + 256 for a in (*arrays.values(), *ctrl.values()))
            if total > MAX_UNCOMPRESSED_BYTES:
                raise RecordFormatError(f"the record's arrays take {total} bytes, more than the "
                                        f"{MAX_UNCOMPRESSED_BYTES} bytes Record.load accepts")
        except RecordFormatError as exc:
            raise RecordFormatError(f"cannot save record: {exc}") from None
        members = dict(arrays)
        members.update({_CTRL + k: v for k, v in ctrl.items()})
        members[_META] = np.array(meta_json)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(path, "wb") as fh:
            np.savez_compressed(fh, allow_pickle=False, **members)
        return path

    @classmethod
    def load(cls, path: Path | str) -> Record:
        """Read a record written by :meth:`save`; anything else raises
        :class:`RecordFormatError` (one line: the file, the field, what is wrong).

        Checked before anything is inflated: the file is a zip of ``.npy`` entries, stored or
        deflated, not encrypted, no duplicates, at most :data:`MAX_ENTRIES`; each entry and their
        total declare at most :data:`MAX_UNCOMPRESSED_BYTES` (``metadata_json`` at most
        :data:`MAX_METADATA_BYTES`); each ``.npy`` header declares a plain dtype (no Python
        objects: nothing is ever unpickled), the right shape and exactly as many bytes as the
        entry holds. Then the fields:

        * ``t``, ``x``, ``u``, ``tension``, ``F_L``, ``F_Q``, ``tau_ext``: float arrays of
          shapes (K,), (K, 22), (K, 4), (K,), (K, 3), (K, 3), (K, 3) with K >= 1 samples;
          ``t``, ``x``, ``u``, ``F_L``, ``F_Q``, ``tau_ext`` finite, ``t`` non-decreasing
          (``tension`` may be inf / NaN: a diverging flight).
        * ``s``: an integer array of shape (K,) holding only 0 and 1.
        * ``metadata_json``: one string, a JSON object nested at most :data:`MAX_JSON_DEPTH`
          deep with ``format`` equal to :data:`FORMAT`; its ``metadata`` a JSON object (its
          ``plant_params``, if present, an object of numbers and lists of numbers), ``events``
          a list of objects each with a string ``kind`` (and a finite number ``t`` if it has
          one), ``controller_keys`` a list of distinct strings.
        * one ``ctrl__<key>`` float array per controller key and no other; if there are any,
          ``t`` among them, finite, non-decreasing, shape (Kc,), and every other of shape
          (Kc, ...) (values may be NaN: diagnostics are NaN-padded).

        A missing file or a folder is a :class:`RecordFormatError` too (saying so).
        """
        path = Path(path)
        if path.is_dir():
            raise RecordFormatError(f"{path} is a folder; give the .npz file of a record")
        if not path.exists():
            raise RecordFormatError(f"{path}: no such file")
        if not path.is_file():
            raise RecordFormatError(f"{path} is not a regular file; give the .npz file of a record")
        try:
            with open(path, "rb") as fh:
                if not zipfile.is_zipfile(fh):
                    raise RecordFormatError("not a readable .npz file (not a zip archive)")
                fh.seek(0)
                try:
                    zf = zipfile.ZipFile(fh)
                except _READ_ERRORS as exc:
                    raise RecordFormatError(f"not a readable .npz file ({_exc_text(exc)})") from None
                with zf:
                    fields = _read_record(zf)
        except RecordFormatError as exc:
            raise RecordFormatError(f"{path}: {_one_line(exc, 500)}") from None
        except OSError as exc:
            raise RecordFormatError(f"{path}: cannot read the file ({_exc_text(exc)})") from None
        arrays, ctrl, meta = fields
        return cls(**arrays, controller=ctrl, events=meta["events"], metadata=meta["metadata"])


# -- reading and checking ------------------------------------------------------
def _read_record(zf: zipfile.ZipFile) -> tuple[dict, dict, dict]:
    """The checked arrays, controller arrays and metadata of an open record zip."""
    infos = _check_entries(zf)
    if _META not in infos:
        raise RecordFormatError(f"not an eshpc record (no {_META} entry)")
    headers = {name: _read_header(zf, info, name) for name, info in infos.items()}
    dtype, shape = headers[_META]
    if dtype.kind != "U" or shape != ():
        raise RecordFormatError(f"entry {_META!r} is a {dtype} array of shape {shape}, expected one string")
    meta = _parse_meta(_read_array(zf, infos[_META], _META).item())
    missing = [k for k in _ARRAYS if k not in infos]
    if missing:
        raise RecordFormatError(f"record lacks arrays {missing}")
    keys = meta["controller_keys"]
    ctrl_entries = sorted(n[len(_CTRL):] for n in infos if n.startswith(_CTRL))
    absent = [k for k in keys if _CTRL + k not in infos]
    if absent:
        raise RecordFormatError(f"controller_keys lists {absent[0]!r} but there is no {_CTRL + absent[0]!r} entry")
    extra = [n for n in infos if n != _META and n not in _ARRAYS
             and not (n.startswith(_CTRL) and n[len(_CTRL):] in keys)]
    if extra:
        raise RecordFormatError(f"unexpected entry {_one_line(repr(extra[0]), 80)} (controller_keys lists "
                                f"{_one_line(sorted(keys), 120)}, the file holds controller entries "
                                f"{_one_line(ctrl_entries, 120)})")
    for name in (*_ARRAYS, *(_CTRL + k for k in keys)):
        _check_header(name, *headers[name])
    _check_shapes({n: headers[n][1] for n in _ARRAYS}, {k: headers[_CTRL + k][1] for k in keys})
    with np.errstate(over="ignore"):  # a long double too large for a float64 becomes inf: refused below
        arrays = {n: _read_array(zf, infos[n], n) for n in _ARRAYS}
        arrays = {n: a if n == "s" else a.astype(np.float64, copy=False) for n, a in arrays.items()}
        ctrl = {k: _read_array(zf, infos[_CTRL + k], _CTRL + k).astype(np.float64, copy=False) for k in keys}
    _check_values(arrays, ctrl)
    return arrays, ctrl, meta


def _check_entries(zf: zipfile.ZipFile) -> dict[str, zipfile.ZipInfo]:
    """Entry name (without ``.npy``) -> info, after checking names and declared sizes."""
    infos = zf.infolist()
    if len(infos) > MAX_ENTRIES:
        raise RecordFormatError(f"the zip holds {len(infos)} entries, more than {MAX_ENTRIES}")
    out: dict[str, zipfile.ZipInfo] = {}
    total = 0
    for info in infos:
        name = info.filename
        if not name.endswith(".npy"):  # also a folder ("x/") or an empty name (ZipInfo.is_dir fails on it)
            raise RecordFormatError(f"unexpected entry {_one_line(name, 80)!r} (a record holds .npy arrays only)")
        key = name[:-4]
        if key in out:
            raise RecordFormatError(f"entry {key!r} appears twice")
        if info.flag_bits & 0x1:
            raise RecordFormatError(f"entry {key!r} is encrypted")
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            raise RecordFormatError(f"entry {key!r} uses zip compression method {info.compress_type}, "
                                    "expected stored or deflated")
        limit = MAX_METADATA_BYTES if key == _META else MAX_UNCOMPRESSED_BYTES
        if info.file_size > limit:
            raise RecordFormatError(f"entry {key!r} would inflate to {info.file_size} bytes, "
                                    f"more than the limit of {limit} bytes")
        total += info.file_size
        if total > MAX_UNCOMPRESSED_BYTES:
            raise RecordFormatError(f"the record would inflate to more than the limit of "
                                    f"{MAX_UNCOMPRESSED_BYTES} bytes (at entry {key!r})")
        out[key] = info
    return out


def _read_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str) -> tuple[np.dtype, tuple]:
    """The dtype and shape an entry's ``.npy`` header declares, checked to be a plain array
    whose data fills the rest of the entry exactly (only the header is inflated)."""
    try:
        with zf.open(info) as fp:
            version = np.lib.format.read_magic(fp)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(fp)
            elif version == (2, 0):
                shape, _, dtype = np.lib.format.read_array_header_2_0(fp)
            else:
                raise RecordFormatError(f"entry {name!r} is a .npy file of unsupported version {version}")
            offset = fp.tell()
    except RecordFormatError:
        raise
    except _READ_ERRORS as exc:
        raise RecordFormatError(f"entry {name!r} is damaged ({_exc_text(exc)})") from None
    if dtype.hasobject:
        raise RecordFormatError(f"entry {name!r} holds Python objects (pickled data); refused, never unpickled")
    if dtype.names is not None or dtype.subdtype is not None or dtype.kind not in "biufcUS":
        raise RecordFormatError(f"entry {name!r} has dtype {dtype}, not a plain numeric or string dtype")
    if dtype.itemsize == 0:
        raise RecordFormatError(f"entry {name!r} has the empty dtype {dtype}")
    nbytes = math.prod(shape) * dtype.itemsize
    if nbytes != info.file_size - offset:
        raise RecordFormatError(f"entry {name!r} declares shape {shape} of {dtype} ({nbytes} bytes) "
                                f"but holds {info.file_size - offset} bytes of data")
    return dtype, tuple(shape)


def _read_array(zf: zipfile.ZipFile, info: zipfile.ZipInfo, name: str) -> np.ndarray:
    """Inflate an entry whose header :func:`_read_header` has checked."""
    try:
        with zf.open(info) as fp:
            a = np.load(fp, allow_pickle=False)
            if fp.read(1):
                raise RecordFormatError(f"entry {name!r} has data after its array")
    except RecordFormatError:
        raise
    except _READ_ERRORS as exc:
        raise RecordFormatError(f"entry {name!r} is damaged ({_exc_text(exc)})") from None
    if not isinstance(a, np.ndarray):
        raise RecordFormatError(f"entry {name!r} is not a single array")
    return a


def _check_header(name: str, dtype: np.dtype, shape: tuple) -> None:
    """``name``'s dtype: integer for ``s``, float for every other array."""
    if name == "s":
        if dtype.kind not in "iu":
            raise RecordFormatError(f"field 's' has dtype {dtype}, expected an integer array (the mode 0 / 1)")
    elif dtype.kind != "f":
        what = "controller diagnostic" if name.startswith(_CTRL) else "field"
        label = name.removeprefix(_CTRL)
        raise RecordFormatError(f"{what} {label!r} has dtype {dtype}, expected a float array")


def _check_shapes(shapes: dict[str, tuple], ctrl_shapes: dict[str, tuple]) -> None:
    """The plant-rate arrays share K >= 1 samples; the controller arrays share controller 't''s."""
    ts = shapes["t"]
    if len(ts) != 1:
        raise RecordFormatError(f"field 't' has shape {ts}, expected (K,)")
    k = ts[0]
    if k < 1:
        raise RecordFormatError("field 't' is empty: a record holds at least one sample")
    for name, width in _ARRAYS.items():
        expected = (k,) if width == 1 else (k, width)
        if shapes[name] != expected:
            raise RecordFormatError(f"field {name!r} has shape {shapes[name]}, expected {expected} "
                                    f"(t has {k} samples)")
    if not ctrl_shapes:
        return
    if "t" not in ctrl_shapes:
        raise RecordFormatError(f"controller diagnostics {sorted(ctrl_shapes)} lack their time stamps 't'")
    tc = ctrl_shapes["t"]
    if len(tc) != 1:
        raise RecordFormatError(f"controller diagnostic 't' has shape {tc}, expected (Kc,)")
    for key, shape in ctrl_shapes.items():
        if len(shape) < 1 or shape[0] != tc[0]:
            raise RecordFormatError(f"controller diagnostic {key!r} has shape {shape}, expected {tc[0]} "
                                    f"samples first (controller 't' has {tc[0]})")


def _check_values(arrays: dict[str, np.ndarray], ctrl: dict[str, np.ndarray]) -> None:
    for name in _FINITE:
        a = arrays[name]
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a))[0]
            raise RecordFormatError(f"field {name!r} holds {a[tuple(bad)]!r} at index {tuple(int(i) for i in bad)}; "
                                    "it must be finite")
    s = arrays["s"]
    wrong = ~np.isin(s, (0, 1))
    if wrong.any():
        i = int(np.argmax(wrong))
        raise RecordFormatError(f"field 's' holds {int(s[i])} at index {i}; the mode must be 0 (slack) or 1 (taut)")
    if (np.diff(arrays["t"]) < 0).any():
        i = int(np.argmax(np.diff(arrays["t"]) < 0))
        raise RecordFormatError(f"field 't' goes backwards at index {i + 1}")
    if ctrl:
        tc = ctrl["t"]
        if not np.isfinite(tc).all():
            raise RecordFormatError("controller diagnostic 't' holds non-finite time stamps")
        if (np.diff(tc) < 0).any():
            raise RecordFormatError("controller diagnostic 't' goes backwards")


def _json_depth(text: str) -> int:
    """The deepest nesting of ``[`` / ``{`` in a JSON text (strings skipped), in linear time."""
    b = np.frombuffer(_JSON_STRING.sub("", text).encode("utf-8", "surrogatepass"), dtype=np.uint8)
    brackets = b[(b == ord("[")) | (b == ord("{")) | (b == ord("]")) | (b == ord("}"))]
    step = np.where((brackets == ord("[")) | (brackets == ord("{")), 1, -1)
    return int(np.cumsum(step).max()) if step.size else 0


def _parse_meta(text: str) -> dict:
    """The checked top-level metadata object: ``format``, ``events``, ``metadata``, ``controller_keys``."""
    if not isinstance(text, str):
        raise RecordFormatError(f"entry {_META!r} is not a string")
    depth = _json_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise RecordFormatError(f"entry {_META!r} nests {depth} levels deep, more than {MAX_JSON_DEPTH}")
    try:
        meta = json.loads(text)
    except RecursionError:
        raise RecordFormatError(f"entry {_META!r} nests too deep to parse") from None
    except ValueError as exc:
        raise RecordFormatError(f"entry {_META!r} is not valid JSON ({_one_line(exc)})") from None
    if not isinstance(meta, dict):
        raise RecordFormatError(f"entry {_META!r} is a JSON {_json_kind(meta)}, expected an object")
    if meta.get("format") != FORMAT:
        raise RecordFormatError(f"unsupported record format {_one_line(repr(meta.get('format')), 80)}; "
                                f"expected {FORMAT!r}")
    metadata = meta.get("metadata", {})
    if not isinstance(metadata, dict):
        raise RecordFormatError(f"metadata is a JSON {_json_kind(metadata)}, expected an object")
    if "plant_params" in metadata:  # SystemParams.to_dict(): numbers and (nested) lists of numbers
        pp = metadata["plant_params"]
        if not isinstance(pp, dict):
            raise RecordFormatError(f"metadata 'plant_params' is a JSON {_json_kind(pp)}, expected an object")
        for name, v in pp.items():
            if not _numbers(v):
                raise RecordFormatError(f"metadata plant_params {_one_line(repr(name), 40)} is "
                                        f"{_one_line(repr(v), 60)}, expected a number or a list of numbers")
    events = meta.get("events", [])
    if not isinstance(events, list):
        raise RecordFormatError(f"events is a JSON {_json_kind(events)}, expected a list of objects")
    for i, e in enumerate(events):
        if not isinstance(e, dict):
            raise RecordFormatError(f"event {i} is a JSON {_json_kind(e)}, expected an object")
        if not isinstance(e.get("kind"), str):
            raise RecordFormatError(f"event {i} has kind {_one_line(repr(e.get('kind')), 60)}, expected a string")
        if "t" in e and not _finite_number(e["t"]):
            raise RecordFormatError(f"event {i} has time t = {_one_line(repr(e['t']), 60)}, expected a finite number")
    keys = meta.get("controller_keys", [])
    if not isinstance(keys, list):
        raise RecordFormatError(f"controller_keys is a JSON {_json_kind(keys)}, expected a list of strings")
    for k in keys:
        if not isinstance(k, str):
            raise RecordFormatError(f"controller_keys holds {_one_line(repr(k), 60)}, expected strings only")
    if len(set(keys)) != len(keys):
        raise RecordFormatError("controller_keys lists a key twice")
    return {"events": events, "metadata": metadata, "controller_keys": keys}


def _numbers(v: object, depth: int = 0) -> bool:
    """``v`` is a number or a list (nested at most 4 deep) of numbers."""
    if isinstance(v, list):
        return depth < 4 and all(_numbers(i, depth + 1) for i in v)
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite_number(v: object) -> bool:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer too large for a float
        return False


def _json_kind(v: object) -> str:
    return {dict: "object", list: "list", str: "string", bool: "boolean", int: "number",
            float: "number", type(None): "null"}.get(type(v), type(v).__name__)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"{type(o).__name__} is not JSON-serialisable")
