"""deftransfer transfer: what it checks before writing, that a refusal writes nothing, the
streaming of its poses (commands.streaming, commands.pages), and its result formats,
frame rate and shapes, end to end (the CLI's --format, --fps, --shapes and a config's
output section)."""

import json
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from helpers import (
    MARKERS,
    bend,
    icosphere,
    imported_by_cli,
    run_cli,
    transfer_files,
    write_obj_text,
)

from deftransfer.cli import main
from deftransfer.commands import Within, run_config, run_correspond, run_transfer
from deftransfer.errors import (
    ConfigError,
    CorrespondenceError,
    OutputError,
    PoseError,
)
from deftransfer.geometry import bbox_diagonal
from deftransfer.io import (
    PoseSet,
    glb_bytes,
    glb_poses,
    load_correspondence,
    mdd_bytes,
    mdd_poses,
    npz_pose_bytes,
    npz_poses,
    pc2_bytes,
    pc2_poses,
    read_obj,
)
from deftransfer.settings import Given, OutputOptions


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


# --------------------------------------------------------------------------------------
# --format, --fps, --shapes and pose files holding several poses, end to end (the CLI)


def glb_times(path) -> list[float]:
    """The times of a glb's pose animation (its sampler input's bounds: first, last)."""
    data = path.read_bytes()
    doc = json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])
    accessor = doc["accessors"][doc["animations"][0]["samplers"][0]["input"]]
    return [accessor["min"][0], accessor["max"][0]]


def mdd_times(path) -> np.ndarray:
    frames = struct.unpack_from(">i", path.read_bytes())[0]
    return np.frombuffer(path.read_bytes(), ">f4", frames, 8)


READERS = {"glb": glb_poses, "pc2": pc2_poses, "mdd": mdd_poses, "npz": npz_poses}
WRITERS = {"glb": glb_bytes, "pc2": pc2_bytes, "mdd": mdd_bytes, "npz": npz_pose_bytes}


@pytest.fixture
def corresponded(job, tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = run_cli(["correspond", str(job / "src.obj"), str(job / "tgt.obj"),
                        str(job / "markers.yml"), "--out", str(out), "--no-html", "-q"], capsys)
    assert code == 0, err
    return out


def test_every_format_reads_back_as_the_obj_results(job, corresponded, capsys):
    out = corresponded
    code, stdout, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"),
                             str(job / "poses" / "p2.obj"), "--out", str(out), "--no-html", "-q",
                             "--format", "glb,pc2", "--format", "mdd", "--format", "npz,obj",
                             "--fps", "12"], capsys)
    assert code == 0, err
    target = read_obj(job / "tgt.obj")
    obj = np.stack([read_obj(out / f"{p}.obj").V for p in ("p1", "p2")])
    for fmt, read in READERS.items():
        names, V = read(out / f"tgt.{fmt}", target)
        expected = ["p1", "p2"] if fmt in ("glb", "npz") else ["tgt-0001", "tgt-0002"]
        assert names == expected, fmt
        # float32 formats: within float32 rounding of the coordinates (|x| < 2)
        np.testing.assert_allclose(V, obj, rtol=0, atol=2e-6 if fmt != "npz" else 1e-8)
    # --fps: the glb's animation and the MDD's frame times (PC2 has frames, no times).
    np.testing.assert_allclose(glb_times(out / "tgt.glb"), [0, 1 / 12], rtol=1e-6)
    np.testing.assert_allclose(mdd_times(out / "tgt.mdd"), [0, 1 / 12], rtol=1e-6)


def test_default_is_obj_only(job, corresponded, capsys):
    code, _, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"), "--out",
                        str(corresponded), "--no-html", "-q"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in corresponded.iterdir()) == ["correspondence.npz", "p1.obj"]


