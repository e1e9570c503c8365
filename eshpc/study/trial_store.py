"""A store of finished trials, so that long sweeps lose no work and nothing stale is reused.

Each finished trial is one small JSON file named by a key: the SHA-256 of the trial's
configuration, of the package's source code (every ``.py`` file of ``eshpc``) and of the versions
of the packages the numbers depend on. Rerunning a sweep on the same store reuses exactly the
trials whose configuration *and* code match; a changed package or dependency gives new keys, so
an old result is never shown for new code. Files are written atomically as each trial finishes:
an interrupted sweep keeps everything it finished. A flight whose whole record is needed (an
experiment's figures and animation) is kept the same way as ``<key>.npz``
(:meth:`TrialStore.put_record`, :meth:`eshpc.sim.record.Record.save`).

Two sweeps on one store (a book build and a reader's notebook, two ``table1`` runs) do not fly
the same trial twice at the same time: a sweep takes a *claim* on each trial it is about to fly
(``<key>.claim``, created atomically, naming the host and process), and a sweep that finds a
trial claimed waits for its result instead (:func:`eshpc.study.parallel.map_flights`). A claim whose
process has died (same host), or that is older than :data:`CLAIM_MAX_AGE_S`, is taken over.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import socket
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from eshpc.atomic import write_text
from eshpc.numerics import NUMERIC_PACKAGES, numerics_key
from eshpc.sim.provenance import package_versions
from eshpc.sim.record import Record, RecordFormatError

if TYPE_CHECKING:
    from typing import Any

    from eshpc.sim.record import Record

__all__ = ["TrialStore", "GroupedStore", "code_hash", "trial_key", "DEPENDENCIES", "CLAIM_MAX_AGE_S"]

#: a claim older than this [s] is taken over even if its process may still live (another host's
#: process cannot be asked); the longest single task of the book, a full-size flight group, takes minutes
CLAIM_MAX_AGE_S = 6 * 3600.0

_PROCESS_CLAIMS: set[str] = set()  # claim files held by any TrialStore of this process

#: packages whose versions enter every trial's key (they change the numbers; one list, in eshpc.numerics)
DEPENDENCIES = NUMERIC_PACKAGES


@functools.lru_cache(maxsize=1)
def code_hash() -> str:
    """SHA-256 of the package's source: the relative path and bytes of every ``.py`` and ``.c``
    file of eshpc (the condensing kernel) and of its data files (``data/*.json``: the tuned
    configurations flights may load)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for path in sorted([*root.rglob("*.py"), *root.rglob("*.c"), *root.glob("data/*.json")]):
        h.update(str(path.relative_to(root)).encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def _canonical(obj: Any) -> Any:
    """A JSON-stable form of a configuration (tuples as lists, dataclasses as dicts, floats exact)."""
    import dataclasses

    import numpy as np

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {"__type__": type(obj).__name__, **{k: _canonical(v) for k, v in dataclasses.asdict(obj).items()}}
    if isinstance(obj, dict):
        return {str(k): _canonical(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_canonical(v) for v in obj.tolist()]
    if isinstance(obj, (np.floating, float)):
        return float(obj).hex()  # exact: 0.1 and 0.1000000000000001 are different trials
    if isinstance(obj, (np.integer, int, bool, str)) or obj is None:
        return obj.item() if isinstance(obj, np.generic) else obj
    if hasattr(obj, "to_dict"):
        return {"__type__": type(obj).__name__, **_canonical(obj.to_dict())}
    raise TypeError(f"cannot key a trial configuration containing a {type(obj).__name__}")


def trial_key(config: Any, kind: str = "trial") -> str:
    """The key of one trial: SHA-256 of (kind, configuration, code hash, dependency versions, and
    how the numbers are made: :func:`eshpc.numerics.numerics_key`, the flags and the rounding twin)."""
    blob = json.dumps({"kind": kind, "config": _canonical(config), "code": code_hash(),
                       "versions": package_versions(DEPENDENCIES), "numerics": numerics_key()},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


class TrialStore:
    """Finished trials under ``directory`` (one ``<key>.json`` each), for one kind of sweep."""

    def __init__(self, directory: Path | str, kind: str = "trial"):
        self.directory = Path(directory)
        self.kind = kind
        self.reused = 0
        self.saved = 0
        self._held: set[str] = set()  # keys of the claims this object has taken and not released

    def key(self, config: Any) -> str:
        """The key under which the result of ``config`` is stored."""
        return trial_key(config, self.kind)

    def trusted(self) -> bool:
        """Whether results may be read from the directory: it is yours and neither group- nor
        world-writable (else another user could plant results; they are then recomputed)."""
        import os
        import stat

        try:
            st = os.stat(self.directory)
        except OSError:
            return False
        return st.st_uid == os.geteuid() and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)

    def get(self, config: Any) -> dict | None:
        """The stored result of ``config`` for this code and these dependencies, or None, counted
        in ``reused`` when found (:meth:`peek` looks without counting). A damaged or foreign
        file, or a directory others can write, counts as absent (the trial is recomputed and its
        file overwritten)."""
        result = self.peek(config)
        if result is not None:
            self.reused += 1
        return result

    def peek(self, config: Any) -> dict | None:
        """:meth:`get` without counting the result as reused (for a caller that reuses it only
        if other parts are stored too, and counts then with :meth:`count_reused`)."""
        if not self.trusted():
            return None
        path = self.directory / f"{self.key(config)}.json"
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not (isinstance(doc, dict) and doc.get("key") == path.stem and isinstance(doc.get("result"), dict)):
            return None
        return _decode(doc["result"])

    def count_reused(self, n: int = 1) -> None:
        """Count ``n`` results read with :meth:`peek` as reused."""
        self.reused += int(n)

    def put(self, config: Any, result: dict) -> None:
        """Save ``result`` (JSON-serialisable; NaN and infinities allowed) of ``config``, atomically."""
        self.directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        key = self.key(config)
        write_text(self.directory / f"{key}.json",
                   json.dumps({"key": key, "kind": self.kind, "code": code_hash(), "result": _encode(result)}))
        self.saved += 1

    def claim(self, config: Any) -> bool:
        """Take the claim on computing ``config``: True when this process may compute it (the
        claim is now its own, or the directory is not one results are read from, so claims mean
        nothing there); False while another live process holds it (wait for its result with
        :meth:`get`, or call again: a released or stale claim is taken then). Claims are advisory:
        they only keep two sweeps from computing the same trial at once."""
        try:
            self.directory.mkdir(mode=0o700, parents=True, exist_ok=True)  # as put would: claims from the start
        except OSError:
            return True
        if not self.trusted():
            return True
        key = self.key(config)
        if key in self._held:
            return True
        path = self.directory / f"{key}.claim"
        mine = json.dumps({"host": socket.gethostname(), "pid": os.getpid(), "time": time.time()})
        for _ in range(2):
            tmp = self.directory / f".{key}.claim.{os.getpid()}.{threading.get_ident()}.tmp"  # this thread's own
            try:
                fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
                with os.fdopen(fd, "w") as f:
                    f.write(mine)
                os.link(tmp, path)  # fails if the claim exists: creation with its content, atomically
                self._held.add(key)
                _PROCESS_CLAIMS.add(str(path))
                return True
            except FileExistsError:
                if not self._stale(path):
                    return False
                try:  # the holder is gone: move its claim aside (only one taker succeeds) and retry
                    os.replace(path, tmp.with_suffix(".stale"))
                    os.unlink(tmp.with_suffix(".stale"))
                except OSError:
                    pass
            except OSError:
                return True  # a directory claims cannot be written in: compute, as without claims
            finally:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass
        return False

    def _stale(self, path: Path) -> bool:
        """Whether the claim at ``path`` is abandoned: its process is gone (same host), it is older
        than :data:`CLAIM_MAX_AGE_S`, or it cannot be read."""
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
            host, pid, started = str(doc["host"]), int(doc["pid"]), float(doc["time"])
        except (OSError, ValueError, KeyError, TypeError):
            return True  # released meanwhile (try again) or unreadable
        if time.time() - started > CLAIM_MAX_AGE_S:
            return True
        if host != socket.gethostname():
            return False
        if pid == os.getpid():
            return str(path) not in _PROCESS_CLAIMS  # held by another sweep of this process, or left over
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return False

    def release(self, config: Any) -> None:
        """Give up this process's claim on ``config`` (after its result is stored, or it failed)."""
        self._release_key(self.key(config))

    def release_all(self) -> None:
        """Give up every claim this object still holds (a sweep that stops, however it stops)."""
        for key in list(self._held):
            self._release_key(key)

    def _release_key(self, key: str) -> None:
        if key in self._held:
            self._held.discard(key)
            path = self.directory / f"{key}.claim"
            _PROCESS_CLAIMS.discard(str(path))
            try:
                os.unlink(path)
            except OSError:
                pass

    def get_record(self, config: Any) -> Record | None:
        """The stored flight record of ``config`` (:meth:`peek_record`), counted in ``reused`` when found."""
        rec = self.peek_record(config)
        if rec is not None:
            self.reused += 1
        return rec

    def peek_record(self, config: Any) -> Record | None:
        """The stored flight record of ``config`` (``<key>.npz``, written by :meth:`put_record`),
        or None: absent, damaged (:meth:`Record.load` refuses it), or in a directory others can
        write, as :meth:`get`."""
        if not self.trusted():
            return None
        path = self.directory / f"{self.key(config)}.npz"
        if not path.is_file():
            return None
        try:
            rec = Record.load(path)
        except (OSError, RecordFormatError):
            return None
        return rec

    def put_record(self, config: Any, record: Record) -> None:
        """Save the flight ``record`` of ``config`` as ``<key>.npz`` (:meth:`Record.save`: checked,
        then written atomically)."""
        self.directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        record.save(self.directory / f"{self.key(config)}.npz")
        self.saved += 1


def _encode(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return {"__float__": repr(obj)}
    if isinstance(obj, dict):
        return {k: _encode(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_encode(v) for v in obj]
    return obj


def _decode(obj: Any) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {"__float__"}:
            return float(obj["__float__"])
        return {k: _decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_decode(v) for v in obj]
    return obj


class GroupedStore:
    """A :class:`TrialStore` seen through groups of trials (what :func:`eshpc.study.parallel.map_flights`
    gets when a sweep flies several trials per task, e.g. flights that share their start): a
    group is reused when every one of its trials is stored, and its results are stored trial by
    trial, the same entries as trials flown alone."""

    def __init__(self, store: TrialStore):
        self.store = store

    def get(self, group) -> list | None:
        hits = [self.store.peek(t) for t in group]
        if any(h is None for h in hits):
            return None  # flown again with the others
        self.store.count_reused(len(hits))
        return hits

    def put(self, group, results) -> None:
        for t, r in zip(group, results):
            self.store.put(t, r)

    def claim(self, group) -> bool:
        """Claim every trial of the group not yet stored, or none (see :meth:`TrialStore.claim`)."""
        taken = []
        for t in group:
            if self.store.peek(t) is not None:  # looked at, not reused: the group is read when complete
                continue
            if not self.store.claim(t):
                for u in taken:
                    self.store.release(u)
                return False
            taken.append(t)
        return True

    def release(self, group) -> None:
        for t in group:
            self.store.release(t)

    def release_all(self) -> None:
        self.store.release_all()
