"""Compile CasADi Functions to C once and cache the shared libraries on disk.

A library is named by a hash of the Function's serialised form, the CasADi version and the
compiler flags, so a changed model or option builds a new library and a later process loads the
old one in milliseconds. The SHA-256 of each library is recorded when it is built
(``NAME.so.sha256``) and checked before every load: a damaged or planted file is rebuilt, never
loaded. The cache directory must be private (yours, not group- or world-writable, as ssh asks
of its keys), else a private per-user directory is used. Without a C compiler or a writable
cache the Function is used as is (interpreted, several times slower), with a warning.
"""

from __future__ import annotations

import atexit
import ctypes
import errno
import fcntl
import hashlib
import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import time
import warnings
from contextlib import contextmanager
from pathlib import Path

import casadi as ca

from eshpc.numerics import casadi_cflags, cpu_identity, kernel_flag_candidates, numerics_mode

__all__ = ["cache_dir", "compiled", "compiled_once", "compiled_kernel", "forget_compiled"]

# -Og, not -O2: CasADi's generated code is straight-line arithmetic, which -Og already schedules
# as well (a 21-node stage map 0.103 ms at -Og, 0.102 at -O1, 0.099 at -O2; bench flights and
# steps the same), while -O2 takes about four times as long to compile (a stage library ~2 s
# instead of ~8), and a sweep or a test session compiles dozens. No level used reorders
# floating-point operations (no -ffast-math), and -ffp-contract=off forbids fused multiply-adds,
# so a library gives the same bits on any CPU (eshpc.numerics, the one home of the flags).
CFLAGS = casadi_cflags()
RECORD = ".sha256"  # the hash record of NAME.so is NAME.so.sha256
_INTERPRETED = "using the slower interpreted CasADi Function"
_mkdtemp_dir: Path | None = None  # the last-resort private directory of this process


def cache_dir() -> Path:
    """``$ESHPC_CACHE`` or ``~/.cache/eshpc`` (the configured directory, before any check)."""
    return Path(os.environ.get("ESHPC_CACHE", Path.home() / ".cache" / "eshpc"))


def _warn(msg: str) -> None:
    warnings.warn(msg, RuntimeWarning, stacklevel=3)


# -- which directory may be trusted ---------------------------------------------------------

def _writable_by_others(mode: int) -> str:
    return "world-writable" if mode & stat.S_IWOTH else "group-writable" if mode & stat.S_IWGRP else ""


def _unsafe(d: Path) -> str | None:
    """Why another user could change what is in ``d`` (or in a directory above it), else None.

    The directory itself must be yours and not group- or world-writable; a directory above it
    must be yours or root's and, if others can write to it, sticky (like /tmp). Parts that do
    not exist yet are fine: they are created with mode 0o700.
    """
    uid = os.geteuid()
    lexical = Path(os.path.abspath(d))
    real = Path(os.path.realpath(lexical))
    seen = set()
    for p in [lexical, *lexical.parents, real, *real.parents]:
        try:
            st = os.stat(p)
        except FileNotFoundError:
            continue
        except OSError:
            return None  # e.g. under a regular file: creating the directory fails later
        if not stat.S_ISDIR(st.st_mode):
            return None
        if (st.st_dev, st.st_ino) in seen:
            continue
        seen.add((st.st_dev, st.st_ino))
        others = _writable_by_others(st.st_mode)
        if p in (lexical, real):
            if st.st_uid != uid:
                return f"it is owned by uid {st.st_uid}, not by you"
            if others:
                return f"it is {others}"
        elif st.st_uid not in (uid, 0):
            return f"{p} above it is owned by uid {st.st_uid}"
        elif others and not st.st_mode & stat.S_ISVTX:
            return f"{p} above it is {others}"
    return None


