"""A parent process that has imported deftransfer and forks a real CLI run per request:
killed runs start in milliseconds instead of an interpreter's second of imports (POSIX
only: the tests that use it are skipped elsewhere by their fixture)."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: A parent for the CLI runs that are killed: it imports everything a run needs once,
#: then forks a child per run (a real process, started in milliseconds instead of an
#: interpreter's second or so of imports, and so killed while it works, not while it
#: imports). One JSON request a line on stdin, one JSON reply a line on stdout:
#: {"argv", "stdout", "stderr", "env", "kill_at_rename"} -> the child's pid, once main() is about
#: to run; {"wait": pid} -> its exit status (negative: the signal that ended it). With
#: kill_at_rename=k a child kills itself (SIGKILL) at its k-th os.replace, i.e. at an exact
#: point inside the commit.
ZYGOTE = r"""
import contextlib, importlib, json, os, pkgutil, signal, sys, traceback
import deftransfer
for module in pkgutil.walk_packages(deftransfer.__path__, "deftransfer."):
    # (the add-on's modules import bpy, which only Blender's Python has)
    if module.name != "deftransfer.__main__" and not module.name.startswith("deftransfer.blender."):
        importlib.import_module(module.name)
for name in ("concurrent.futures", "plotly.graph_objects", "plotly.io", "plotly.offline",
             "scipy.sparse.linalg", "scipy.spatial", "cvxopt.cholmod"):
    with contextlib.suppress(ImportError):
        importlib.import_module(name)
from deftransfer.cli import main

def child(request, ready):
    for fd, path in ((1, request["stdout"]), (2, request["stderr"])):
        os.dup2(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), fd)
    os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
    os.environ.update(request["env"])
    kill_at = request["kill_at_rename"]
    if kill_at:
        real, count = os.replace, [0]
        def replace(a, b):
            count[0] += 1
            if count[0] == kill_at:
                os.kill(os.getpid(), signal.SIGKILL)
            return real(a, b)
        os.replace = replace
    os.write(ready, b"ready")
    os.close(ready)
    try:
        code = main(request["argv"])
    except BaseException:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)

print("up", flush=True)
for line in sys.stdin:
    request = json.loads(line)
    if "wait" in request:
        _, status = os.waitpid(request["wait"], 0)
        print(os.waitstatus_to_exitcode(status), flush=True)
        continue
    ready_r, ready_w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(ready_r)
        child(request, ready_w)
    os.close(ready_w)
    assert os.read(ready_r, 5) == b"ready"
    os.close(ready_r)
    print(pid, flush=True)
"""


class Child:
    """A CLI run in a child of the zygote: signal it, then wait for its status."""

    def __init__(self, zygote: Zygote, pid: int, stdout: Path, stderr: Path) -> None:
        self.zygote, self.pid, self.stdout_path, self.stderr_path = zygote, pid, stdout, stderr
        self.returncode: int | None = None

    def send_signal(self, sig: int) -> None:
        os.kill(self.pid, sig)  # a child that has exited stays a zombie until waited for

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def communicate(self, timeout: float) -> tuple[str, str]:
        """Wait for the child; returns (its stdout, its stderr), as Popen.communicate
        would."""
        if self.returncode is None:
            self.returncode = int(self.zygote.ask({"wait": self.pid}, timeout))
        return self.stdout_path.read_text(), self.stderr_path.read_text()


class Zygote:
    def __init__(self, folder: Path, env: dict[str, str] | None = None) -> None:
        """A zygote with ``env`` (default: this process's) as its environment."""
        self.folder, self.runs = folder, 0
        # One BLAS thread: the zygote forks, and a fork copies only the calling thread.
        env = {**(os.environ if env is None else env), "OPENBLAS_NUM_THREADS": "1",
               "OMP_NUM_THREADS": "1"}
        self.process = subprocess.Popen([sys.executable, "-c", ZYGOTE], cwd=ROOT, text=True,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        assert self.read(120) == "up"

    def read(self, timeout: float) -> str:
        ready, _, _ = select.select([self.process.stdout], [], [], timeout)
        if not ready:
            self.process.kill()
            raise AssertionError(f"the zygote did not answer within {timeout} s")
        return self.process.stdout.readline().strip()

    def ask(self, request: dict, timeout: float = 60) -> str:
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        return self.read(timeout)

    def spawn(self, argv: list, *, kill_at_rename: int = 0, **env: str) -> Child:
        """Start ``deftransfer argv`` in a child (with ``env`` added to its environment);
        returns once main() is about to run."""
        self.runs += 1
        out, err = self.folder / f"{self.runs}.out", self.folder / f"{self.runs}.err"
        pid = int(self.ask({"argv": [str(a) for a in argv], "stdout": str(out),
                            "stderr": str(err), "env": env, "kill_at_rename": kill_at_rename}))
        return Child(self, pid, out, err)

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait(timeout=30)
        self.process.stdout.close()