@pytest.mark.parametrize("fmt", ["glb", "pc2", "mdd", "npz"])
def test_source_poses_from_one_file(job, corresponded, tmp_path, capsys, fmt):
    """A source animation in one glb/pc2/mdd/npz transfers as its OBJ frames do."""
    source = read_obj(job / "src.obj")
    frames = np.stack([read_obj(job / "poses" / f"p{i}.obj").V for i in (1, 2)])
    cache = tmp_path / f"walk.{fmt}"
    cache.write_bytes(WRITERS[fmt](PoseSet(mesh=source, V_poses=frames, names=("p1", "p2"))))
    code, _, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"),
                        str(job / "poses" / "p2.obj"), "--out", str(corresponded), "--no-html",
                        "-q", "--format", "npz"], capsys)
    assert code == 0, err
    _, expected = npz_poses(corresponded / "tgt.npz", read_obj(job / "tgt.obj"))
    out = tmp_path / "from-cache"
    code, stdout, err = run_cli(["transfer", "--poses", str(cache), "--correspondence",
                             str(corresponded / "correspondence.npz"), "--out", str(out),
                             "--no-html", "-q", "--format", "npz"], capsys)
    assert code == 0, err
    assert "2 poses" in stdout
    names, V = npz_poses(out / "tgt.npz", read_obj(job / "tgt.obj"))
    assert names == (["p1", "p2"] if fmt in ("glb", "npz") else ["walk-0001", "walk-0002"])
    np.testing.assert_allclose(V, expected, rtol=0, atol=1e-5)


def test_unknown_format_names_the_flag(job, corresponded, capsys):
    code, stdout, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"), "--out",
                             str(corresponded), "-q", "--format", "obj,fbx"], capsys)
    assert code == 2 and stdout == ""
    assert err.strip() == ("deftransfer: error: deftransfer reads, but does not write, the "
                           "format 'fbx'; choose from obj, glb, mdd, npz, pc2, usd, usda, usdc, "
                           "usdz (--format)")
    assert not (corresponded / "p1.obj").exists()


def test_pose_names_must_be_unique_across_files(job, corresponded, tmp_path, capsys):
    source = read_obj(job / "src.obj")
    cache = tmp_path / "both.npz"
    cache.write_bytes(npz_pose_bytes(PoseSet(mesh=source, V_poses=source.V[None],
                                             names=("p1",))))
    code, _, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"), str(cache),
                        "--out", str(corresponded), "-q"], capsys)
    assert code == 2
    assert "both.npz: pose 'p1' has the same name as one of" in err


def test_config_output_section(job, tmp_path, capsys):
    (job / "job.yml").write_text((job / "job.yml").read_text()
                                 + "output:\n  formats: [glb, obj]\n  fps: 10\n")
    out = tmp_path / "o"
    code, _, err = run_cli(["run", str(job / "job.yml"), "--out", str(out), "--no-html", "-q"],
                       capsys)
    assert code == 0, err
    assert {"tgt.glb", "p1.obj", "p2.obj"} <= {p.name for p in out.iterdir()}
    np.testing.assert_allclose(glb_times(out / "tgt.glb"), [0, 1 / 10], rtol=1e-6)  # fps: 10
    code, _, err = run_cli(["run", str(job / "job.yml"), "--out", str(tmp_path / "o2"),
                        "--no-html", "-q", "--format", "pc2"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "o2").iterdir()) == ["correspondence.npz",
                                                                    "tgt.pc2"]


def _one_sided_shape(job, tmp_path):
    """A blendshape that moves the top of the source sphere only (y > 0.3)."""
    source = read_obj(job / "src.obj")
    V = source.V.copy()
    V[V[:, 1] > 0.3] += [0.0, 0.15, 0.05]
    write_obj_text(tmp_path / "raise.obj", V, source.F)
    return tmp_path / "raise.obj"


