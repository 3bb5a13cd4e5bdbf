"""Input limits (deftransfer.io.input_files): YAML alias bombs, devices, FIFOs, sizes and
huge polygons fail fast, in one line, through the CLI."""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import (
    ROOT,
    assert_one_line_error,
    icosphere,
    put,
    run_cli,
)

from deftransfer.errors import MeshError
from deftransfer.io import read_obj

# --------------------------------------------------------------------------------------
# Input limits: alias bombs, devices, FIFOs, sizes, huge polygons

LAUGHS = "".join(
    f"{k}: &{k} [{', '.join(['*' + p] * 9) if p else ', '.join(['0'] * 9)}]\n"
    for p, k in zip(["", *"abcdefgh"], "abcdefghi", strict=True)
)  # nine lines that stand for 9**9 values


def bomb_files(inputs: Path, tmp: Path) -> dict[str, list]:
    """The CLI runs that once expanded a "billion laughs" (markers, settings, w_closest,
    config paths and inline markers)."""
    put(tmp / "markers.yml", LAUGHS + "markers: *i\n")
    put(tmp / "settings.yml", LAUGHS + "settings: {w_closest: *i}\n")
    put(tmp / "paths.yml", LAUGHS + f"source: {{reference: {inputs / 'src.obj'}, poses: *i}}\n"
        f"target: {{reference: {inputs / 'tgt.obj'}}}\nmarkers: {inputs / 'm.yml'}\n")
    put(tmp / "inline.yml", LAUGHS + f"source: {{reference: {inputs / 'src.obj'}}}\n"
        f"target: {{reference: {inputs / 'tgt.obj'}}}\nmarkers: *i\n")
    src, tgt = inputs / "src.obj", inputs / "tgt.obj"
    return {"markers": ["correspond", src, tgt, tmp / "markers.yml"],
            "settings": ["correspond", src, tgt, inputs / "m.yml", "--settings",
                         tmp / "settings.yml"],
            "config paths": ["run", tmp / "paths.yml"],
            "config markers": ["run", tmp / "inline.yml"]}


