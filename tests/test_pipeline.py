"""The commands as library calls: what they check before writing, and that a refusal
writes nothing."""

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import icosphere, put, write_obj_text

from deftransfer import diagnostics
from deftransfer.commands import Within, run_config, run_correspond, run_transfer
from deftransfer.errors import (
    ConfigError,
    CorrespondenceError,
    MarkerError,
    MeshError,
    OutputError,
    PoseError,
)
from deftransfer.io import read_obj
from deftransfer.settings import Given, OutputOptions


def test_the_checks_time_counts_the_marker_checks_before_the_correspondence(
        tmp_path, monkeypatch):
    V, F = icosphere(2)
    source = write_obj_text(tmp_path / "s.obj", V, F)
    target = write_obj_text(tmp_path / "t.obj", V * [1.2, 0.9, 0.8], F)
    real = diagnostics.marker_findings

    def slow(**kwargs):
        time.sleep(0.3)
        return real(**kwargs)

    monkeypatch.setattr(diagnostics, "marker_findings", slow)
    report, _ = run_correspond(source, target, np.stack([np.arange(12)] * 2, axis=1),
                               out_dir=tmp_path / "out", html=False)
    assert report.timings["checks"] >= 0.3
    assert set(report.timings) >= {"load", "checks", "correspondence", "deformation", "matching"}
    assert [p.name for p in report.files] == ["correspondence.npz"]


@pytest.mark.parametrize(("name", "content", "match"), [
    pytest.param("m.yml", "markers: ['0:0', '1:1', '900:2']\n",
                 r"m\.yml: markers\[2\]: source vertex 900 is out of range \(the source mesh has "
                 r"162 vertices; indices are 0-based\)", id="source"),
    pytest.param("m.yml", "markers: ['0:0', '1:162']\n",
                 r"m\.yml: markers\[1\]: target vertex 162 is out of range \(the target mesh has "
                 r"162 vertices; indices are 0-based\)", id="target"),
    pytest.param("m.txt", "0 0\n1 1\n2 5000\n",
                 r"m\.txt: markers\[2\]: target vertex 5000 is out of range", id="txt"),
    pytest.param("m.cons", "2\n0, 0\n999, 1\n",
                 r"m\.cons: markers\[1\]: source vertex 999 is out of range", id="cons"),
])
def test_an_out_of_range_marker_names_its_file_and_entry_and_writes_nothing(
        inputs, tmp_path, name, content, match):
    with pytest.raises(MarkerError, match=match):
        run_correspond(inputs / "src.obj", inputs / "tgt.obj", put(tmp_path / name, content),
                       out_dir=tmp_path / "o", html=False)
    assert not (tmp_path / "o").exists()


def job_with(inputs, folder, config: str):
    for name in ("src.obj", "tgt.obj", "p1.obj", "m.yml"):
        shutil.copy(inputs / name, folder / name)
    write_obj_text(folder / "src2.obj", *icosphere(1))
    return put(folder / "job.yml", config)


JOB = ("source: {reference: src.obj, poses: [p1.obj]}\ntarget: {reference: tgt.obj}\n"
       "markers: m.yml\n")


@pytest.mark.parametrize(("config", "error", "match"), [
    pytest.param(JOB.replace("src.obj,", "nope.obj,"), MeshError,
                 r"nope\.obj: no such mesh file", id="no-mesh"),
    pytest.param(JOB.replace("[p1.obj]", "[p1.obj, gone.obj]"), MeshError,
                 r"gone\.obj: no such mesh file", id="no-pose"),  # every pose read first
    pytest.param(JOB.replace("[p1.obj]", "[p1.obj, src2.obj]"), PoseError,
                 r"src2\.obj: has 42 vertices, the source reference \(src\.obj\) has 162",
                 id="bad-pose"),
    pytest.param(JOB.replace("markers: m.yml", "markers: ['0:0', '1:999']"), MarkerError,
                 r"job\.yml: markers\[1\]: target vertex 999 is out of range \(the target mesh "
                 r"has 162 vertices; indices are 0-based\)", id="marker-out-of-range"),
    pytest.param(JOB + "settings: {w_smoth: 2}\n", ConfigError,
                 r"job\.yml: settings: unknown setting 'w_smoth'", id="unknown-setting"),
])
def test_a_config_whose_files_do_not_fit_is_refused_before_anything_is_written(
        inputs, tmp_path, config, error, match):
    with pytest.raises(error, match=match):
        run_config(job_with(inputs, tmp_path, config), out_dir=tmp_path / "o",
                   given=Given(output={"html": False}))
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def side(inputs, tmp_path_factory):
    """A correspondence made for a copy of the target (the tests edit that copy)."""
    folder = tmp_path_factory.mktemp("side")
    shutil.copy(inputs / "tgt.obj", folder / "tgt.obj")
    run_correspond(inputs / "src.obj", folder / "tgt.obj", inputs / "m.yml", out_dir=folder,
                   html=False)
    return folder