def _make_dir(d: Path) -> None:
    """Create ``d`` and its missing parents with mode 0o700; fail unless ``d`` is then private."""
    missing = []
    p = Path(os.path.abspath(d))
    while not os.path.lexists(p):
        missing.append(p)
        p = p.parent
    for p in reversed(missing):
        try:
            os.mkdir(p, 0o700)
        except FileExistsError:
            pass  # made by a parallel process
    if not os.path.isdir(d):
        raise NotADirectoryError(errno.ENOTDIR, "not a directory", str(d))
    why = _unsafe(d)
    if why:
        raise PermissionError(errno.EPERM, f"not private ({why})", str(d))


def _private_dir() -> Path | None:
    """A per-user directory nobody else can write: ``$TMPDIR/eshpc-<uid>``, else a fresh one."""
    global _mkdtemp_dir
    d = Path(tempfile.gettempdir()) / f"eshpc-{os.geteuid()}"
    try:
        _make_dir(d)
        return d
    except OSError:
        pass
    if _mkdtemp_dir is None or not _mkdtemp_dir.is_dir():
        try:
            d = Path(tempfile.mkdtemp(prefix=f"eshpc-{os.geteuid()}-"))
        except OSError:
            return None
        if _unsafe(d):
            shutil.rmtree(d, ignore_errors=True)
            return None
        _mkdtemp_dir = d
        atexit.register(shutil.rmtree, d, True)
    return _mkdtemp_dir


# -- the libraries and their recorded hashes ------------------------------------------------

def _open_private(path: Path):
    """``path`` opened for reading if it is a regular file of yours that only you can write."""
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    f = os.fdopen(fd, "rb")
    st = os.fstat(fd)
    why = ("is not a regular file" if not stat.S_ISREG(st.st_mode) else
           f"is owned by uid {st.st_uid}" if st.st_uid != os.geteuid() else
           f"is {_writable_by_others(st.st_mode)}" if _writable_by_others(st.st_mode) else "")
    if why:
        f.close()
        raise PermissionError(errno.EPERM, why, str(path))
    return f


def _sha256(f) -> str:
    h = hashlib.sha256()
    for block in iter(lambda: f.read(1 << 20), b""):
        h.update(block)
    return h.hexdigest()


def _check(so: Path) -> str | None:
    """None if ``so`` is the library recorded when it was built, else why not ('' if absent)."""
    try:
        with _open_private(so) as f:
            digest = _sha256(f)
    except (FileNotFoundError, NotADirectoryError):
        return ""
    except OSError as e:
        return f"the library {e.strerror}"
    try:
        with _open_private(so.with_name(so.name + RECORD)) as f:
            record = json.load(f)
    except (FileNotFoundError, NotADirectoryError):
        return "no recorded hash"
    except OSError as e:
        return f"its hash record {e.strerror}"
    except ValueError:
        return "its hash record is unreadable"
    if not isinstance(record, dict) or record.get("library") != so.name:
        return "its hash record is for another library"
    if record.get("sha256") != digest:
        return "its SHA-256 differs from the one recorded at build time"
    return None


@contextmanager
def _lock(path: Path, waiting: str | None):
    """Hold an exclusive ``flock`` on ``path`` (made 0o600; removed, while held, on exit).

    After locking, the path must still name the locked file: one removed by the previous holder
    is stale, so the lock is taken again on a new file.
    """
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if waiting:
                    print(waiting, file=sys.stderr, flush=True)
                    waiting = None
                fcntl.flock(fd, fcntl.LOCK_EX)
            held, now = os.fstat(fd), os.stat(path, follow_symlinks=False)
            if (held.st_dev, held.st_ino) == (now.st_dev, now.st_ino):
                break
        except FileNotFoundError:
            pass
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)
    try:
        yield
    finally:
        try:
            os.unlink(path)
        except OSError:
            pass
        os.close(fd)


class _BuildError(RuntimeError):
    pass


