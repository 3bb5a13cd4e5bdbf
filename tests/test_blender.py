"""A real client: Blender imports the glb and plays the PC2 and MDD point caches.

Needs Blender (Debian: ``apt-get install blender python3-numpy``; .ci/run installs
them) and runs it headless on tests/blender/formats.py (the module's first look, both
fixtures' jobs, in one Blender start). Debian's Blender 3.4 glTF importer uses
``np.bool``, which NumPy 1.24 removed: that script aliases it before the importer loads.
Skipped with the reason without Blender.
"""

from __future__ import annotations

import os
import shutil
import subprocess

import numpy as np
import pytest
from helpers import DATA, ROOT, needs_data

from deftransfer.commands import run_config
from deftransfer.io import PoseSet, glb_bytes, read_obj
from deftransfer.settings import Given

BLENDER = shutil.which("blender")
SCRIPT = ROOT / "tests" / "blender" / "formats.py"

pytestmark = pytest.mark.skipif(
    BLENDER is None, reason="Blender is not installed (apt-get install blender python3-numpy)")


def blender_z_up(X: np.ndarray) -> np.ndarray:
    """glTF's y-up coordinates as Blender's importer turns them (x, -z, y)."""
    return np.stack([X[..., 0], -X[..., 2], X[..., 1]], axis=-1)


@pytest.fixture(scope="module")
def first_look(tmp_path_factory) -> tuple[list[tuple], list[dict]]:
    """The jobs of :func:`seen` and :func:`exported` and what Blender saved of them, done
    in one Blender start."""
    made = [_demo_job(tmp_path_factory.mktemp("demo")),
            _export_job(tmp_path_factory.mktemp("exported"))]
    made += [_ict_job(made[1][1] / "ict")] if all((DATA / p).is_file() for p in ICT_FACE) else []
    return made, in_blender(*(job for job, _ in made))


def _demo_job(out):
    """The demo's results (OBJ, glb, PC2, MDD) and a glb of sparse deltas, in ``out``: the
    job for Blender, and ``out``, the target, the pose names, the results and the sparse
    ones."""
    _, _, _ = run_config(ROOT / "deftransfer" / "demo" / "demo.yaml", out_dir=out,
                         given=Given(output={"html": False, "formats": ["obj", "glb", "pc2", "mdd"],
                                             "fps": 30}))
    target = read_obj(ROOT / "deftransfer" / "demo" / "target.obj")
    names = [f"walk_{i:02d}" for i in range(16)]
    results = np.stack([read_obj(out / f"{n}.obj").V for n in names])
    # The same poses with the target's lower half at rest: the glb stores sparse deltas.
    rest = target.V[:, 1] < np.median(target.V[:, 1])
    sparse = results.copy()
    sparse[:, rest] = target.V[rest]
    (out / "sparse.glb").write_bytes(glb_bytes(PoseSet(mesh=target, V_poses=sparse,
                                                        names=tuple(names), fps=None)))
    np.savez(out / "in.npz", obj=str(ROOT / "deftransfer" / "demo" / "target.obj"), fps=30,
             sparse_glb=str(out / "sparse.glb"),
             poses=len(names),
             glb=str(out / "target.glb"), pc2=str(out / "target.pc2"),
             mdd=str(out / "target.mdd"), exported=str(out / "exported.glb"))
    return (out / "in.npz", out / "seen.npz"), (out, target, names, results, sparse)


@pytest.fixture(scope="module")
def seen(first_look):
    """Blender's view of the demo's glb, pc2 and mdd (and the OBJ results)."""
    (_, (out, target, names, results, sparse)), got = first_look[0][0], dict(first_look[1][0])
    got["exported"], got["sparse"] = out / "exported.glb", sparse
    return got, target, names, results


def test_glb_shape_keys_are_named_after_the_poses(seen):
    from scipy.spatial import cKDTree

    got, target, names, results = seen
    assert got["key_names"].tolist() == ["Basis", *names]
    # Blender keeps the vertices its primitives use; match them by rest position.
    dist, vertex = cKDTree(blender_z_up(target.V)).query(got["key_co"][0])
    assert dist.max() < 1e-6
    np.testing.assert_allclose(got["key_co"][1:], blender_z_up(results)[:, vertex], atol=1e-6)


