"""A flight's record: what happened, saved as ``.npz`` with JSON metadata inside.

Only plain numeric arrays and one JSON string are stored (``allow_pickle=False``
on both save and load), so loading a record never executes code.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from eshpc.state import NU, NX

__all__ = ["Record", "RecordFormatError", "FORMAT"]

#: format tag written into every saved record; :meth:`Record.load` refuses any other
FORMAT = "eshpc-record/1"
_ARRAYS = {"t": 1, "x": NX, "u": NU, "s": 1, "tension": 1, "F_L": 3, "F_Q": 3, "tau_ext": 3}


class RecordFormatError(ValueError):
    """A file is not a readable eshpc record."""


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
        """Write ``path`` (``.npz`` appended if missing); returns the path."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        meta = {"format": FORMAT, "events": self.events, "metadata": self.metadata,
                "controller_keys": sorted(self.controller)}
        try:
            meta_json = json.dumps(meta, allow_nan=True, default=_json_default)
        except TypeError as exc:
            raise ValueError(f"record metadata is not JSON-serialisable: {exc}") from None
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        arrays.update({f"ctrl__{k}": v for k, v in self.controller.items()})
        arrays["metadata_json"] = np.array(meta_json)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, allow_pickle=False, **arrays)
        return path

    @classmethod
    def load(cls, path: Path | str) -> "Record":
        """Read a record written by :meth:`save`; anything else raises
        :class:`RecordFormatError` saying what is wrong."""
        path = Path(path)
        if path.is_dir():
            raise RecordFormatError(f"{path} is a folder; give the .npz file of a record")
        if not path.is_file():
            raise RecordFormatError(f"{path}: no such file")
        if not zipfile.is_zipfile(path):
            raise RecordFormatError(f"{path}: not a readable .npz file (not a zip archive)")
        try:
            with np.load(path, allow_pickle=False) as z:
                files = set(z.files)
                if "metadata_json" not in files:
                    raise RecordFormatError(f"{path}: not an eshpc record (no metadata_json entry)")
                meta = json.loads(str(z["metadata_json"]))
                if not isinstance(meta, dict) or meta.get("format") != FORMAT:
                    raise RecordFormatError(
                        f"{path}: unsupported record format {meta.get('format') if isinstance(meta, dict) else meta!r}; "
                        f"expected {FORMAT!r}")
                missing = [k for k in _ARRAYS if k not in files]
                if missing:
                    raise RecordFormatError(f"{path}: record lacks arrays {missing}")
                arrays = {k: z[k] for k in _ARRAYS}
                ctrl = {k: z[f"ctrl__{k}"] for k in meta.get("controller_keys", [])}
        except KeyError as exc:
            raise RecordFormatError(f"{path}: record lacks entry {exc}") from None
        except (zipfile.BadZipFile, OSError, EOFError) as exc:
            raise RecordFormatError(f"{path}: not a readable .npz file ({exc})") from None
        except ValueError as exc:
            if isinstance(exc, RecordFormatError):
                raise
            raise RecordFormatError(f"{path}: not an eshpc record ({exc})") from None
        return cls(**arrays, controller=ctrl, events=meta.get("events", []), metadata=meta.get("metadata", {}))


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"{type(o).__name__} is not JSON-serialisable")