@pytest.mark.parametrize("edit", ["moved-vertex", "appended-comment", "deleted"])
def test_a_correspondence_for_a_target_edited_since_is_refused(inputs, side, tmp_path, edit):
    tgt = side / "tgt.obj"
    original = tgt.read_bytes()
    try:
        if edit == "moved-vertex":
            mesh = read_obj(tgt)
            write_obj_text(tgt, mesh.V * 1.01, mesh.F)
            match = (r"tgt\.obj: the target changed since correspondence\.npz was made; run "
                     r"deftransfer correspond again")
        elif edit == "appended-comment":
            with open(tgt, "a") as fh:
                fh.write("# edited\n")
            match = r"tgt\.obj: the target changed since correspondence\.npz was made"
        else:
            os.remove(tgt)
            match = (r"correspondence\.npz: cannot read its target mesh \(.*tgt\.obj: no such "
                     r"mesh file; check the path\); put the target back or run deftransfer "
                     r"correspond again")
        with pytest.raises(CorrespondenceError, match=match):
            run_transfer([inputs / "p1.obj"], out_dir=tmp_path / "o",
                         correspondence=side / "correspondence.npz",
                         output=OutputOptions(html=False))
    finally:
        tgt.write_bytes(original)
    assert not (tmp_path / "o").exists()


def test_an_output_folder_that_is_a_file_or_under_one_is_refused(inputs, tmp_path):
    blocker = tmp_path / "results"
    blocker.write_text("x")
    with pytest.raises(OutputError, match=r"results: is a file, not a folder"):
        run_correspond(inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml",
                       out_dir=blocker, html=False)
    with pytest.raises(OutputError, match=r"results/o: cannot be created"):
        run_transfer([inputs / "p1.obj"], out_dir=blocker / "o",
                     correspondence=inputs / "corr" / "correspondence.npz",
                     output=OutputOptions(html=False))
    assert blocker.read_text() == "x" and os.listdir(tmp_path) == ["results"]


@pytest.fixture(scope="module")
def clip(inputs, tmp_path_factory):
    """A 13-frame pc2 clip of the shared sphere source."""
    from helpers import bend

    from deftransfer.io import PoseSet, pc2_bytes

    d = tmp_path_factory.mktemp("clip")
    source = read_obj(inputs / "src.obj")
    V = np.stack([bend(source.V, a) for a in np.linspace(-0.8, 0.8, 13)])
    (d / "walk.pc2").write_bytes(pc2_bytes(PoseSet(mesh=source, V_poses=V,
                                                   names=tuple(map(str, range(13))))))
    return d / "walk.pc2"


def test_results_stream_byte_identical_whatever_the_batch(inputs, clip, tmp_path):
    """Read, transferred and written 1, 3 or the default number of poses at a time: the
    same files in every format, and the same results as kept in memory."""
    formats = "obj,glb,pc2,mdd,npz"
    got = {}
    for batch in (1, 3, 16):
        out = tmp_path / f"b{batch}"
        report, results = run_transfer([clip], out_dir=out,
                                       correspondence=inputs / "corr" / "correspondence.npz",
                                       output=OutputOptions(html=False, formats=formats),
                                       within=Within(batch=batch))
        got[batch] = {p.name: p.read_bytes() for p in report.files}
        assert results.shape == (13, 162, 3)
        np.testing.assert_array_equal(np.load(out / "tgt.npz")["poses"], results)
    assert len(got[1]) == 13 + 4 and got[1] == got[3] == got[16]
    assert not list(tmp_path.glob("b1/.deftransfer*"))  # nothing left of the staging
    _, none = run_transfer([clip], out_dir=tmp_path / "n",
                           correspondence=inputs / "corr" / "correspondence.npz",
                           output=OutputOptions(html=False, formats="pc2"),
                           within=Within(keep_results=False))
    assert none is None and (tmp_path / "n" / "tgt.pc2").read_bytes() == got[1]["tgt.pc2"]