def test_glb_action_has_one_key_per_frame_and_plays_the_poses(seen):
    from scipy.spatial import cKDTree

    got, target, names, results = seen
    assert got["fcurve_paths"].tolist() == [f'key_blocks["{n}"].value' for n in names]
    # glTF time 0 is Blender's frame 0: pose k (from 0) at frame k, at 30 fps.
    np.testing.assert_array_equal(got["fcurve_frames"],
                                  np.tile(np.arange(16.0), (16, 1)))
    _, vertex = cKDTree(blender_z_up(target.V)).query(got["key_co"][0])
    np.testing.assert_allclose(got["glb_frames"], blender_z_up(results)[:, vertex], atol=1e-6)


@pytest.mark.parametrize("fmt", ["pc2", "mdd"])
def test_mesh_cache_plays_pose_k_at_frame_k(seen, fmt):
    """On the imported target OBJ, Mesh Cache with Frame Start 1: frame k shows pose k."""
    got, _, _, results = seen
    np.testing.assert_allclose(got[fmt], results, rtol=0, atol=1e-6)


def test_shape_keys_exported_by_blender_read_back_as_poses(seen):
    """Blender's own glb (its vertex order, no _OBJ_VERTEX) as a pose file of the target."""
    from deftransfer.io import glb_poses

    got, target, names, results = seen
    read_names, V = glb_poses(got["exported"], target)
    assert read_names == names
    np.testing.assert_allclose(V, results, rtol=0, atol=1e-6)


def test_sparse_morph_targets_import_as_shape_keys(seen):
    import json
    import struct

    from scipy.spatial import cKDTree

    got, target, names, _ = seen
    data = (got["exported"].parent / "sparse.glb").read_bytes()
    doc = json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])
    assert sum("sparse" in a for a in doc["accessors"]) >= len(names)  # the case is tested
    assert got["sparse_key_names"].tolist() == ["Basis", *names]
    _, vertex = cKDTree(blender_z_up(target.V)).query(got["sparse_key_co"][0])
    np.testing.assert_allclose(got["sparse_key_co"][1:], blender_z_up(got["sparse"])[:, vertex],
                               atol=1e-6)


ICT_FACE = ("ict-face/generic_neutral_mesh.obj", "ict-face/browDown_L.obj",
            "ict-face/eyeBlink_R.obj")
ICT_EXPRESSIONS = ["browDown_L", "eyeBlink_R"]


@pytest.fixture(scope="module")
def exported(first_look):
    """A sphere source with three shape keys and an ellipsoid target, as a Blender user
    exports them: OBJs imported into Blender (the Y-up to Z-up turn in each object's
    rotation), shape keys added, each object exported as glb; and the same as OBJs.
    In the same Blender run, when the reference data has it, the ICT face with two
    expressions as shape keys: ``ict/face.glb`` (None without the data)."""
    made, saved = first_look
    d = made[1][1]
    ict = made[2][1] if len(made) > 2 else None
    return d, EXPORTED_NAMES, saved[1]["rotation"], ict and ict / "face.glb"


#: The poses of :func:`_export_job`'s source, its shape keys.
EXPORTED_NAMES = ["bend", "back", "far"]


def _export_job(d):
    """The source, target and poses of :func:`exported` as OBJs in ``d``: the job for
    Blender and ``d``."""
    from helpers import MARKERS, bend, icosphere, write_obj_text

    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(3)
    Vt = Vt * [1.0, 1.6, 0.7] + [0.3, 2.0, -0.5]
    # A UV island per triangle and two materials, the +x half's first: Blender's glb
    # splits every vertex at the seams, has a primitive per material, and numbers the
    # glTF vertices its own way.
    for name, V, F in (("src", Vs, Fs), ("tgt", Vt, Ft)):
        corners = np.arange(3 * len(F)).reshape(-1, 3) + 1
        faces = [f"f {a}/{i} {b}/{j} {c}/{k}\n" for (a, b, c), (i, j, k)
                 in zip(F + 1, corners, strict=True)]
        east = V[F].mean(1)[:, 0] > 0
        (d / f"{name}.obj").write_text(
            "".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in V)
            + "vt 0 0\nvt 1 0\nvt 0 1\n" * len(F)
            + "".join(f"usemtl {'east' if e else 'west'}\n{f}" for e, f
                      in zip(east, faces, strict=True)))
    names = EXPORTED_NAMES
    poses = np.stack([bend(Vs, a) for a in (0.4, -0.6, 1.1)])
    for name, V in zip(names, poses, strict=True):
        write_obj_text(d / f"{name}.obj", V, Fs)
    (d / "m.yml").write_text("markers:\n" + "".join(f'  - "{i}:{i}"\n' for i in MARKERS))
    np.savez(d / "in.npz", source=str(d / "src.obj"), target=str(d / "tgt.obj"), poses=poses,
             names=np.array(names), source_glb=str(d / "src.glb"),
             target_glb=str(d / "tgt.glb"))
    return (d / "in.npz", d / "out.npz"), d


