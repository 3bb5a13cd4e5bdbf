"""A parent process that has imported deftransfer and forks a real CLI run per request:
killed runs start in milliseconds instead of an interpreter's second of imports (POSIX
only: the tests that use it are skipped elsewhere by their fixture)."""

from __future__ import annotations

import json
import os
import pickle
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
#: {"argv", "stdout", "stderr", "env", "kill", "call"} -> the child's pid, once main() is
#: about to run; {"wait": pid} -> its exit status (negative: the signal that ended it).
#: With "kill" {"renames": k} a child kills itself (SIGKILL) right after its commit's k-th
#: rename of a result into place (0: once its commit records are written, before the
#: first), with {"records": j} right after it wrote j commit records: exact points inside
#: a commit, reached through the library's file-system seam (deftransfer.output.filesystem.FILES).
#: With "call", a pickle file of (function, args), the child calls that instead of main().
#: The parent makes a page of each kind once before it forks (a process's first pages
#: cost about 25 ms more than the next: in every child that writes pages otherwise).
ZYGOTE = r"""
import contextlib, importlib, json, os, pickle, pkgutil, signal, sys, traceback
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
from deftransfer.output import atomic, filesystem
# a process's first pages cost more than the next ones (imports, first calls: about
# 25 ms a child): made once here, not in every child that writes pages
import numpy as _np
from deftransfer import web as _web
_V = _np.eye(4, 3)
_F = _np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
_web.pose_html(V_source=_V, F_source=_F, V_target=_V, F_target=_F, title="warm",
               markers=_np.array([[0, 0]]))
_web.animation_html(F_source=_F, F_target=_F, source_frames=_V[None], target_frames=_V[None],
                    names=["warm"])
_web.correspondence_html(V_source_deformed=_V, F_source=_F, V_target=_V, F_target=_F,
                         pairs=_np.array([[0, 0]]), markers=_np.array([[0, 0]]))

class Killing(filesystem.FileSystem):
    def __init__(self, renames=None, records=None):
        self.renames, self.records, self.done, self.written = renames, records, 0, 0

    def replace(self, src, dst):
        staged = os.path.basename(os.path.dirname(src)).startswith(atomic.STAGING_PREFIX)
        result = staged and not os.path.basename(os.path.dirname(dst)).startswith(
            atomic.STAGING_PREFIX)
        if result and self.renames == 0:
            os.kill(os.getpid(), signal.SIGKILL)  # every record written, nothing renamed
        super().replace(src, dst)
        if os.path.basename(dst) == atomic.COMMIT_RECORD:
            self.written += 1
            if self.written == self.records:
                os.kill(os.getpid(), signal.SIGKILL)
        elif result:
            self.done += 1
            if self.done == self.renames:
                os.kill(os.getpid(), signal.SIGKILL)

    def rename(self, src, dst):  # a new record
        super().rename(src, dst)
        if os.path.basename(dst) == atomic.COMMIT_RECORD:
            self.written += 1
            if self.written == self.records:
                os.kill(os.getpid(), signal.SIGKILL)

def child(request, ready):
    for fd, path in ((1, request["stdout"]), (2, request["stderr"])):
        os.dup2(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), fd)
    os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
    os.environ.update(request["env"])
    if request["kill"] is not None:
        filesystem.FILES = Killing(**request["kill"])
    os.write(ready, b"ready")
    os.close(ready)
    try:
        if request["call"]:
            with open(request["call"], "rb") as fh:
                function, args = pickle.load(fh)
            function(*args)
            code = 0
        else:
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

    def spawn(self, argv: list, *, kill: dict | None = None, call: tuple | None = None,
              **env: str) -> Child:
        """Start ``deftransfer argv`` in a child (with ``env`` added to its environment;
        ``kill``: where it kills itself, see ZYGOTE; ``call``: (function, args) to run
        instead of the CLI); returns once it is about to run."""
        self.runs += 1
        out, err = self.folder / f"{self.runs}.out", self.folder / f"{self.runs}.err"
        called = ""
        if call is not None:
            called = str(self.folder / f"{self.runs}.call")
            with open(called, "wb") as fh:
                pickle.dump(call, fh)
        pid = int(self.ask({"argv": [str(a) for a in argv], "stdout": str(out),
                            "stderr": str(err), "env": env, "kill": kill, "call": called}))
        return Child(self, pid, out, err)

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait(timeout=30)
        self.process.stdout.close()