def test_a_long_clip_s_pages_show_an_even_sample_and_say_so(inputs, clip, tmp_path,
                                                           monkeypatch):
    from deftransfer.commands import streaming

    monkeypatch.setattr(streaming, "PAGE_FRAMES", 4)
    report, _ = run_transfer([clip], out_dir=tmp_path / "o",
                             correspondence=inputs / "corr" / "correspondence.npz",
                             output=OutputOptions(fps=24), within=Within(batch=5))
    assert streaming.page_sample(13).tolist() == [0, 4, 8, 12]
    names = {p.name for p in report.files}
    assert not any(n.startswith("walk-") and n.endswith(".html") for n in names)
    page = (tmp_path / "o" / "animation.html").read_text()
    assert "Animation (showing 4 of 13 frames, evenly spaced)" in page
    assert all(f"walk-{k:04d}" in page for k in (1, 5, 9, 13)) and "walk-0002" not in page
    index = (tmp_path / "o" / "index.html").read_text()
    assert "no page per pose for more than 4 poses (the animation shows 4 of them" in index
    assert "Animation of 4 of the 13 poses" in index
    short, _ = run_transfer([inputs / "p1.obj", inputs / "p2.obj"], out_dir=tmp_path / "s",
                            correspondence=inputs / "corr" / "correspondence.npz")
    assert {"p1.html", "p2.html", "animation.html"} <= {p.name for p in short.files}
    assert "Animation of all poses" in (tmp_path / "s" / "index.html").read_text()


def test_a_failed_stream_leaves_nothing(inputs, clip, tmp_path, monkeypatch):
    from deftransfer.transfer import Transfer

    real, calls = Transfer.transfer_many, []

    def failing(self, V):
        calls.append(len(V))
        if len(calls) == 3:
            raise PoseError("stopped")
        return real(self, V)

    monkeypatch.setattr(Transfer, "transfer_many", failing)
    with pytest.raises(PoseError, match="stopped"):
        run_transfer([clip], out_dir=tmp_path / "o",
                     correspondence=inputs / "corr" / "correspondence.npz",
                     output=OutputOptions(formats="obj,glb,npz"), within=Within(batch=2))
    assert calls == [2, 2, 2] and not (tmp_path / "o").exists()

def test_transfer_arrays_gives_the_files_transfer_and_its_checks(inputs, tmp_path):
    from deftransfer.commands import transfer_arrays
    from deftransfer.io import load_correspondence, mesh_from_arrays

    poses = [inputs / "p1.obj", inputs / "p2.obj"]
    _, from_files = run_transfer(poses, out_dir=tmp_path / "o",
                                 correspondence=inputs / "corr" / "correspondence.npz",
                                 output=OutputOptions(html=False, shapes=True))
    stored = load_correspondence(inputs / "corr" / "correspondence.npz")
    V = np.stack([read_obj(p).V for p in poses])
    report, results = transfer_arrays(stored, V, shapes=True)
    np.testing.assert_array_equal(results, from_files)
    assert report.counts["poses"] == 2 and report.files == []
    with pytest.raises(PoseError, match="the source reference has 162"):
        transfer_arrays(stored, V[:, :100])
    # A correspondence of meshes given as arrays (no files) is the same as of the OBJs.
    source, target = read_obj(inputs / "src.obj"), read_obj(inputs / "tgt.obj")
    _, arrays = run_correspond(mesh_from_arrays(source.V, source.F),
                               mesh_from_arrays(target.V, target.F),
                               np.stack([np.arange(12)] * 2, axis=1)[[0, 1, 2, 3, 7]],
                               out_dir=tmp_path / "a", html=False)
    np.testing.assert_array_equal(arrays.pairs, stored.pairs)


