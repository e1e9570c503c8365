"""eshpc.atomic: a failed write never destroys the previous file nor leaves a partial one, several
files are written all or none, and an output folder is checked before any computing."""

import os
import stat

import pytest

from eshpc.atomic import atomic_files, atomic_write, check_output_dir, write_text


def _listing(d):
    return sorted(p.name for p in d.iterdir())


def test_a_failed_write_keeps_the_previous_file(tmp_path):
    target = tmp_path / "result.txt"
    write_text(target, "old result")
    with pytest.raises(RuntimeError):
        with atomic_write(target) as fh:
            fh.write("half of a new res")
            raise RuntimeError("disk full")
    assert target.read_text() == "old result"
    assert _listing(tmp_path) == ["result.txt"]  # no temporary file left behind


def test_several_files_are_written_all_or_none(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.json"
    atomic_files({a: lambda fh: fh.write("a1"), b: lambda fh: fh.write("b1")})
    assert (a.read_text(), b.read_text()) == ("a1", "b1")

    def fails(fh):
        fh.write("b2 partial")
        raise OSError("no space left on device")

    with pytest.raises(OSError):
        atomic_files({a: lambda fh: fh.write("a2"), b: fails})
    assert (a.read_text(), b.read_text()) == ("a1", "b1")  # the first file was not replaced either
    assert _listing(tmp_path) == ["a.csv", "b.json"]


def test_written_files_get_the_usual_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        p = write_text(tmp_path / "page.html", "<html/>")
        atomic_files({tmp_path / "fig.png": lambda fh: fh.write(b"png")}, binary=True)
    finally:
        os.umask(old)
    for f in (p, tmp_path / "fig.png"):  # mkstemp's 0600 would hide published pages from other users
        assert stat.S_IMODE(f.stat().st_mode) == 0o644


def test_check_output_dir_refuses_a_file_and_an_uncreatable_folder(tmp_path):
    f = tmp_path / "occupied"
    f.write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        check_output_dir(f)
    with pytest.raises(ValueError, match="cannot write results"):
        check_output_dir(f / "below-a-file")
    assert check_output_dir(tmp_path / "new" / "folder").is_dir()
