"""Compiled CasADi functions: the C library computes what the interpreted Function computes,
and the on-disk cache is reused."""

import numpy as np
import pytest



# -- the compiler and its cache on their own ------------------------------------------------

def _function(name="g", k=3.0):
    """A small nonlinear CasADi Function with a matrix input, a vector output and a Jacobian."""
    import casadi as ca

    x = ca.SX.sym("x", 3)
    M = ca.SX.sym("M", 2, 3)
    y = ca.vertcat(ca.sin(x[0]) * ca.exp(x[1] / k), ca.sqrt(1 + x[2] ** 2), ca.atan2(x[1], x[0] + 2))
    z = ca.mtimes(M, y)
    return ca.Function(name, [x, M], [z, ca.jacobian(z, x)], ["x", "M"], ["z", "J"])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("ESHPC_CACHE", str(d))
    return d


def test_compiled_function_computes_what_the_interpreted_one_does(cache, rng):
    from eshpc.model.codegen import compiled

    fn = _function()
    c, info = compiled(fn, verbose=False)
    assert c is not fn and not info["cached"] and info["build_s"] > 0
    assert info["path"].startswith(str(cache)) and (cache / info["path"].rsplit("/", 1)[1]).is_file()
    for _ in range(50):
        x, M = rng.normal(size=3), rng.normal(size=(2, 3))
        for a, b in zip(c(x, M), fn(x, M)):
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-13, atol=1e-15)
    assert c.name_in() == fn.name_in() and c.name_out() == fn.name_out()


def test_compiled_model_matches_the_interpreted_model(cache, params, rng):
    from eshpc import cable_tension, make_state
    from eshpc.model.codegen import compiled

    fn = cable_tension(params)
    c, info = compiled(fn, verbose=False)
    assert c is not fn and not info.get("interpreted")  # the C library, not the Function itself
    for _ in range(20):
        x = make_state(params, v_Q=rng.normal(size=3), v_L=rng.normal(size=3), omega=rng.normal(size=3))
        u = np.array([rng.uniform(0, 20), *rng.normal(size=3) * 0.05])
        assert float(c(x, u)) == pytest.approx(float(fn(x, u)), rel=1e-13, abs=1e-15)


def test_the_cache_is_reused_and_keyed_by_the_function(cache, capsys):
    from eshpc.model.codegen import compiled

    _, first = compiled(_function(), verbose=True)
    assert "compiling g to C once" in capsys.readouterr().err
    so = sorted(cache.glob("*.so"))
    assert len(so) == 1 and so[0].name.startswith("g_")
    stamp = so[0].stat().st_mtime_ns
    again, second = compiled(_function(), verbose=True)  # the same Function built again: same key
    assert second["cached"] and second["path"] == first["path"] and second["build_s"] == 0.0
    assert capsys.readouterr().err == ""  # nothing compiled, nothing said
    assert so[0].stat().st_mtime_ns == stamp
    x, M = np.array([0.1, 0.2, 0.3]), np.array([[1.0, 0, 0], [0, 1, 0]])
    np.testing.assert_allclose(np.array(again(x, M)[0]), np.array(_function()(x, M)[0]), rtol=1e-14)
    _, other = compiled(_function(k=4.0), verbose=False)  # another expression: another library
    assert not other["cached"] and other["path"] != first["path"]
    assert len(list(cache.glob("*.so"))) == 2
    assert not list(cache.glob("*.c")) and not list(cache.glob("*.tmp"))  # no build leftovers


def test_cache_directory_is_eshpc_cache_or_the_home_cache(tmp_path, monkeypatch):
    from pathlib import Path

    from eshpc.model.codegen import cache_dir

    monkeypatch.setenv("ESHPC_CACHE", str(tmp_path / "here"))
    assert cache_dir() == tmp_path / "here"
    monkeypatch.delenv("ESHPC_CACHE")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == Path(tmp_path / "home" / ".cache" / "eshpc")


def test_without_a_compiler_the_interpreted_function_is_used(cache, monkeypatch):
    from eshpc.model.codegen import compiled

    monkeypatch.setenv("CC", "no-such-compiler-eshpc")
    fn = _function()
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        c, info = compiled(fn, verbose=False)
    assert c is fn and info["interpreted"] and not info["cached"]
    assert not cache.exists() or not list(cache.iterdir())


def test_compiled_once_keeps_a_library_but_not_an_interpreted_fallback(cache, monkeypatch):
    """Without a compiler the Function itself is returned and not kept: once a compiler is at
    hand, the same key gets the library (a stage loaded interpreted by one test, or in a
    moment without gcc, must not stay interpreted for the rest of the process)."""
    from eshpc.model.codegen import compiled_once, forget_compiled

    forget_compiled()
    fn = _function()
    monkeypatch.setenv("CC", "no-such-compiler-eshpc")
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        a, info = compiled_once(("test-fallback",), lambda: fn)
    assert a is fn and info["interpreted"]
    monkeypatch.delenv("CC")
    b, info = compiled_once(("test-fallback",), lambda: fn)
    assert b is not fn and not info.get("interpreted")
    c, info = compiled_once(("test-fallback",), lambda: fn)
    assert c is b and info["cached"]


def test_bounded_dict_drops_the_oldest_entry():
    from eshpc.model.codegen import BoundedDict

    d = BoundedDict(3)
    for k in "abcd":
        d[k] = k.upper()
    assert list(d) == ["b", "c", "d"]
    d["c"] = "C2"  # replacing an entry drops nothing
    assert list(d) == ["b", "c", "d"] and d["c"] == "C2"
    d["e"] = "E"
    assert list(d) == ["c", "d", "e"]