def _build(write_source, flags: list, cc: str, so: Path) -> None:
    """Write the C source (``write_source(tmpdir)`` returns its path) and compile it in a private
    temporary directory next to ``so``, then move the library and its hash record into place (a
    failed build leaves no file behind)."""
    tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=so.parent))
    try:
        csrc = str(write_source(tmp))
        lib = tmp / so.name
        proc = subprocess.run([cc, *flags, csrc, "-o", str(lib), "-lm"], check=False, capture_output=True, text=True)
        if proc.returncode != 0 or not lib.is_file():
            last = ([ln for ln in proc.stderr.splitlines() if ln.strip()] or [f"exit status {proc.returncode}"])[-1]
            raise _BuildError(f"{Path(cc).name}: {last.strip()[:300]}")
        os.chmod(lib, 0o700)  # whatever the umask: a group-writable library would be refused
        with open(lib, "rb") as f:
            record = {"library": so.name, "sha256": _sha256(f), "casadi": ca.__version__, "cflags": flags}
        rec = tmp / (so.name + RECORD)
        with os.fdopen(os.open(rec, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), "w") as f:
            json.dump(record, f)
        os.replace(lib, so)  # atomic: a reader sees the old or the new file, never half of one
        os.replace(rec, so.with_name(so.name + RECORD))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _cached_library(name: str, label: str, write_source, flags: list, load, info: dict, verbose: bool):
    """``load(path)`` of the library ``name`` in the (trusted) cache, built first from
    ``write_source`` if it is absent, damaged or unloadable; ``(None, why)`` when it cannot be had.
    ``info`` gets ``cached``, ``build_s`` and ``path``."""
    d = cache_dir()
    why = _unsafe(d)
    if why:
        private = _private_dir()
        if private is None:
            return None, f"not using the compile cache {d} ({why}) and no private directory could be made"
        _warn(f"eshpc: not using the compile cache {d} ({why}): using the private directory {private} instead")
        d = private
    so = d / name
    info["path"] = str(so)
    if _check(so) is None and (lib := load(so)) is not None:
        info["cached"] = True
        return lib, None
    cc = shutil.which(os.environ.get("CC", "gcc"))
    if cc is None:
        return None, "no C compiler found (set CC or install gcc)"
    try:
        _make_dir(d)
        waiting = f"eshpc: waiting for another process compiling {label} ..." if verbose else None
        with _lock(d / (name + ".lock"), waiting):
            why = _check(so)
            if why is None and (lib := load(so)) is not None:  # built while we waited
                info["cached"] = True
                return lib, None
            if why:
                _warn(f"eshpc: not loading {so} ({why}): rebuilding it")
            if verbose:
                print(f"eshpc: compiling {label} to C once (cached in {d}) ...", file=sys.stderr, flush=True)
            start = time.perf_counter()
            _build(write_source, flags, cc, so)
            info["build_s"] = time.perf_counter() - start
    except _BuildError as e:
        return None, f"compiling {label} failed ({e})"
    except OSError as e:
        return None, f"cannot write the compile cache {d} ({e.strerror or e})"
    if verbose:
        print(f"eshpc: built {so.name} in {info['build_s']:.1f} s", file=sys.stderr, flush=True)
    lib = load(so)
    return (lib, None) if lib is not None else (None, f"the freshly built {so.name} does not load")


def compiled(fn: ca.Function, *, verbose: bool = True) -> tuple[ca.Function, dict]:
    """The compiled (cached) version of ``fn`` and a dict with ``cached``, ``build_s`` and ``path``
    (and ``interpreted`` when ``fn`` itself is returned)."""
    key_src = fn.serialize() + ca.__version__ + " ".join(CFLAGS)
    key = hashlib.sha256(key_src.encode()).hexdigest()[:16]
    name = f"{fn.name()}_{key}.so"
    info = {"cached": False, "build_s": 0.0, "path": str(cache_dir() / name)}

    def write(tmp: Path) -> str:
        gen = ca.CodeGenerator(Path(name).stem + ".c")
        gen.add(fn)
        return gen.generate(str(tmp) + os.sep)

    lib, why = _cached_library(name, fn.name(), write, CFLAGS, lambda so: _load_named(fn.name(), so), info, verbose)
    if lib is None:
        warnings.warn(f"eshpc: {why}: {_INTERPRETED}", RuntimeWarning, stacklevel=2)
        info["interpreted"] = True
        return fn, info
    return lib, info


