"""SIGINT and SIGTERM (deftransfer.signals): a run stops cleanly, with one line and exit
status 130 or 143, never inside a commit's renames or an import; what it leaves is the
folder as it was or complete (the invariant of helpers.assert_consistent). Real
processes are interrupted at seeded moments: children forked from one parent that has
imported the package (tests/zygote.py)."""

from __future__ import annotations

import os
import random
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest
from helpers import assert_consistent, temporaries, transfer_argv

from deftransfer.cli import main
from deftransfer.io import read_obj

SEED = 20261216



@pytest.mark.parametrize(("sig", "code", "line"), [
    pytest.param(signal.SIGTERM, 143, "deftransfer: terminated (SIGTERM)", id="SIGTERM"),
    pytest.param(signal.SIGINT, 130, "deftransfer: interrupted (SIGINT)", id="SIGINT"),
])
def test_sigterm_and_sigint_exit_cleanly(clip_job, zygote, run_seconds, tmp_path, sig, code, line):
    rng = random.Random(SEED + sig)
    poses = clip_job["poses"]
    stopped = 0
    for i in range(3):
        out = tmp_path / f"o{i}"
        shutil.copytree(clip_job["earlier"], out)
        old_index = (out / "index.html").read_bytes()
        child = zygote.spawn(transfer_argv(out, poses))
        time.sleep(rng.uniform(0.05, 0.35) * run_seconds)
        child.send_signal(sig)
        _, stderr = child.communicate(timeout=60)
        if child.returncode == 0:  # finished before the signal came: nothing to check
            continue
        assert child.returncode == code, stderr
        assert stderr == line + "\n", stderr
        assert temporaries(out) == []
        assert_consistent(out, old_index, [p.stem for p in poses])
        stopped += 1
    assert stopped >= 2, stopped  # the signal comes while the run works, most times



def test_signals_wait_for_the_renames_of_a_commit(clip_job, tmp_path, capsys, monkeypatch):
    """SIGTERM during the renames takes effect after the last one (all or nothing)."""
    out = tmp_path / "out"
    shutil.copytree(clip_job["earlier"], out)
    poses = clip_job["poses"][2:7]
    renamed = []
    real = os.replace

    def replace(a, b):
        if not renamed:
            os.kill(os.getpid(), signal.SIGTERM)  # arrives at the first rename
        renamed.append(Path(b).name)
        return real(a, b)

    monkeypatch.setattr(os, "replace", replace)
    code = main(["transfer", "--poses", *map(str, poses), "--out", str(out), "-q", "--no-html"])
    monkeypatch.undo()
    assert code == 143
    assert capsys.readouterr() == ("", "deftransfer: terminated (SIGTERM)\n")
    assert sorted(renamed) == [f"{p.stem}.obj" for p in poses]
    assert all(len(read_obj(out / name).V) == 162 for name in renamed)
    assert temporaries(out) == []



def test_a_signal_during_an_import_stops_the_run_after_the_import(clip_job, tmp_path, capsys,
                                                                  monkeypatch):
    """SIGTERM while a module is imported is raised once the import is over, never inside
    it: orjson's initialisation (plotly's JSON engine, imported by the first page) reads a
    null pointer if the import it makes of zoneinfo fails, and a stop raised there killed
    the run with SIGSEGV (exit -11, no message). The stop is raised before the commit,
    however long its retry would take: nothing is written or printed."""
    from deftransfer import commands, signals

    monkeypatch.setattr(signals, "RETRY_STOP", 60.0)  # (the run is over long before)

    (tmp_path / "stop_probe.py").write_text(
        "import signal\nsignal.raise_signal(signal.SIGTERM)\nfinished = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "stop_probe", raising=False)
    real = commands.run_transfer

    def importing_first(*args, **kwargs):
        __import__("stop_probe")  # the signal comes inside this import
        return real(*args, **kwargs)

    monkeypatch.setattr(commands, "run_transfer", importing_first)
    out = tmp_path / "out"
    shutil.copytree(clip_job["earlier"], out)
    old_index = (out / "index.html").read_bytes()
    poses = clip_job["poses"][2:7]
    code = main(["transfer", "--poses", *map(str, poses), "--out", str(out), "-q", "--no-html"])
    assert code == 143
    assert capsys.readouterr() == ("", "deftransfer: terminated (SIGTERM)\n")
    assert getattr(sys.modules.get("stop_probe"), "finished", False), "stopped inside the import"
    assert temporaries(out) == []
    assert_consistent(out, old_index, [p.stem for p in poses])



def test_a_signal_that_library_code_wraps_still_stops_cleanly(tmp_path, capsys, monkeypatch):
    """SIGTERM landing while a class is set up (as when plotly imports narwhals for a
    page) comes out as a RuntimeError on Python 3.11; it is a stop all the same."""
    import deftransfer.commands

    class Attribute:
        def __set_name__(self, owner, name):
            os.kill(os.getpid(), signal.SIGTERM)

    def correspond_while_a_class_is_made(*args, **kwargs):
        class Owner:  # noqa: F841
            value = Attribute()

    monkeypatch.setattr(deftransfer.commands, "run_correspond", correspond_while_a_class_is_made)
    code = main(["correspond", "src.obj", "tgt.obj", "markers.yml", "--out",
                 str(tmp_path / "out"), "-q"])
    assert code == 143
    assert capsys.readouterr().err == "deftransfer: terminated (SIGTERM)\n"
