"""Windows and macOS: nothing POSIX-only is needed to import or run deftransfer.

No Windows machine runs these tests, so a child Python stands in for one: a
``sitecustomize`` on its PYTHONPATH blocks ``fcntl`` (``import fcntl`` raises
ImportError), deletes ``os.O_NONBLOCK`` and ``os.O_CLOEXEC``, makes ``os.open`` of a
folder fail with PermissionError as Windows does, makes ``shutil.rmtree`` work without
folder descriptors as on Windows, and provides an ``msvcrt`` whose ``locking`` conflicts
between open files as Windows' locks do (built on ``flock``). The CLI then runs every
command there: forked from one pre-imported stand-in (tests/zygote.py), but for the runs
that need an interpreter of their own (the imports, the demo, the consoles). Text inputs
with CRLF line ends, read by every reader of a job, are tested in this process. What
Windows refuses, emulated in process, is tested in the module that copes with it: a
destination another program holds open and folders that cannot be opened in
test_output_filesystem, a staging folder that cannot be renamed while a file in it is
open in test_output_atomic; the streams' error handler in test_cli.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, bend, icosphere, write_obj_text, write_sphere_job

from deftransfer.cli import main
from deftransfer.io import read_obj

WINDOWS_LIKE = textwrap.dedent('''
    """Stands in for Windows (tests/test_portability.py)."""
    import errno, os, shutil, subprocess, sys, types  # subprocess: before msvcrt exists
    import fcntl as _fcntl

    def _locking(fd, mode, nbytes):
        if mode == 0:  # LK_UNLCK
            _fcntl.flock(fd, _fcntl.LOCK_UN)
            return
        try:
            _fcntl.flock(fd, _fcntl.LOCK_EX | _fcntl.LOCK_NB)
        except BlockingIOError:
            raise PermissionError(errno.EACCES, "Permission denied") from None

    msvcrt = types.ModuleType("msvcrt")
    msvcrt.LK_UNLCK, msvcrt.LK_LOCK, msvcrt.LK_NBLCK = 0, 1, 2
    msvcrt.locking = _locking
    sys.modules["msvcrt"] = msvcrt
    sys.modules["fcntl"] = None
    del os.O_NONBLOCK, os.O_CLOEXEC
    _open = os.open

    def _open_no_folder(path, flags, mode=0o777, *, dir_fd=None):
        if dir_fd is None and os.path.isdir(path):
            raise PermissionError(errno.EACCES, "Permission denied", os.fspath(path))
        return _open(path, flags, mode, dir_fd=dir_fd)

    os.open = _open_no_folder
    shutil._use_fd_functions = False
''')


@pytest.fixture(scope="module")
def windows_like(tmp_path_factory) -> dict:
    """The environment of a child Python that stands in for Windows."""
    shim = tmp_path_factory.mktemp("windows-like")
    (shim / "sitecustomize.py").write_text(WINDOWS_LIKE)
    path = os.pathsep.join([str(shim), str(ROOT), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": path}


def python(env: dict, *args: str, cwd: Path = ROOT, timeout: float = 120,
           **extra: str) -> subprocess.CompletedProcess:
    """Run the child Python; its output is decoded as its console's encoding."""
    encoding = extra.get("PYTHONIOENCODING", "utf-8")
    return subprocess.run([sys.executable, *args], cwd=cwd, env={**env, **extra},
                          capture_output=True, encoding=encoding, timeout=timeout)


def cli(env: dict, *argv, **extra) -> subprocess.CompletedProcess:
    return python(env, "-m", "deftransfer", *map(str, argv), **extra)


@pytest.fixture(scope="module")
def windows_zygote(windows_like, tmp_path_factory):
    """The stand-in as a pre-imported parent (tests/zygote.py) that forks a process per
    CLI run: for the runs that need no interpreter of their own (a console's encoding is
    set when one starts, so those runs, and the imports, get a fresh Python)."""
    from zygote import Zygote

    if not hasattr(os, "fork"):
        pytest.skip("the stand-in forks its runs")
    parent = Zygote(tmp_path_factory.mktemp("zygote"), env=windows_like)
    yield parent
    parent.close()


def forked(zygote, *argv, timeout: float = 120, kill: dict | None = None,
           **env: str) -> subprocess.CompletedProcess:
    """``deftransfer argv`` in a process forked from the stand-in ``zygote`` (``kill``: where
    it kills itself, see tests/zygote.py)."""
    child = zygote.spawn(list(argv), kill=kill, **env)
    out, err = child.communicate(timeout=timeout)
    return subprocess.CompletedProcess(argv, child.returncode, out, err)


