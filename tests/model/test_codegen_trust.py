"""The compile cache is trusted only as far as it can be: a library is loaded only if its
SHA-256 is the one recorded when it was built, a directory others can write is not used, a cache
that cannot be written falls back to the interpreted Function, a failed build leaves nothing,
parallel processes build a library once, and the working directory is left alone."""

import hashlib
import json
import multiprocessing as mp
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from eshpc.model import codegen
from eshpc.model.codegen import compiled

XS = (0.3, -1.2, 2.5)
EXPECTED = {"sin": lambda x: np.sin(x) * x, "cos": lambda x: np.cos(x) + 1}


def _f(kind="sin"):
    """f(x), a one-line CasADi Function; both kinds have the same name (and symbol) ``f``."""
    x = ca.SX.sym("x")
    return ca.Function("f", [x], [{"sin": ca.sin(x) * x, "cos": ca.cos(x) + 1}[kind]])


def _assert_computes(c, kind="sin"):
    for x in XS:
        assert float(c(x)) == pytest.approx(EXPECTED[kind](x), rel=1e-14, abs=1e-15)


def _sha(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _in_child(target, *args):
    """``target(*args)`` run in a forked process (whose loaded libraries die with it)."""
    ctx = mp.get_context("fork")
    q = ctx.Queue()

    def run():
        try:
            q.put(("ok", target(*args)))
        except BaseException as e:  # noqa: BLE001 - reported to the parent
            q.put(("error", repr(e)))

    p = ctx.Process(target=run)
    p.start()
    kind, value = q.get(timeout=120)
    p.join(30)
    assert kind == "ok", value
    return value


def _build_info(kind="sin", cache=None):
    if cache is not None:
        os.environ["ESHPC_CACHE"] = str(cache)
    return compiled(_f(kind), verbose=False)[1]


def _eshpc_warnings(record):
    return [str(w.message) for w in record if str(w.message).startswith("eshpc:")]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh ESHPC_CACHE, and a temporary directory (for the private fallback) inside tmp_path."""
    d = tmp_path / "cache"
    monkeypatch.setenv("ESHPC_CACHE", str(d))
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    monkeypatch.setattr(codegen, "_mkdtemp_dir", None, raising=False)
    return d


@pytest.fixture
def loads(monkeypatch):
    """Every library handed to ca.external, as (path, SHA-256 of the file at that moment)."""
    seen, real = [], ca.external

    def spy(name, path, *args):
        seen.append((str(path), _sha(path)))
        return real(name, path, *args)

    monkeypatch.setattr(ca, "external", spy)
    return seen


# -- damaged and planted libraries ----------------------------------------------------------

@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_a_damaged_library_is_rebuilt_not_loaded(cache, loads, damage):
    so = Path(_in_child(_build_info)["path"])
    data = so.read_bytes()
    so.write_bytes(data[: len(data) // 3] if damage == "truncated" else os.urandom(len(data)))
    bad = _sha(so)
    with pytest.warns(RuntimeWarning, match="differs from the one recorded at build time"):
        c, info = compiled(_f(), verbose=False)
    assert not info["cached"] and info["build_s"] > 0 and info["path"] == str(so)
    _assert_computes(c)
    assert bad not in {h for _, h in loads}
    assert json.loads(so.with_name(so.name + ".sha256").read_text())["sha256"] == _sha(so) != bad


@pytest.mark.parametrize("plant", ["library only", "library without a record", "library with its own record"])
def test_a_planted_library_is_never_loaded(cache, tmp_path, loads, plant):
    so = Path(_in_child(_build_info)["path"])
    rec = so.with_name(so.name + ".sha256")
    other = Path(_in_child(_build_info, "cos", tmp_path / "elsewhere")["path"])  # another f, a valid library
    assert other.name != so.name
    shutil.copyfile(other, so)
    if plant == "library without a record":
        rec.unlink()
    elif plant == "library with its own record":
        shutil.copyfile(other.with_name(other.name + ".sha256"), rec)
    planted = _sha(so)
    _assert_computes(ca.external("f", str(so)), "cos")  # the plant works if loaded ...
    del loads[:]
    why = {"library only": "differs from the one recorded", "library without a record": "no recorded hash",
           "library with its own record": "hash record is for another library"}[plant]
    with pytest.warns(RuntimeWarning, match=why):
        c, info = compiled(_f(), verbose=False)
    assert not info["cached"] and info["build_s"] > 0
    _assert_computes(c)  # ... and is not: the right function's numbers
    assert loads and planted not in {h for _, h in loads}
    assert _sha(so) != planted and json.loads(rec.read_text())["sha256"] == _sha(so)


def test_a_library_others_can_write_is_rebuilt(cache, loads):
    so = Path(_in_child(_build_info)["path"])
    so.chmod(0o666)
    with pytest.warns(RuntimeWarning, match="world-writable.*rebuilding"):
        c, info = compiled(_f(), verbose=False)
    assert not info["cached"]
    _assert_computes(c)
    assert so.stat().st_mode & 0o777 == 0o700


# -- which directory is used ----------------------------------------------------------------

def _others_can_write(tmp_path, cache, case, monkeypatch):
    if case == "world-writable":
        cache.mkdir(mode=0o700)
        cache.chmod(0o777)
    elif case == "group-writable":
        cache.mkdir(mode=0o700)
        cache.chmod(0o770)
    elif case == "owned by another user":
        if os.geteuid() != 0:
            pytest.skip("needs root to give the directory to another user")
        cache.mkdir(mode=0o700)
        os.chown(cache, 65534, 65534)
    else:  # a non-sticky world-writable directory above it: anyone can swap the cache for theirs
        shared = tmp_path / "shared"
        shared.mkdir()
        shared.chmod(0o777)
        cache = shared / "cache"
        monkeypatch.setenv("ESHPC_CACHE", str(cache))
    return cache


@pytest.mark.parametrize("case", ["world-writable", "group-writable", "owned by another user", "parent"])
def test_a_cache_others_can_write_is_refused_for_a_private_one(cache, tmp_path, monkeypatch, case):
    cache = _others_can_write(tmp_path, cache, case, monkeypatch)
    private = tmp_path / "tmp" / f"eshpc-{os.geteuid()}"
    before = sorted(os.listdir(cache)) if cache.is_dir() else None
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        c, info = compiled(_f(), verbose=False)
    said = _eshpc_warnings(record)
    assert len(said) == 1 and "\n" not in said[0], said
    reason = {"owned by another user": "owned by uid 65534", "parent": "above it is world-writable"}.get(case, case)
    assert f"not using the compile cache {cache}" in said[0] and reason in said[0] and str(private) in said[0]
    assert info["path"].startswith(str(private) + os.sep) and Path(info["path"]).is_file()
    _assert_computes(c)
    st = private.stat()
    assert st.st_uid == os.geteuid() and st.st_mode & 0o777 == 0o700
    assert (sorted(os.listdir(cache)) if cache.is_dir() else None) == before  # nothing written there
    with pytest.warns(RuntimeWarning, match="not using the compile cache"):
        _, again = compiled(_f(), verbose=False)  # the private directory is a cache too
    assert again["cached"] and again["path"] == info["path"]


def test_a_cache_this_code_creates_is_private(tmp_path, monkeypatch):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o1777)  # sticky, like /tmp: fine above a cache
    cache = shared / "a" / "b"
    monkeypatch.setenv("ESHPC_CACHE", str(cache))
    old = os.umask(0o002)  # a group-writable umask must not make the cache or its files untrusted
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            c, info = compiled(_f(), verbose=False)
            _, again = compiled(_f(), verbose=False)
    finally:
        os.umask(old)
    assert info["path"].startswith(str(cache) + os.sep) and again["cached"]
    _assert_computes(c)
    for d in (shared / "a", cache):
        assert d.stat().st_mode & 0o777 == 0o700
    for f in cache.iterdir():
        assert f.stat().st_mode & 0o077 == 0, f


# -- caches that cannot be written, builds that fail ----------------------------------------

def test_an_uncreatable_cache_falls_back_to_the_interpreted_function(tmp_path, monkeypatch):
    """A cache below a regular file cannot be created (even by root, unlike a 0o555 directory)."""
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("ESHPC_CACHE", str(blocker / "cache"))
    fn = _f()
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        c, info = compiled(fn, verbose=False)
    said = _eshpc_warnings(record)
    assert len(said) == 1 and "cannot write the compile cache" in said[0] and "interpreted" in said[0], said
    assert c is fn and info["interpreted"] and not info["cached"]
    _assert_computes(c)
    assert blocker.read_text() == "not a directory" and sorted(os.listdir(tmp_path)) == ["file"]


def _as_owner_of(d: Path, kind="sin"):
    """``compiled`` as the owner of ``d`` (a forked child drops root), with its eshpc warnings."""
    st = d.stat()
    if os.geteuid() != st.st_uid:
        os.setgroups([])
        os.setgid(st.st_gid)
        os.setuid(st.st_uid)
    os.environ["ESHPC_CACHE"] = str(d)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        c, info = compiled(_f(kind), verbose=False)
    return [float(c(x)) for x in XS], info, _eshpc_warnings(record)


def test_a_read_only_cache_loads_checked_libraries_and_otherwise_interprets(tmp_path):
    """Permission bits do not stop root: as root the cache is given to ``nobody`` and read by a
    forked child running as ``nobody``; otherwise a 0o555 directory of one's own is used."""
    base = Path(tempfile.mkdtemp(prefix="eshpc-ro-test-", dir="/tmp"))  # reachable by nobody
    try:
        base.chmod(0o755)
        cache = base / "cache"
        info = _in_child(_build_info, "sin", cache)
        so = Path(info["path"])
        if os.geteuid() == 0:
            for p in (cache, *cache.iterdir()):
                os.chown(p, 65534, 65534)
        cache.chmod(0o555)
        values, info, said = _in_child(_as_owner_of, cache)
        assert info["cached"] and not info.get("interpreted") and said == []
        np.testing.assert_allclose(values, [EXPECTED["sin"](x) for x in XS], rtol=1e-14)
        so.with_name(so.name + ".sha256").unlink()  # not checkable: must be rebuilt, cannot be
        values, info, said = _in_child(_as_owner_of, cache)
        assert info["interpreted"] and not info["cached"]
        assert len(said) == 1 and "cannot write the compile cache" in said[0] and "interpreted" in said[0], said
        np.testing.assert_allclose(values, [EXPECTED["sin"](x) for x in XS], rtol=1e-14)
        assert sorted(os.listdir(cache)) == [so.name]
    finally:
        base.chmod(0o700)
        for p in base.rglob("*"):
            if p.is_dir():
                p.chmod(0o700)
        shutil.rmtree(base)


@pytest.mark.parametrize("failure", ["CC=false", "a bogus flag"])
def test_a_failed_compile_leaves_no_file_and_interprets(cache, monkeypatch, failure):
    if failure == "CC=false":
        monkeypatch.setenv("CC", "false")
    else:
        monkeypatch.setattr(codegen, "CFLAGS", [*codegen.CFLAGS, "-fno-such-flag-eshpc"])
    fn = _f()
    with pytest.warns(RuntimeWarning, match="compiling f failed.*interpreted"):
        c, info = compiled(fn, verbose=False)
    assert c is fn and info["interpreted"]
    _assert_computes(c)
    assert list(cache.rglob("*")) == []


# -- parallel processes and the working directory -------------------------------------------

def test_parallel_processes_compile_a_library_once(cache):
    ctx = mp.get_context("fork")
    barrier, q = ctx.Barrier(2), ctx.Queue()

    def build():
        barrier.wait(timeout=60)
        c, info = compiled(_f(), verbose=False)
        st = os.stat(info["path"])
        q.put((info["cached"], info["build_s"], st.st_ino, [float(c(x)) for x in XS], info["path"]))

    procs = [ctx.Process(target=build) for _ in range(2)]
    for p in procs:
        p.start()
    results = [q.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(30)
    assert sorted(r[0] for r in results) == [False, True]  # one built, the other waited and loaded it
    assert sum(r[1] > 0 for r in results) == 1 and results[0][2] == results[1][2]
    for r in results:
        np.testing.assert_allclose(r[3], [EXPECTED["sin"](x) for x in XS], rtol=1e-14)
    so = Path(results[0][4])
    assert sorted(p.name for p in cache.iterdir()) == [so.name, so.name + ".sha256"]  # no lock, no leftover


def test_a_build_leaves_the_working_directory_alone(cache, tmp_path, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    moves = []
    monkeypatch.setattr(os, "chdir", lambda *a: moves.append(a))
    c, info = compiled(_f(), verbose=False)
    assert not info["cached"] and info["build_s"] > 0
    _assert_computes(c)
    assert moves == [] and os.getcwd() == str(work) and list(work.iterdir()) == []


# -- hand-written kernels (condense.c) go through the same checks ---------------------------

def _kernel_info(source):
    lib, info = codegen.compiled_kernel(Path(source))
    return {**info, "loaded": lib is not None}


def test_a_damaged_or_planted_kernel_is_rebuilt_not_loaded(cache, tmp_path, monkeypatch):
    """The C kernel's library is named by its source, flags and CPU, hash-recorded at build, and
    refused (rebuilt) when its bytes differ; a kernel that cannot be built is reported, not loaded."""
    src = tmp_path / "twice.c"
    src.write_text("double eshpc_twice(double x) { return 2.0 * x; }\n")
    first = _in_child(_kernel_info, src)
    assert first["loaded"] and not first["cached"]
    so = Path(first["path"])
    assert so.parent == cache and json.loads(so.with_name(so.name + ".sha256").read_text())["sha256"] == _sha(so)
    assert _in_child(_kernel_info, src)["cached"]  # a later process loads the checked file
    so.write_bytes(os.urandom(so.stat().st_size))  # damaged (or replaced by someone else)
    bad = _sha(so)
    monkeypatch.setattr(codegen, "_KERNELS", {})
    with pytest.warns(RuntimeWarning, match="differs from the one recorded at build time"):
        lib, info = codegen.compiled_kernel(src)
    assert not info["cached"] and _sha(so) != bad
    import ctypes
    lib.eshpc_twice.restype, lib.eshpc_twice.argtypes = ctypes.c_double, [ctypes.c_double]
    assert lib.eshpc_twice(1.25) == 2.5
    broken = tmp_path / "broken.c"
    broken.write_text("this is not C\n")
    lib, info = codegen.compiled_kernel(broken)
    assert lib is None and "compiling broken.c failed" in info["why"]
    assert not list(cache.glob("broken_*.so"))
