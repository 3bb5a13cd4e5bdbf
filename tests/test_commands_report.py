"""The one note that says ``pip install "deftransfer[fast]"`` when SuperLU is slow and cvxopt
is not installed (cvxopt is an extra: it is GPL-3)."""

from __future__ import annotations

import pytest
from helpers import bend, icosphere, write_obj_text

from deftransfer import linalg
from deftransfer.cli import main
from deftransfer.commands import report

HINT = 'pip install "deftransfer[fast]"'


@pytest.fixture
def job(tmp_path):
    V, F = icosphere(2)
    write_obj_text(tmp_path / "src.obj", V, F)
    write_obj_text(tmp_path / "tgt.obj", V * [1.0, 1.5, 0.8], F)
    (tmp_path / "m.txt").write_text("".join(f"{i} {i}\n" for i in (0, 1, 2, 3, 7)))
    write_obj_text(tmp_path / "p1.obj", bend(V, 0.2), F)
    return tmp_path


@pytest.fixture
def slow_without_cvxopt(monkeypatch):
    """Every factorisation counts as slow, and cvxopt as not installed."""
    monkeypatch.setattr(report, "SLOW_FACTORISATION_SECONDS", 0.0)
    real = linalg.backend_available
    monkeypatch.setattr(linalg, "backend_available",
                        lambda name: name != "cvxopt" and real(name))


def notes(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("deftransfer: note:")]


def test_the_note_names_the_extra_and_its_licence(monkeypatch):
    real = linalg.backend_available
    monkeypatch.setattr(linalg, "backend_available",
                        lambda name: name != "cvxopt" and real(name))
    assert report.slow_factorisation_notes(1.0, "splu") == []  # fast enough
    assert report.slow_factorisation_notes(60.0, "cholmod") == []  # not SuperLU
    (note,) = report.slow_factorisation_notes(60.0, "splu-metis")
    assert note.startswith("the factorisation took 60.0 s with SciPy's SuperLU (splu-metis)")
    assert HINT in note and "GPL-3" in note


@pytest.mark.parametrize(("machine", "named"), [("x86_64", True), ("AMD64", True),
                                                ("arm64", False)])
def test_the_note_names_the_pardiso_extra_where_mkl_has_wheels(monkeypatch, machine, named):
    real = linalg.backend_available
    monkeypatch.setattr(linalg, "backend_available",
                        lambda name: name not in ("cvxopt", "pardiso") and real(name))
    monkeypatch.setattr(report.platform, "machine", lambda: machine)
    (note,) = report.slow_factorisation_notes(60.0, "splu")
    assert ('pip install "deftransfer[pardiso]"' in note) == named
    assert HINT in note


def test_correspond_and_transfer_say_it_once(job, slow_without_cvxopt, capsys):
    out = job / "out"
    assert main(["correspond", str(job / "src.obj"), str(job / "tgt.obj"), str(job / "m.txt"),
                 "--out", str(out), "--solver", "splu", "--no-html", "-q"]) == 0
    (line,) = notes(capsys.readouterr().err)
    assert HINT in line and "GPL-3" in line and "SuperLU (splu)" in line
    assert main(["transfer", "--poses", str(job / "p1.obj"), "--out", str(out), "--no-html",
                 "-q"]) == 0
    assert [HINT in line for line in notes(capsys.readouterr().err)] == [True]


def test_run_says_it_once_for_both_steps(job, slow_without_cvxopt, capsys):
    config = job / "job.yaml"
    config.write_text("source: {reference: src.obj, poses: [p1.obj]}\n"
                      "target: {reference: tgt.obj}\nmarkers: m.txt\n"
                      "settings: {solver: splu}\n")
    assert main(["run", str(config), "--out", str(job / "out"), "--no-html", "-q"]) == 0
    assert [HINT in line for line in notes(capsys.readouterr().err)] == [True]


def test_no_note_when_cvxopt_is_there_or_the_backend_is_not_superlu(job, monkeypatch, capsys):
    monkeypatch.setattr(report, "SLOW_FACTORISATION_SECONDS", 0.0)
    monkeypatch.setattr(linalg, "backend_available", lambda name: True)
    assert main(["correspond", str(job / "src.obj"), str(job / "tgt.obj"), str(job / "m.txt"),
                 "--out", str(job / "out"), "--solver", "splu", "--no-html", "-q"]) == 0
    assert notes(capsys.readouterr().err) == []