@pytest.fixture(scope="module")
def job(tmp_path_factory) -> Path:
    return write_sphere_job(tmp_path_factory.mktemp("job"),
                            poses={f"p{i}": 0.2 * i for i in range(3)})


# --------------------------------------------------------------------------------------
# The stand-in


def test_the_stand_in_has_what_windows_has_and_lacks_what_it_lacks(windows_like, tmp_path):
    probe = ("import os, sys\n"
             "try:\n    import fcntl\nexcept ImportError:\n    print('no fcntl')\n"
             "print(hasattr(os, 'O_NONBLOCK'), hasattr(os, 'O_CLOEXEC'))\n"
             "try:\n    os.open(sys.argv[1], os.O_RDONLY)\n"
             "except PermissionError:\n    print('no folder opens')\n"
             "import msvcrt; print(msvcrt.LK_NBLCK)\n")
    done = python(windows_like, "-c", probe, str(tmp_path))
    assert done.stdout.split("\n")[:4] == ["no fcntl", "False False", "no folder opens", "2"]


def test_the_package_imports_without_posix(windows_like):
    done = python(windows_like, "-c", "import deftransfer.io, deftransfer.output.commit, "
                  "deftransfer.output.atomic, deftransfer.cli, deftransfer.commands.streaming; "
                  "print('ok')")
    assert (done.returncode, done.stdout, done.stderr) == (0, "ok\n", "")


# --------------------------------------------------------------------------------------
# The CLI there


@pytest.fixture(scope="module")
def windows_demo(windows_like, windows_zygote, tmp_path_factory) -> tuple[Path, list]:
    """``deftransfer demo`` run twice there into one folder whose name is not ASCII: first
    by ``python -m deftransfer`` on a console that encodes only ASCII, then forked, on a
    UTF-8 one (the second replaces the first's results). The folder and the two runs."""
    out = tmp_path_factory.mktemp("demo") / "démo → ×"
    runs = [cli(windows_like, "demo", "--out", out, "-q", PYTHONIOENCODING="ascii"),
            forked(windows_zygote, "demo", "--out", out, "-q")]
    return out, runs


def test_demo_runs_twice_into_one_folder(windows_demo):
    out, runs = windows_demo
    for done in runs:
        assert done.returncode == 0, done.stderr
        assert [line for line in done.stderr.splitlines()
                if not line.startswith("deftransfer: note:")] == []
    assert (out / "index.html").is_file()
    assert not [p for p in out.iterdir() if p.name.startswith(".deftransfer")]


@pytest.fixture(scope="module")
def windows_corr(windows_zygote, job, tmp_path_factory) -> Path:
    """A folder with ``deftransfer correspond``'s results on the job, made there."""
    out = tmp_path_factory.mktemp("corr")
    done = forked(windows_zygote, "correspond", job / "src.obj", job / "tgt.obj", job / "m.txt",
               "--out", out, "-q")
    assert done.returncode == 0, done.stderr
    assert (out / "correspondence.npz").is_file() and (out / "correspondence.html").is_file()
    return out


def with_correspondence(windows_corr: Path, out: Path) -> Path:
    """``out``, a new folder holding the correspondence made there (as the user's earlier
    ``correspond --no-html`` would have left it)."""
    out.mkdir()
    shutil.copy(windows_corr / "correspondence.npz", out)
    return out