def test_a_glb_source_without_poses_gives_its_morph_targets_as_shapes(inputs, tmp_path):
    """A config whose source reference is a glb (its node rotated, scaled and moved, no
    _OBJ_VERTEX: as an exporter writes it) and lists no poses transfers the glb's morph
    targets as shapes: the results of the OBJ run with those poses and output.shapes."""
    import json
    import struct

    from deftransfer.io import PoseSet, glb_bytes, mesh_from_arrays

    source = read_obj(inputs / "src.obj")
    poses = np.stack([read_obj(inputs / f"p{i}.obj").V for i in (1, 2)])
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    node = {"mesh": 0, "rotation": [s, 0, 0, c], "scale": [2, 2, 2], "translation": [1, 2, 3]}
    M = np.array([[2, 0, 0, 1], [0, 0, -2, 2], [0, 2, 0, 3], [0, 0, 0, 1.0]])
    inv = np.linalg.inv(M)
    local = mesh_from_arrays(source.V @ inv[:3, :3].T + inv[:3, 3], source.F)
    data = glb_bytes(PoseSet(mesh=local, V_poses=poses @ inv[:3, :3].T + inv[:3, 3],
                             names=("p1", "p2"), fps=None))
    size = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20 : 20 + size])
    doc["nodes"] = [node]
    del doc["meshes"][0]["primitives"][0]["attributes"]["_OBJ_VERTEX"]
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    rest = data[20 + size :]
    (tmp_path / "src.glb").write_bytes(b"glTF" + struct.pack(
        "<III", 2, 20 + len(text) + len(rest), len(text)) + data[16:20] + text + rest)
    common = f"target: {{reference: {inputs / 'tgt.obj'}}}\nmarkers: {inputs / 'm.yml'}\n"
    (tmp_path / "obj.yml").write_text(
        f"source: {{reference: {inputs / 'src.obj'}, poses: [{inputs / 'p1.obj'}, "
        f"{inputs / 'p2.obj'}]}}\n{common}output: {{shapes: true, formats: [npz]}}\n")
    (tmp_path / "glb.yml").write_text(
        f"source: {{reference: {tmp_path / 'src.glb'}}}\n{common}output: {{formats: [npz]}}\n")
    run_config(tmp_path / "obj.yml", out_dir=tmp_path / "obj", given=Given(output={"html": False}))
    _, rep, _ = run_config(tmp_path / "glb.yml", out_dir=tmp_path / "glb",
                           given=Given(output={"html": False}))
    assert "are the poses, as shapes" in rep.notes[0]
    with np.load(tmp_path / "obj" / "tgt.npz") as a, np.load(tmp_path / "glb" / "tgt.npz") as b:
        assert b["names"].tolist() == a["names"].tolist() == ["p1", "p2"]
        assert np.isnan(b["fps"]) == np.isnan(a["fps"])  # shapes: no frame rate
        diag = np.linalg.norm(np.ptp(a["poses"][0], axis=0))
        np.testing.assert_allclose(b["poses"], a["poses"], rtol=0, atol=1e-6 * diag)


def test_transfer_without_poses_needs_a_glb_source(inputs, tmp_path):
    shutil.copytree(inputs / "corr", tmp_path / "corr")
    with pytest.raises(ConfigError, match=r"no poses given; give the source poses to "
                       r"transfer \(without poses, only a glb, USD or FBX source "
                       r"reference's shape keys can be the poses\)"):
        run_transfer([], out_dir=tmp_path / "corr", output=OutputOptions(html=False))


def test_a_transfer_s_memory_does_not_grow_with_its_poses(inputs, tmp_path):
    """Ten times the poses, streamed (keep_results off): the peak grows by far less than
    the results would take (a poses' worth of allocations, traced by tracemalloc)."""
    import tracemalloc

    from helpers import bend

    from deftransfer.io import PoseSet, pc2_bytes

    source = read_obj(inputs / "src.obj")
    peaks = {}
    for P in (60, 600):
        V = np.stack([bend(source.V, a) for a in np.linspace(-0.8, 0.8, P)])
        clip = tmp_path / f"c{P}.pc2"
        names = tuple(map(str, range(P)))
        clip.write_bytes(pc2_bytes(PoseSet(mesh=source, V_poses=V, names=names)))
        del V
        tracemalloc.start()
        try:
            run_transfer([clip], out_dir=tmp_path / f"o{P}",
                         correspondence=inputs / "corr" / "correspondence.npz",
                         output=OutputOptions(html=False, formats="pc2,npz"),
                         within=Within(keep_results=False))
            peaks[P] = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
    results = 600 * 162 * 3 * 8  # what holding every result of the long run would take
    assert peaks[600] - peaks[60] < results / 4, peaks


