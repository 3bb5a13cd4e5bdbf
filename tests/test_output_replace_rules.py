"""What a result may replace (deftransfer.output.replace_rules): never a run's input (by
identity: hard and symbolic links count), only a previous result of this tool for the
same target (OBJs by their header, the one-file formats by their own readers), never a
file of the user's."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest
from helpers import (
    MARKERS,
    assert_one_line_error,
    bend,
    icosphere,
    run_cli,
    snapshot,
    write_obj_text,
)

from deftransfer.commands import run_correspond, run_transfer
from deftransfer.errors import OutputError
from deftransfer.io import read_obj
from deftransfer.settings import OutputOptions


def test_a_result_obj_is_replaced_only_for_its_own_target(tmp_path):
    from deftransfer.io import result_header
    from deftransfer.output.replace_rules import result_for

    target, other = tmp_path / "lion.obj", tmp_path / "cat.obj"
    header = result_header(target=target, pose="walk_01", correspondence="c.npz", version="1")
    result = tmp_path / "walk_01.obj"
    result.write_text("".join(f"# {line}\n" for line in header.splitlines()) + "v 0 0 0\n")
    users = tmp_path / "notes.obj"
    users.write_text("# deftransfer is mentioned, but this is no result\nv 0 0 0\n")
    assert result_for(target)(result) and result_for(None)(result)
    assert not result_for(other)(result)
    assert not result_for(target)(users) and not result_for(None)(users)


def test_one_file_formats_are_replaced_when_their_reader_reads_them_for_the_target(
        tmp_path, sphere):
    from deftransfer.io import PoseSet, mesh_from_arrays, output_format
    from deftransfer.output.replace_rules import format_result_for

    V, F = sphere
    target = mesh_from_arrays(V, F)

    def obj_rule(path):
        return True

    assert format_result_for(output_format("obj"), target, obj_rule) is obj_rule
    rule = format_result_for(output_format("npz"), target, obj_rule)
    (data,) = [d for _, d in output_format("npz").write(PoseSet(
        mesh=target, V_poses=V[None], names=("p",), name="poses"))]
    (tmp_path / "poses.npz").write_bytes(data)
    (tmp_path / "users.npz").write_bytes(b"deftransfer, but not an archive")
    assert rule(tmp_path / "poses.npz") and not rule(tmp_path / "users.npz")
    smaller = mesh_from_arrays(*icosphere(1))  # poses of another target
    assert not format_result_for(output_format("npz"), smaller, obj_rule)(tmp_path / "poses.npz")


@pytest.fixture
def spread(tmp_path) -> dict[str, Path]:
    """A job whose inputs sit in separate folders, and a pose named like the target."""
    Vs, Fs = icosphere(2)
    folders = {k: tmp_path / k for k in ("src", "tgt", "poses", "mk", "cfg")}
    for f in folders.values():
        f.mkdir()
    write_obj_text(folders["src"] / "src.obj", Vs, Fs)
    write_obj_text(folders["tgt"] / "tgt.obj", Vs * [1.0, 1.6, 0.7], Fs)
    for name, amount in (("p1", 0.4), ("tgt", 0.8)):
        write_obj_text(folders["poses"] / f"{name}.obj", bend(Vs, amount), Fs)
    (folders["mk"] / "m.yml").write_text("markers: [" + ", ".join(f'"{i}:{i}"' for i in MARKERS)
                                         + "]\n")
    (folders["cfg"] / "job.yml").write_text(
        "source:\n  reference: ../src/src.obj\n  poses: [../poses/p1.obj, ../poses/tgt.obj]\n"
        "target:\n  reference: ../tgt/tgt.obj\nmarkers: ../mk/m.yml\n")
    return folders


@pytest.mark.parametrize("command", ["run", "correspond+transfer"])
@pytest.mark.parametrize("folder", ["src", "tgt", "poses", "mk", "cfg"])
def test_out_in_an_input_folder_never_replaces_an_input(spread, capsys, command, folder):
    before = {role: snapshot(f) for role, f in spread.items()}
    out = spread[folder]
    poses = [spread["poses"] / "p1.obj", spread["poses"] / "tgt.obj"]
    if command == "run":
        runs = [["run", spread["cfg"] / "job.yml"]]
    else:
        runs = [["correspond", spread["src"] / "src.obj", spread["tgt"] / "tgt.obj",
                 spread["mk"] / "m.yml"], ["transfer", "--poses", *poses]]
    for argv in runs:
        code, stdout, err = run_cli([*argv, "--out", out, "-q"], capsys)
        if code:
            break
    for role, files in before.items():  # no input changed, whatever happened
        now = snapshot(spread[role])
        assert {k: now[k] for k in files} == files, role
    clash = {"poses": "poses/p1.obj: is the input pose .*poses/p1.obj",
             "tgt": "tgt/tgt.obj: is the input target mesh .*tgt/tgt.obj"}.get(folder)
    if clash:
        assert_one_line_error(code, stdout, err, clash + "; writing the result there would "
                              "replace it: choose another output folder with --out")
        assert not (out / "index.html").exists()  # refused before anything was written
    else:
        assert code == 0, err
        assert (out / "p1.obj").is_file() and (out / "index.html").is_file()


def test_a_hard_link_to_an_input_is_refused(inputs, tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    os.link(inputs / "p1.obj", out / "walk.obj")
    pose = shutil.copy(inputs / "p2.obj", tmp_path / "walk.obj")
    before = (inputs / "p1.obj").read_bytes()
    code, stdout, err = run_cli(["transfer", "--poses", pose, "--correspondence",
                                 inputs / "corr" / "correspondence.npz", "--out", out, "-q"],
                                capsys)
    # out/walk.obj is a hard link to p1.obj: while p1.obj is no input of the run, it is
    # just a file the user put there; once p1.obj is an input, it is that input.
    assert_one_line_error(code, stdout, err, r"o/walk\.obj: exists and is not a result of "
                          r"deftransfer for this target")
    code, stdout, err = run_cli(["transfer", "--poses", pose, inputs / "p1.obj",
                                 "--correspondence", inputs / "corr" / "correspondence.npz",
                                 "--out", out, "-q"], capsys)
    assert_one_line_error(code, stdout, err, r"o/walk\.obj: is the input pose .*inputs\d*/"
                          r"p1\.obj \(the same file\)")
    assert (inputs / "p1.obj").read_bytes() == before


@pytest.mark.parametrize("name", ["index.html", "p1.obj", "plotly.min.js", "reference.html"])
def test_files_not_written_by_deftransfer_are_not_replaced(inputs, tmp_path, capsys, name):
    out = tmp_path / "o"
    out.mkdir()
    (out / name).write_text("the user's own file\n")
    code, stdout, err = run_cli(["transfer", "--poses", inputs / "p1.obj", "--correspondence",
                                 inputs / "corr" / "correspondence.npz", "--out", out, "-q"],
                                capsys)
    assert_one_line_error(code, stdout, err, rf"o/{re.escape(name)}: exists and is not a result "
                          r"of deftransfer for this target; move it away or choose another "
                          r"output folder with --out")
    assert sorted(os.listdir(out)) == [name]
    assert (out / name).read_text() == "the user's own file\n"


def test_results_for_another_target_are_not_replaced(inputs, earlier, tmp_path, capsys):
    kept = tmp_path / "kept"
    shutil.copytree(earlier, kept)
    before = snapshot(kept)
    other = shutil.copy(inputs / "tgt.obj", tmp_path / "other-target.obj")
    # correspond: the folder's correspondence is for tgt.obj
    code, stdout, err = run_cli(["correspond", inputs / "src.obj", other, inputs / "m.yml",
                                 "--out", kept, "-q"], capsys)
    assert_one_line_error(code, stdout, err, r"kept/correspondence\.npz: exists and is not a "
                          r"result of deftransfer for this target")
    # transfer with another target's correspondence: p1.obj there is a result for tgt.obj
    run_correspond(inputs / "src.obj", other, inputs / "m.yml", out_dir=tmp_path / "c2",
                   html=False)
    code, stdout, err = run_cli(["transfer", "--poses", inputs / "p1.obj", "--correspondence",
                                 tmp_path / "c2" / "correspondence.npz", "--out", kept, "-q"],
                                capsys)
    assert_one_line_error(code, stdout, err, r"kept/p1\.obj: exists and is not a result of "
                          r"deftransfer for this target")
    assert snapshot(kept) == before
    # the same target again: results are replaced
    assert run_cli(["transfer", "--poses", inputs / "p1.obj", "--out", kept, "-q"],
                   capsys)[0] == 0


def test_result_header_names_the_target_and_escapes_names(inputs, tmp_path):
    pose = shutil.copy(inputs / "p1.obj", tmp_path / "x\nv 9 9 9.obj")
    run_transfer([pose], out_dir=tmp_path / "o",
                 correspondence=inputs / "corr" / "correspondence.npz",
                 output=OutputOptions(html=False))
    from deftransfer.io import result_target

    result = tmp_path / "o" / "x\nv 9 9 9.obj"
    head = result.read_text().splitlines()[:4]
    assert head[0].endswith("in the pose of x\\nv 9 9 9.obj"), head  # still one comment
    assert result_target(result) == str(inputs / "tgt.obj")
    assert len(read_obj(result).V) == 162  # no vertex smuggled in through the name


def test_one_file_results_are_replaced_by_a_rerun_but_not_a_users_file(inputs, tmp_path):
    """glb, PC2, MDD and npz results are recognised by their own readers as poses of
    the target (a PC2 header says nothing about its maker)."""
    out = tmp_path / "o"
    corr = inputs / "corr" / "correspondence.npz"
    formats = "obj,glb,pc2,mdd,npz"
    run_transfer([inputs / "p1.obj", inputs / "p2.obj"], out_dir=out, correspondence=corr,
                 output=OutputOptions(formats=formats, html=False))
    names = sorted(p.name for p in out.iterdir())
    assert {"tgt.glb", "tgt.pc2", "tgt.mdd", "tgt.npz"} <= set(names)
    run_transfer([inputs / "p2.obj", inputs / "p1.obj"], out_dir=out, correspondence=corr,
                 output=OutputOptions(formats=formats, html=False))  # a rerun replaces them
    assert sorted(p.name for p in out.iterdir()) == names
    (out / "tgt.pc2").write_bytes(b"someone else's point cache")
    with pytest.raises(OutputError, match=r"o/tgt\.pc2: exists and is not a result of "
                       r"deftransfer for this target"):
        run_transfer([inputs / "p1.obj"], out_dir=out, correspondence=corr,
                     output=OutputOptions(formats="pc2", html=False))
    assert (out / "tgt.pc2").read_bytes() == b"someone else's point cache"
