"""``tools/kernels.py``: the book's own executions start kernels on Unix sockets in a private
folder, so kernels started at once in several processes never contend for a TCP port."""

import asyncio
import os
import stat
import subprocess
import sys
import textwrap

from tests.helpers import ROOT
from tools import kernels



def _sockets_of(info: dict) -> list:
    """The files of a kernel's connection ``info`` in the socket folder (``<ip>-<n>``)."""
    name = os.path.basename(info["ip"])
    return sorted(p.name for p in kernels.socket_folder().iterdir() if p.name.startswith(name))


def test_a_kernel_listens_on_private_unix_sockets_and_removes_them():
    km = kernels.IpcKernelManager(kernel_name="python3")

    async def run():
        await km.start_kernel()
        try:
            info = km.get_connection_info()
            assert info["transport"] == "ipc"
            folder = kernels.socket_folder()
            assert os.path.dirname(info["ip"]) == str(folder)
            # only this user may open the folder that holds the sockets
            assert stat.S_IMODE(folder.stat().st_mode) == 0o700
            client = km.client()
            client.start_channels()
            await client.wait_for_ready(timeout=60)
            # the kernel has bound its five channels (shell, iopub, stdin, control, heartbeat) there
            sockets = _sockets_of(info)
            assert len(sockets) == 5, sockets
            assert all(stat.S_ISSOCK((folder / s).stat().st_mode) for s in sockets)
            msg_id = client.execute("x = 6 * 7")
            # on a loaded machine wait_for_ready may have sent more than one kernel_info request, whose
            # late replies come first on the shell channel: read on to the reply to this request
            reply = await client.get_shell_msg(timeout=60)
            while reply["parent_header"].get("msg_id") != msg_id and reply["msg_type"] == "kernel_info_reply":
                reply = await client.get_shell_msg(timeout=60)
            assert reply["parent_header"]["msg_id"] == msg_id and reply["content"]["status"] == "ok"
            client.stop_channels()
        finally:
            await km.shutdown_kernel(now=True)
        return info

    info = asyncio.run(run())
    assert not _sockets_of(info), _sockets_of(info)


def test_notebooks_run_at_once_in_two_processes_and_the_folders_go():
    # two processes with two kernels each, started together: every notebook runs, and each
    # process's socket folder is gone when it exits
    script = textwrap.dedent("""
        from concurrent.futures import ThreadPoolExecutor
        import nbformat
        from nbclient import NotebookClient
        from tools.kernels import IpcKernelManager, socket_folder
        def run(i):
            nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(f"print({i} * 2)")])
            NotebookClient(nb, kernel_name="python3", kernel_manager_class=IpcKernelManager).execute()
            return nb.cells[0].outputs[0]["text"].strip()
        with ThreadPoolExecutor(2) as pool:
            out = list(pool.map(run, range(2)))
        assert out == ["0", "2"], out
        print(socket_folder())
    """)
    procs = [subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    for p in procs:
        out, err = p.communicate(timeout=240)
        assert p.returncode == 0, err[-2000:]
        assert not os.path.exists(out.strip().splitlines()[-1])