def test_a_named_transfer_writes_one_clip_among_others(inputs, tmp_path):
    """``name``: <name>.<suffix> and <name>/<pose>.obj in out_dir, the same bytes as a
    transfer alone into its own folder."""
    poses = [inputs / "p1.obj", inputs / "p2.obj"]
    corr = inputs / "corr" / "correspondence.npz"
    for out, name in ((tmp_path / "alone", None), (tmp_path / "cast", "walk")):
        run_transfer(poses, out_dir=out, correspondence=corr,
                     output=OutputOptions(html=False, formats="npz,obj"), within=Within(clip=name))
    assert sorted(p.name for p in (tmp_path / "cast").iterdir()) == ["walk", "walk.npz"]
    assert (tmp_path / "cast" / "walk.npz").read_bytes() == \
        (tmp_path / "alone" / "tgt.npz").read_bytes()
    for pose in ("p1.obj", "p2.obj"):
        assert (tmp_path / "cast" / "walk" / pose).read_bytes() == \
            (tmp_path / "alone" / pose).read_bytes()
    with pytest.raises(ValueError, match=r"pass OutputOptions\(html=False\) with a clip"):
        run_transfer(poses, out_dir=tmp_path / "x", correspondence=corr,
                     within=Within(clip="walk"))



def travelling_target(d: Path) -> Path:
    """A target naming two material libraries: one beside it whose texture is inside its
    folder and whose bump map leads out of it, and one in another folder (``../``) whose
    texture is named by an absolute path."""
    V, F = icosphere(2)
    (d / "tgt" / "tex").mkdir(parents=True)
    (d / "common").mkdir()
    (d / "tgt" / "tex" / "skin.png").write_bytes(b"\x89PNG skin")
    (d / "bump.png").write_bytes(b"\x89PNG bump")
    (d / "common" / "cloth.png").write_bytes(b"\x89PNG cloth")
    (d / "tgt" / "tgt.mtl").write_text("newmtl skin\nKd 0.8 0.5 0.3\nmap_Kd -s 1 1 1 "
                                       "tex/skin.png\nmap_Bump -bm 0.5 ../bump.png\n")
    (d / "common" / "extra.mtl").write_text(f"newmtl cloth\nmap_Kd {d / 'common' / 'cloth.png'}\n")
    return write_obj_text(d / "tgt" / "tgt.obj", V * [1.0, 1.6, 0.7], F,
                          extra="mtllib tgt.mtl ../common/extra.mtl\nusemtl skin\n")


def test_the_results_folder_travels_with_the_targets_materials(inputs, tmp_path):
    """OBJ results in another folder get copies of the target's material libraries and
    their textures: the folder opens from anywhere; a second run replaces the copies."""
    from deftransfer.io.mtl import texture_names

    target = travelling_target(tmp_path)
    out = tmp_path / "out"
    run_correspond(inputs / "src.obj", target, inputs / "m.yml", out_dir=out, html=False)
    for _ in range(2):
        run_transfer([inputs / "p1.obj"], out_dir=out, output=OutputOptions(html=False))
    (tmp_path / "elsewhere").mkdir()
    moved = shutil.move(str(out), str(tmp_path / "elsewhere" / "out"))
    shutil.rmtree(tmp_path / "tgt")
    shutil.rmtree(tmp_path / "common")
    (tmp_path / "bump.png").unlink()
    result = Path(moved) / "p1.obj"
    (line,) = [ln for ln in result.read_text().splitlines() if ln.startswith("mtllib")]
    assert line == "mtllib tgt.mtl extra.mtl"
    found = []
    for name in line.split()[1:]:
        library = result.parent / name
        assert library.read_bytes().startswith(b"# deftransfer: copied from ")
        found += [(library.parent / t).read_bytes() for _, t in
                  texture_names(library.read_bytes())]
    assert found == [b"\x89PNG skin", b"\x89PNG bump", b"\x89PNG cloth"]
    assert (Path(moved) / "tex" / "skin.png").is_file()  # kept where the .mtl names it


def test_a_users_file_where_a_material_copy_goes_is_kept(inputs, tmp_path, capsys):
    target = travelling_target(tmp_path)
    out = tmp_path / "out"
    run_correspond(inputs / "src.obj", target, inputs / "m.yml", out_dir=out, html=False)
    (out / "tgt.mtl").write_text("newmtl mine\n")
    with pytest.raises(OutputError, match="tgt.mtl"):
        run_transfer([inputs / "p1.obj"], out_dir=out, output=OutputOptions(html=False))
    assert (out / "tgt.mtl").read_text() == "newmtl mine\n" and not (out / "p1.obj").exists()
    # Linked instead of copied, the run needs no file there.
    run_transfer([inputs / "p1.obj"], out_dir=out,
                 output=OutputOptions(html=False, link_materials=True))
    assert "mtllib ../tgt/tgt.mtl ../common/extra.mtl" in (out / "p1.obj").read_text()
    assert not (out / "extra.mtl").exists()