@pytest.mark.parametrize("flags, still", [([], True), (["--no-still"], False)])
def test_shapes_turn_still_on_and_write_no_animation(job, corresponded, tmp_path, capsys,
                                                     flags, still):
    shape = _one_sided_shape(job, tmp_path)
    code, stdout, err = run_cli(["transfer", "--poses", str(shape), "--out", str(corresponded),
                             "-q", "--shapes", *flags], capsys)
    assert code == 0, err
    target = read_obj(job / "tgt.obj")
    # OBJ results are exact to their printed precision (9 significant digits).
    at_rest = (np.abs(read_obj(corresponded / "raise.obj").V - target.V) < 1e-8).all(axis=1)
    # With still, the bottom of the target stays at rest; without, nothing but the
    # pinned vertex does.
    assert (at_rest.mean() > 0.3) if still else (at_rest.mean() < 0.05), at_rest.mean()
    assert not (corresponded / "animation.html").exists()
    assert (corresponded / "raise.html").exists()
    assert "animation.html" not in (corresponded / "index.html").read_text()


def test_config_shapes_turn_still_on_unless_the_config_says_false(job, tmp_path, capsys):
    shape = _one_sided_shape(job, tmp_path)
    base = (f"source:\n  reference: src.obj\n  poses: [{shape}]\n"
            "target:\n  reference: tgt.obj\nmarkers: markers.yml\noutput:\n  shapes: true\n")
    target = read_obj(job / "tgt.obj")
    for extra, still in (("", True), ("constraints:\n  still: false\n", False)):
        (job / "shapes.yml").write_text(base + extra)
        out = tmp_path / f"out-{still}"
        code, stdout, err = run_cli(["run", str(job / "shapes.yml"), "--out", str(out), "-q",
                                 "--no-html", "--format", "glb"], capsys)
        assert code == 0, err
        assert "1 file in" in stdout  # the glb alone (the correspondence is counted apart)
        _, V = glb_poses(out / "tgt.glb", target)
        at_rest = (np.abs(V[0] - target.V) < 1e-6).all(axis=1)  # float32 in a glb
        assert (at_rest.mean() > 0.3) if still else (at_rest.mean() < 0.05), at_rest.mean()


def test_no_still_contradicts_still(job, corresponded, capsys):
    code, stdout, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"), "--out",
                             str(corresponded), "-q", "--still", "--no-still"], capsys)
    assert code == 2 and stdout == ""
    assert "--no-still and --still (or --still-tolerance) contradict" in err


def test_transfer_without_pages_imports_no_plotly(inputs, tmp_path):
    out = shutil.copytree(inputs / "corr", tmp_path / "out")
    modules = imported_by_cli(["transfer", "--poses", inputs / "p1.obj", "--out", out,
                               "--no-html", "-q"], tmp_path / "modules.txt")
    assert (out / "p1.obj").is_file()
    assert "deftransfer.transfer" in modules
    assert not {"plotly", "deftransfer.web.pages", "deftransfer.web.figures"} & modules


