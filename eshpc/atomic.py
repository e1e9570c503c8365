"""Atomic file output: every file the package writes goes to a temporary name in the target's
directory and is renamed into place, so a failed or interrupted write never destroys the
previous result nor leaves a partial file; :func:`atomic_files` writes several files all or none."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator, Mapping
    from typing import IO

__all__ = ["atomic_write", "write_text", "write_bytes", "atomic_files", "check_output_dir", "strict_json"]


def _umask_mode() -> int:
    """The mode an ordinary ``open`` would give a new file (0o666 less the umask): mkstemp's
    temporary files are 0o600, and a published page or figure must stay readable."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_write(path: Path | str, mode: str = "w", **open_kw) -> Iterator[IO]:
    """Open a temporary file beside ``path`` for writing; on success it is flushed, synced and
    renamed onto ``path`` (atomic on POSIX); on any exception it is removed and ``path`` is
    untouched."""
    path = Path(path)
    if "b" not in mode:
        open_kw.setdefault("encoding", "utf-8")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **open_kw) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text(path: Path | str, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    with atomic_write(path, "w") as fh:
        fh.write(text)
    return Path(path)


def write_bytes(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_write(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def atomic_files(writers: Mapping[Path | str, Callable[[IO], object]], binary: bool = False) -> list[Path]:
    """Write several files all or none: each writer fills its temporary file; only when every one
    has succeeded are they renamed into place (a failure removes every temporary file and leaves
    all the previous files as they were)."""
    staged: list[tuple[str, Path]] = []
    try:
        for target, write in writers.items():
            target = Path(target)
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
            staged.append((tmp, target))
            with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8", "newline": ""})) as fh:
                write(fh)
                fh.flush()
                os.fsync(fh.fileno())
        mode = _umask_mode()
        for tmp, target in staged:
            os.chmod(tmp, mode)
            os.replace(tmp, target)
    except BaseException:
        for tmp, _ in staged:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        raise
    return [t for _, t in staged]


def check_output_dir(path: Path | str) -> Path:
    """Make sure ``path`` is (or can be created as) a writable directory, before any computing;
    raises ``ValueError`` saying what is wrong (an existing file, no permission)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path} exists and is not a directory; give a folder for the results")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".write-test.", dir=path)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise ValueError(f"cannot write results to {path}: {exc.strerror or exc}") from None
    return path


def strict_json(obj):
    """``obj`` made writable as strict JSON: NaN and infinities as None, numpy scalars as Python
    numbers, tuples as lists, dict keys as strings (every ``--json`` output and saved study)."""
    import math

    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k if isinstance(k, str) else str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if hasattr(obj, "item") and hasattr(obj, "dtype"):  # numpy scalars and 0-d arrays
        return strict_json(obj.item())
    return obj
