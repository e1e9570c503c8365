"""The kernel manager that the book's own executions use (``tools/pre_execute.py`` and the
downloaded-notebook test): a kernel that talks over Unix sockets in a private folder, not TCP.

Why. A TCP kernel's five ports are chosen by binding port 0 and letting it go; the kernel binds
them a moment later. Kernels started at once in two processes (``make test`` runs the book build
and the notebook test side by side, each starting two) can be handed the same free port, and the
kernel that loses dies during start-up (the likely cause of a CI run that failed after 7 minutes
with "Kernel didn't respond in 60 seconds", the kernel's traceback cut short). Unix sockets need no ports, so there is nothing to race for. They also listen on
no network at all, and they live in a folder only this user can open (``mkdtemp``: mode 0700),
rather than where jupyter_client puts them by default (``kernel-ipc-N`` in the notebook's own
folder, numbered by the first free name, which two kernels in one folder race for as well).

Pass ``kernel_manager_class=IpcKernelManager`` to ``nbclient.NotebookClient`` (or to
``jupyter_cache``'s ``single_nb_execution``, which hands it on), inside
:func:`run_with_start_retry`: a kernel that still fails to start (:func:`never_started`: no cell
has run) is started again once; nothing else is retried.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
import threading
import uuid
from pathlib import Path
from typing import Callable, TypeVar

from jupyter_client import AsyncKernelManager
from traitlets import CaselessStrEnum, default

#: what nbclient raises when a kernel never answered, so that no cell can have run
START_FAILURES = ("Kernel died before replying to kernel_info", "Kernel didn't respond in")

_LOCK = threading.Lock()
_T = TypeVar("_T")
_FOLDER: Path | None = None


def socket_folder() -> Path:
    """This process's private folder for kernel sockets (made once, removed at exit)."""
    global _FOLDER
    with _LOCK:
        if _FOLDER is None or not _FOLDER.is_dir():
            _FOLDER = Path(tempfile.mkdtemp(prefix="eshpc-kernels-"))
            atexit.register(shutil.rmtree, _FOLDER, True)
        return _FOLDER


class IpcKernelManager(AsyncKernelManager):
    """An ``AsyncKernelManager`` (nbclient's default) whose kernel listens on Unix sockets
    ``<private folder>/<random name>-<n>``; jupyter_client removes them when the kernel stops."""

    transport = CaselessStrEnum(["tcp", "ipc"], default_value="ipc", config=True)

    @default("ip")
    def _ip_default(self) -> str:
        # a name of its own per kernel: the socket numbers are then never contested
        return str(socket_folder() / uuid.uuid4().hex[:12])


def never_started(exc: BaseException) -> bool:
    """Whether ``exc`` says the kernel died or stayed silent before it answered its first
    request (nbclient's start-up errors), as opposed to a cell's error or a kernel that died
    while running one."""
    return isinstance(exc, RuntimeError) and any(m in str(exc) for m in START_FAILURES)


def run_with_start_retry(run: Callable[[], _T], attempts: int = 2) -> _T:
    """``run()`` (one execution in a new kernel; it must build its notebook afresh, since an
    execution fills the one it is given), called again when its kernel never started, at most
    ``attempts`` times in all; any other error, and the last start-up failure, propagate."""
    for attempt in range(attempts):
        try:
            return run()
        except RuntimeError as exc:
            if not never_started(exc) or attempt == attempts - 1:
                raise
    raise ValueError(f"attempts must be at least 1, got {attempts}")