def test_yaml_alias_bombs_fail_fast_in_little_memory(inputs, tmp_path):
    """Each bomb: one short error line; the whole child stays under 500 MiB."""
    runs = bomb_files(inputs, tmp_path)
    code = (
        "import json, resource, sys, contextlib, io\n"
        "from deftransfer.cli import main\n"
        "out = []\n"
        "for argv in json.loads(sys.argv[1]):\n"
        "    err = io.StringIO()\n"
        "    with contextlib.redirect_stderr(err):\n"
        "        out.append([main(argv + ['--out', sys.argv[2], '-q']), err.getvalue()])\n"
        "print(json.dumps([out, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss]))\n"
    )
    argv = json.dumps([[str(a) for a in run] for run in runs.values()])
    # Through a small parent: Linux keeps ru_maxrss across exec, so a child forked
    # straight from pytest (hundreds of MiB by now) would report pytest's size.
    parent = ("import resource, subprocess, sys\n"
              "done = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
              "print(done.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
              "print(done.stdout, done.stderr, end='')\n")
    done = subprocess.run([sys.executable, "-c", parent, sys.executable, "-c", code, argv,
                           str(tmp_path / "o")], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    status, peak_kib = map(int, done.stdout.splitlines()[0].split())
    assert status == 0, done.stdout
    results, _ = json.loads(done.stdout.splitlines()[1])
    for what, (status, err) in zip(runs, results, strict=True):
        assert status == 2 and err.count("\n") == 1 and len(err) < 400, (what, err[:500])
        assert re.search(r"\.yml: the YAML stands for more than 1,000,000 values once its "
                         r"aliases \(\*name\) are expanded \(line \d+\)", err), (what, err)
    assert peak_kib / 1024 < 500, f"peak {peak_kib / 1024:.0f} MiB"  # 64 MiB here
    assert not (tmp_path / "o").exists()


def test_yaml_aliases_of_a_normal_size_are_accepted(tmp_path):
    """PyYAML writes aliases for shared objects; a few are fine."""
    from deftransfer.io import read_markers

    path = put(tmp_path / "m.yml", "pair: &p [1, 2]\nmarkers: [*p, [3, 4], {5: 6}]\n")
    assert read_markers(path).tolist() == [[1, 2], [3, 4], [5, 6]]


@pytest.mark.parametrize("kind", ["character device", "FIFO"])
@pytest.mark.parametrize("role", ["pose", "source", "markers", "config", "settings"])
def test_only_regular_files_are_read(inputs, tmp_path, capsys, kind, role):
    """/dev/zero once read forever and a FIFO hung: both are refused at once."""
    if kind == "FIFO":
        special = tmp_path / "pipe.obj"
        os.mkfifo(special)
        # If a regression blocks on the FIFO, open it for writing so the test fails
        # instead of hanging.
        def unblock():
            time.sleep(20)
            with contextlib.suppress(OSError):
                os.close(os.open(special, os.O_WRONLY | os.O_NONBLOCK))
        threading.Thread(target=unblock, daemon=True).start()
        match = r"pipe\.obj: is a FIFO \(named pipe\), not a \w+ file; deftransfer reads only"
    else:
        special = Path("/dev/zero")
        match = r"/dev/zero: is a character device, not a \w+ file; deftransfer reads only"
    corr = inputs / "corr" / "correspondence.npz"
    argv = {
        "pose": ["transfer", "--poses", special, "--correspondence", corr],
        "source": ["correspond", special, inputs / "tgt.obj", inputs / "m.yml"],
        "markers": ["correspond", inputs / "src.obj", inputs / "tgt.obj", special],
        "config": ["run", special],
        "settings": ["correspond", inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml",
                     "--settings", special],
    }[role]
    t0 = time.perf_counter()
    code, stdout, err = run_cli([*argv, "--out", tmp_path / "o", "-q"], capsys)
    assert_one_line_error(code, stdout, err, match)
    assert time.perf_counter() - t0 < 15


def test_input_size_limit(inputs, tmp_path, capsys, monkeypatch):
    big = put(tmp_path / "m.txt", "".join(f"{i} {i}\n" for i in range(300)))  # 2.7 KiB
    monkeypatch.setenv("DEFTRANSFER_MAX_INPUT_MB", "0.001")
    code, stdout, err = run_cli(["correspond", inputs / "src.obj", inputs / "src.obj", big,
                                 "--out", tmp_path / "o", "-q"], capsys)
    assert_one_line_error(code, stdout, err, r"src\.obj: is 0\.0 MiB, more than the 0\.0 MiB "
                          r"deftransfer reads from a mesh file; if it is right, set "
                          r"DEFTRANSFER_MAX_INPUT_MB to a larger size in MiB")
    from deftransfer.io.input_files import MAX_INPUT_BYTES, input_limit

    monkeypatch.delenv("DEFTRANSFER_MAX_INPUT_MB")
    assert input_limit("mesh") == MAX_INPUT_BYTES["mesh"] == 1 << 30
    assert input_limit("marker") == 1 << 20


def test_quoted_input_is_cut_in_messages(tmp_path):
    line = "v 1 2 " + "x" * 100_000
    with pytest.raises(MeshError) as caught:
        read_obj(put(tmp_path / "m.obj", f"v 0 0 0\n{line}\nv 0 1 0\nf 1 2 3\n"))
    message = str(caught.value)
    assert len(message) < 300 and "(100006 characters)" in message, message


def fan_obj(path: Path, corners: int, *, cycle: int | None) -> Path:
    """One polygon of ``corners`` corners: a disk (distinct vertices), or cycling over
    the first ``cycle`` vertices of a sphere written before it."""
    if cycle is None:
        t = np.linspace(0, 2 * np.pi, corners, endpoint=False)
        V, idx = np.stack([np.cos(t), np.sin(t), 0 * t], 1), np.arange(corners)
        head = "".join(f"v {x:.9f} {y:.9f} {z:.1f}\n" for x, y, z in V.tolist())
    else:
        V, F = icosphere(2)
        head = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in V.tolist())
        head += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
        idx = F[0][np.arange(corners) % cycle]
    path.write_text(head + "f " + " ".join(str(i + 1) for i in idx) + "\n")
    return path


@pytest.mark.parametrize("cycle", [None, 3], ids=["disk", "repeated-vertices"])
def test_a_100000_corner_face_is_linear(tmp_path, cycle):
    import tracemalloc

    from deftransfer.geometry import MAX_EDGE_FAN, triangle_adjacency

    path = fan_obj(tmp_path / "fan.obj", 100_000, cycle=cycle)
    tracemalloc.start()
    try:
        mesh = read_obj(path)
        pairs = triangle_adjacency(mesh.F)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert mesh.polygon_sizes.max() == 100_000
    m = len(mesh.F)
    assert len(pairs) <= MAX_EDGE_FAN * (MAX_EDGE_FAN - 1) // 2 * 3 * m
    assert peak < 200 * 2**20, f"{peak / 2**20:.0f} MiB"


def test_a_100000_corner_face_transfers(inputs, tmp_path, capsys):
    """The fan over repeated vertices in the source: correspond and transfer work."""
    src = fan_obj(tmp_path / "src.obj", 100_000, cycle=3)
    out = tmp_path / "o"
    assert run_cli(["correspond", src, inputs / "tgt.obj", inputs / "m.yml", "--out", out,
                    "--no-html", "-q"], capsys)[0] == 0
    code, _, err = run_cli(["transfer", "--poses", src, "--out", out, "--no-html", "-q"], capsys)
    assert code == 0, err
    assert np.isfinite(read_obj(out / "src.obj").V).all()