def _load_named(fname: str, so: Path) -> ca.Function | None:
    try:
        return ca.external(fname, str(so))
    except RuntimeError:
        return None


def compiled_kernel(source: Path, *, verbose: bool = False) -> tuple[ctypes.CDLL | None, dict]:
    """The C source file ``source`` (part of the package) compiled and cached like a CasADi
    Function (named by a hash of the source and flags, its SHA-256 checked before each load),
    loaded with ctypes; ``(None, info)`` with ``info['why']`` when it cannot be had (no compiler,
    no private cache), for the caller to fall back to its numpy code. Loaded once per process."""
    source = Path(source)
    mode = numerics_mode()
    hit = _KERNELS.get((source, mode))
    if hit is not None:
        return hit[0], {"cached": True, "build_s": 0.0, "path": str(hit[0]._name), "cflags": hit[1]}
    text = source.read_bytes()
    # the best flags first (native: -march=native; portable: -mavx2 where the CPU has it), then
    # the plain portable ones if the compiler refuses them
    for flags in kernel_flag_candidates(mode):
        cpu = cpu_identity().encode() if "-march=native" in flags else b""
        key = hashlib.sha256(text + " ".join(flags).encode() + cpu).hexdigest()[:16]
        lib, info = _kernel_library(source, text, f"{source.stem}_{key}.so", flags, verbose)
        info["cflags"] = flags
        if lib is not None:
            _KERNELS[(source, mode)] = (lib, flags)
            break
        if not info["why"].startswith(f"compiling {source.name} failed"):
            break  # no compiler, no usable cache: other flags would not help
    return lib, info


def _kernel_library(source: Path, text: bytes, name: str, flags: list, verbose: bool):
    info = {"cached": False, "build_s": 0.0, "path": str(cache_dir() / name)}

    def write(tmp: Path) -> Path:
        dst = tmp / (Path(name).stem + ".c")
        dst.write_bytes(text)
        return dst

    def load(so: Path):
        try:
            return ctypes.CDLL(str(so))
        except OSError:
            return None

    lib, why = _cached_library(name, source.name, write, flags, load, info, verbose)
    if lib is None:
        info["why"] = why
    return lib, info


_KERNELS: dict = {}  # (source path, numerics mode) -> (ctypes.CDLL, its flags), this process's loaded kernels


class BoundedDict(dict):
    """A dict of at most ``maxsize`` entries: adding one more drops the oldest (insertion order).
    The in-process caches of built or loaded Functions, which a long study keeps adding to."""

    def __init__(self, maxsize: int):
        super().__init__()
        self.maxsize = int(maxsize)

    def __setitem__(self, key, value) -> None:
        if key not in self and len(self) >= self.maxsize:
            del self[next(iter(self))]
        super().__setitem__(key, value)


_LOADED = BoundedDict(64)  # key -> (compiled Function, its build info), this process's libraries


def compiled_once(key, build, *, verbose: bool = False) -> tuple[ca.Function, dict]:
    """:func:`compiled` of ``build()`` (a function returning the CasADi Function), built, hashed
    and loaded once per process and hashable ``key``: serialising a Function for its hash and
    loading its library cost some 30 ms, which every controller or filter of a sweep would pay
    again. Later calls return the same Function and a build info saying it was cached."""
    hit = _LOADED.get(key)
    if hit is not None:
        return hit[0], {**hit[1], "cached": True, "build_s": 0.0}
    fn, info = compiled(build(), verbose=verbose)
    if info.get("interpreted"):  # not kept: a later call, with a compiler or a filled cache, gets the library
        return fn, info
    _LOADED[key] = (fn, dict(info))
    return fn, info


def forget_compiled() -> None:
    """Drop this process's loaded libraries (:func:`compiled_once`); the disk cache stays."""
    _LOADED.clear()