def test_correspond_transfer_and_view(windows_zygote, job, windows_corr, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(windows_corr, out)
    for _ in range(2):
        done = forked(windows_zygote, "transfer", "--poses", job / "p0.obj", job / "p1.obj",
                   job / "p2.obj", "--out", out, "--format", "obj,glb,pc2", "-q")
        assert done.returncode == 0, done.stderr
    assert {p.name for p in out.iterdir() if p.suffix in (".obj", ".glb", ".pc2")} == {
        "p0.obj", "p1.obj", "p2.obj", "tgt.glb", "tgt.pc2"}
    assert len(read_obj(out / "p2.obj").V) == 162
    done = forked(windows_zygote, "view", out)
    assert (done.returncode, done.stdout) == (0, f"{out.resolve() / 'index.html'}\n")
    assert not [p for p in out.iterdir() if p.name.startswith(".deftransfer")]


def test_concurrent_transfers_take_turns_on_the_msvcrt_lock(windows_zygote, job, windows_corr,
                                                             tmp_path):
    out = with_correspondence(windows_corr, tmp_path / "out")
    children = [windows_zygote.spawn(["transfer", "--poses", job / pose, "--out", out, "-q"])
                for pose in ("p1.obj", "p2.obj")]
    for child in children:
        _, err = child.communicate(timeout=120)
        assert child.returncode == 0, err
    index = (out / "index.html").read_text()
    assert "p1.html" in index and "p2.html" in index


def test_a_commit_killed_there_is_finished_by_view(windows_zygote, job, windows_corr, tmp_path):
    out = with_correspondence(windows_corr, tmp_path / "out")
    done = forked(windows_zygote, "transfer", "--poses", job / "p1.obj", "--out", out, "-q",
                  kill={"renames": 1})
    assert done.returncode == -9
    assert not (out / "index.html").exists()
    done = forked(windows_zygote, "view", out)
    assert done.returncode == 0, done.stderr
    assert "finished putting in place" in done.stderr
    assert (out / "index.html").is_file() and (out / "p1.html").is_file()


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs os.mkfifo")
def test_a_fifo_or_a_folder_is_refused_without_o_nonblock(windows_zygote, job, tmp_path):
    os.mkfifo(tmp_path / "markers.txt")  # opening it would wait for a writer
    done = forked(windows_zygote, "correspond", job / "src.obj", job / "tgt.obj",
                  tmp_path / "markers.txt", "--out", tmp_path / "out", timeout=60)
    assert done.returncode == 2
    assert done.stderr.endswith("is a FIFO (named pipe), not a marker file; deftransfer "
                                "reads only regular files: save the data to a file and give "
                                "its path\n")
    done = forked(windows_zygote, "correspond", tmp_path, job / "tgt.obj", job / "m.txt")
    assert done.returncode == 2
    assert done.stderr == (f"deftransfer: error: {tmp_path}: is a folder, not a mesh file; "
                           "give the path of the file\n")


# --------------------------------------------------------------------------------------
# Consoles without UTF-8


def test_a_console_without_utf8_gets_escapes_not_a_crash(windows_like, windows_demo, tmp_path):
    _, (ascii_console, _) = windows_demo
    assert ascii_console.returncode == 0, ascii_console.stderr
    assert "d\\xe9mo \\u2192 \\xd7" in ascii_console.stdout
    done = cli(windows_like, "view", tmp_path / "nowhere → ×", PYTHONIOENCODING="cp1252")
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "nowhere \\u2192 ×" in done.stderr


# --------------------------------------------------------------------------------------
# CRLF line ends in every text input


def crlf(path: Path) -> Path:
    path.write_bytes(path.read_bytes().replace(b"\r\n", b"\n").replace(b"\n", b"\r\n"))
    return path


def test_crlf_inputs_read_as_lf_ones(tmp_path, capsys):
    Vs, Fs = icosphere(2)
    lf, cr = tmp_path / "lf", tmp_path / "crlf"
    for d in (lf, cr):
        d.mkdir()
        write_obj_text(d / "src.obj", Vs, Fs, extra="mtllib src.mtl\nusemtl skin\n")
        write_obj_text(d / "tgt.obj", Vs * [1.0, 1.6, 0.7], Fs,
                       extra="mtllib tgt.mtl\nusemtl skin\n")
        for name in ("src", "tgt"):
            (d / f"{name}.mtl").write_text("newmtl skin\nKd 0.8 0.5 0.3\n")
        write_obj_text(d / "p1.obj", bend(Vs, 0.3), Fs)
        (d / "m.yml").write_text("markers:\n" + "".join(f'  - "{i}:{i}"\n' for i in (0, 1, 2,
                                                                                      3, 7)))
        (d / "m.txt").write_text("# source target\n0 0\n1 1\n2 2\n3 3\n7 7\n")
        (d / "m.cons").write_text("5\n0, 0\n1, 1\n2, 2\n3, 3\n7, 7\n")
        (d / "job.yaml").write_text("# a job\nsource:\n  reference: src.obj\n  poses: "
                                    "[p1.obj]\ntarget:\n  reference: tgt.obj\nmarkers: m.yml\n"
                                    "settings:\n  w_closest: [0, 10, 100]\n")
    for path in cr.iterdir():
        crlf(path)
    assert b"\r\n" in (cr / "src.obj").read_bytes() and b"\r\n" in (cr / "m.cons").read_bytes()
    for d in (lf, cr):
        for markers in ("m.txt", "m.cons"):
            assert main(["correspond", str(d / "src.obj"), str(d / "tgt.obj"), str(d / markers),
                         "--out", str(d / "o"), "--no-html", "-q"]) == 0
        assert main(["run", str(d / "job.yaml"), "--out", str(d / "o"), "-q",
                     "--format", "obj,glb"]) == 0
        assert main(["run", str(d / "job.yaml"), "--out", str(d / "o"), "-q"]) == 0  # replaces
    capsys.readouterr()
    np.testing.assert_array_equal(read_obj(cr / "o" / "p1.obj").V, read_obj(lf / "o" / "p1.obj").V)
    assert b"\r\n" in (cr / "o" / "p1.obj").read_bytes()  # the target's line ends are kept