def _ict_job(ict):
    """The ICT face with two expressions as shape keys, to export as ``ict/face.glb``: the
    job for Blender and ``ict``."""
    face = DATA / "ict-face"
    ict.mkdir()
    np.savez(ict / "in.npz", source=str(face / "generic_neutral_mesh.obj"),
             target=str(face / "generic_neutral_mesh.obj"),
             poses=np.stack([read_obj(face / f"{n}.obj").V for n in ICT_EXPRESSIONS]),
             names=np.array(ICT_EXPRESSIONS), source_glb=str(ict / "face.glb"),
             target_glb=str(ict / "same.glb"))
    return (ict / "in.npz", ict / "out.npz"), ict


def in_blender(*jobs: tuple[os.PathLike, os.PathLike]) -> list[dict]:
    """What tests/blender/formats.py saves for each job (its arguments, the file it
    saves), all run in one Blender."""
    # Debian's Blender embeds the system Python and finds its home through PATH.
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PATH"] = os.pathsep.join([os.path.dirname(BLENDER), "/usr/bin", "/bin"])
    done = subprocess.run([BLENDER, "-b", "--factory-startup", "--python",
                           str(SCRIPT), "--",
                           *(str(p) for job in jobs for p in job)],
                          capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0 and all(os.path.isfile(out) for _, out in jobs), (
        done.stdout + done.stderr)
    saved = []
    for _, out in jobs:
        with np.load(out) as z:
            saved.append({k: z[k] for k in z.files})
    return saved


def _reordered(mesh_from, V_to):
    """The vertex of ``mesh_from`` at each row of V_to (the same points to float32)."""
    from scipy.spatial import cKDTree

    dist, vertex = cKDTree(mesh_from.V).query(V_to)
    assert dist.max() < 1e-6 and len(np.unique(vertex)) == len(V_to)
    assert (vertex != np.arange(len(vertex))).mean() > 0.2  # Blender's order is another
    return vertex


def test_a_rotated_objects_glb_is_the_source_reference_and_poses(exported, capsys):
    """The source glb (object rotated 90 degrees, shape keys) alone, with no --poses,
    gives the results of the OBJ run, to float32 precision of the target's size."""
    from helpers import MARKERS, run_cli

    from deftransfer.io import read_glb

    d, names, rotation, _ = exported
    np.testing.assert_allclose(rotation, [np.pi / 2, 0, 0], atol=1e-6)  # not applied
    assert run_cli(["correspond", d / "src.obj", d / "tgt.obj", d / "m.yml", "--out",
                    d / "obj", "--no-html"], capsys)[0] == 0
    assert run_cli(["transfer", "--out", d / "obj", "--poses",
                    *(d / f"{n}.obj" for n in names), "--shapes", "--format", "npz",
                    "--no-html"], capsys)[0] == 0
    # The glb's vertex order is Blender's: the markers name the same points.
    glb_vertex = _reordered(read_glb(d / "src.glb"), read_obj(d / "src.obj").V)
    (d / "mg.yml").write_text("markers:\n" + "".join(
        f'  - "{glb_vertex[i]}:{i}"\n' for i in MARKERS))
    assert run_cli(["correspond", d / "src.glb", d / "tgt.obj", d / "mg.yml", "--out",
                    d / "glb", "--no-html"], capsys)[0] == 0
    code, out, err = run_cli(["transfer", "--out", d / "glb", "--format", "npz",
                              "--no-html"], capsys)
    assert code == 0 and "the source's morph targets (shape keys) are the poses" in err
    with np.load(d / "obj" / "tgt.npz") as a, np.load(d / "glb" / "tgt.npz") as b:
        assert b["names"].tolist() == a["names"].tolist() == names
        diag = np.linalg.norm(np.ptp(a["poses"][0], axis=0))
        assert np.abs(b["poses"] - a["poses"]).max() < 1e-6 * diag


def test_a_glb_target_gives_the_obj_targets_results_in_its_glb(exported, capsys):
    from helpers import MARKERS, run_cli

    from deftransfer.io import glb_poses, read_glb

    d, names, _, _ = exported
    target = read_glb(d / "tgt.glb")
    glb_vertex = _reordered(target, read_obj(d / "tgt.obj").V)
    (d / "mt.yml").write_text("markers:\n" + "".join(
        f'  - "{i}:{glb_vertex[i]}"\n' for i in MARKERS))
    for out, tgt, markers in (("objt", "tgt.obj", "m.yml"), ("glbt", "tgt.glb", "mt.yml")):
        assert run_cli(["correspond", d / "src.obj", d / tgt, d / markers, "--out", d / out,
                        "--no-html"], capsys)[0] == 0
        assert run_cli(["transfer", "--out", d / out, "--poses",
                        *(d / f"{n}.obj" for n in names), "--shapes", "--format", "npz,glb",
                        "--no-html"], capsys)[0] == 0
    with np.load(d / "objt" / "tgt.npz") as a, np.load(d / "glbt" / "tgt.npz") as b:
        expected = np.empty_like(a["poses"])
        expected[:, glb_vertex] = a["poses"]
        diag = np.linalg.norm(np.ptp(expected[0], axis=0))
        np.testing.assert_allclose(b["poses"], expected, rtol=0, atol=1e-6 * diag)
    read_names, V = glb_poses(d / "glbt" / "tgt.glb", target)
    assert read_names == names
    np.testing.assert_allclose(V, expected, rtol=0, atol=1e-5 * diag)
    # Blender imports the result as the target object it exported: same rotation and
    # materials, the poses as shape keys, in place in the world.
    np.savez(d / "seen_in.npz", seen=str(d / "glbt" / "tgt.glb"))
    (got,) = in_blender((d / "seen_in.npz", d / "seen.npz"))
    assert got["key_names"].tolist() == ["Basis", *names] and int(got["materials"]) == 2
    np.testing.assert_allclose(got["matrix"][:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]],
                               atol=1e-6)  # the object's 90 degrees about x, as exported
    world = blender_z_up(np.concatenate([target.V[None], expected]))
    from scipy.spatial import cKDTree

    dist, at = cKDTree(world[0]).query(got["key_world"][0])
    assert dist.max() < 1e-5 * diag
    np.testing.assert_allclose(got["key_world"], world[:, at], rtol=0, atol=1e-5 * diag)