def units_job(folder: Path, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """A sphere -> (finer, offset) ellipsoid job with every input scaled by ``scale``."""
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(3)
    Vt = Vt * [1.0, 1.6, 0.7] + [3.0, -2.0, 1.0]
    poses = [bend(Vs, 0.5), bend(Vs, -0.9) + [0.5, 0.0, 0.0]]
    results, messages = transfer_files(
        folder, source=(Vs * scale, Fs), target=(Vt * scale, Ft),
        markers=[(i, i) for i in MARKERS], poses=[P * scale for P in poses],
    )
    assert not messages
    return results, load_correspondence(folder / "out" / "correspondence.npz").pairs


@pytest.mark.parametrize("scale", [1000.0, 0.001])
def test_units_do_not_matter(tmp_path, scale):
    """Scaling every input by 1000 or 1/1000 scales the result and changes nothing else."""
    base, base_pairs = units_job(tmp_path / "one", 1.0)
    scaled, pairs = units_job(tmp_path / "scaled", scale)
    np.testing.assert_array_equal(pairs, base_pairs)
    diag = bbox_diagonal(base[0])
    assert float(np.abs(scaled / scale - base).max()) < 1e-6 * diag
    # And through the written files (9 significant digits).
    for i in range(2):
        written = read_obj(tmp_path / "scaled" / "out" / f"pose{i}.obj").V
        assert float(np.abs(written / scale - base[i]).max()) < 1e-6 * diag


def test_pair_weight_is_recorded_and_transfer_uses_it_unless_overridden(job, tmp_path, capsys):
    from deftransfer import Transfer
    from deftransfer.io import load_correspondence

    out = tmp_path / "out"
    (job / "s.yml").write_text("settings:\n  pair_weight: area\n")
    pose = job / "poses" / "p1.obj"
    for how in (["--settings", str(job / "s.yml")], ["--pair-weight", "area"]):
        code, _, err = run_cli(["correspond", str(job / "src.obj"), str(job / "tgt.obj"),
                            str(job / "markers.yml"), "--out", str(out), "--no-html", "-q",
                            *how], capsys)
        assert code == 0, err
        stored = load_correspondence(out / "correspondence.npz")
        assert stored.settings.pair_weight == "area"
    expected = {}
    for weight in ("count", "area"):
        expected[weight] = Transfer(
            V_source=stored.V_source, F_source=stored.F_source, V_target=stored.V_target,
            F_target=stored.F_target, pairs=stored.pairs, markers=stored.markers,
            similarity=stored.similarity, pair_weight=weight,
        ).transfer(read_obj(pose).V)
    assert np.abs(expected["area"] - expected["count"]).max() > 1e-4
    for flag, weight in (([], "area"), (["--pair-weight", "count"], "count")):
        code, stdout, err = run_cli(["transfer", "--poses", str(pose), "--out", str(out),
                                 "--no-html", "-q", *flag], capsys)
        assert code == 0, err
        assert ("pairs weighted by area" in stdout) == (weight == "area")
        np.testing.assert_allclose(read_obj(out / "p1.obj").V, expected[weight], atol=1e-6)
    code, _, err = run_cli(["run", str(job / "job.yml"), "--out", str(tmp_path / "run"),
                        "--no-html", "-q", "--pair-weight", "area"], capsys)
    assert code == 0, err
    assert load_correspondence(tmp_path / "run" / "correspondence.npz").settings.pair_weight \
        == "area"
    np.testing.assert_allclose(read_obj(tmp_path / "run" / "p1.obj").V, expected["area"],
                               atol=1e-6)


def test_transfer_with_vertex_constraints(job, tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = run_cli(["correspond", str(job / "src.obj"), str(job / "tgt.obj"),
                        str(job / "markers.yml"), "--out", str(out), "--no-html", "-q"], capsys)
    assert code == 0, err
    source = read_obj(job / "src.obj")
    pose = source.V.copy()
    pose[source.V[:, 1] > 0.3] += [0.0, 0.15, 0.05]  # the top moves, the bottom stays
    write_obj_text(job / "top.obj", pose, source.F)
    code, stdout, err = run_cli(["transfer", "--poses", str(job / "top.obj"), "--out", str(out),
                             "--no-html", "-q", "--follow", "4:9", "--fixed", "11,12",
                             "--still"], capsys)
    assert code == 0, err
    target = read_obj(job / "tgt.obj").V
    result = read_obj(out / "top.obj").V
    # fixed: at rest; follow: target vertex 9 moves as source vertex 4, scaled and turned;
    # still: the bottom stays at rest (OBJ results to their printed precision).
    np.testing.assert_allclose(result[[11, 12]], target[[11, 12]], atol=1e-7)
    similarity = load_correspondence(out / "correspondence.npz").similarity
    np.testing.assert_allclose(result[9] - target[9],
                               similarity.apply_vectors(pose[4] - source.V[4]), atol=1e-7)
    assert "(+1 for poses' still vertices)" in stdout
    at_rest = (np.abs(result - target) < 1e-7).all(axis=1)
    at_rest[[11, 12]] = False  # fixed, wherever they are
    assert at_rest[target[:, 1] < -0.8].all() and not at_rest[target[:, 1] > 1.2].any()
    with pytest.raises(SystemExit) as exc:
        main(["transfer", "--poses", str(job / "poses" / "p1.obj"), "--follow", "4-9"])
    assert exc.value.code == 2 and "expected SOURCE:TARGET" in capsys.readouterr().err