@pytest.mark.data
@needs_data(*ICT_FACE)
def test_the_ict_faces_glb_from_blender_matches_its_obj(exported):
    """The case the glb reader refused (every vertex "not at a reference vertex"): the
    ICT face imported into Blender (turned by the object's rotation), two expressions as
    shape keys, exported as glb (by :func:`exported`): its poses match the OBJ reference
    and, read as a mesh, it welds back to the OBJ's vertices."""
    from helpers import DATA
    from scipy.spatial import cKDTree

    from deftransfer.io import glb_poses, read_glb

    glb = exported[3]
    face = DATA / "ict-face"
    reference = read_obj(face / "generic_neutral_mesh.obj")
    names = ICT_EXPRESSIONS
    expected = np.stack([read_obj(face / f"{n}.obj").V for n in names])
    diag = np.linalg.norm(np.ptp(reference.V, axis=0))
    read_names, V = glb_poses(glb, reference)
    assert read_names == names
    np.testing.assert_allclose(V, expected, rtol=0, atol=1e-6 * diag)
    mesh = read_glb(glb)
    dist, vertex = cKDTree(mesh.V).query(reference.V)
    assert len(mesh.V) == len(reference.V) == len(np.unique(vertex))
    assert dist.max() < 1e-6 * diag
    # Blender cut the quads along the diagonal deftransfer's fan cuts them: same triangles.
    obj_vertex = np.empty_like(vertex)
    obj_vertex[vertex] = np.arange(len(vertex))
    assert reference.has_polygons
    np.testing.assert_array_equal(np.unique(np.sort(obj_vertex[mesh.F], 1), axis=0),
                                  np.unique(np.sort(reference.F, 1), axis=0))
