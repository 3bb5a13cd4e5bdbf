import gc
import json
import warnings

import numpy as np
import pytest
from helpers import write_obj_text

from deftransfer.errors import CorrespondenceError
from deftransfer.io import (
    ARRAYS,
    correspondence_bytes,
    load_correspondence,
    npz_bytes,
    read_obj,
    stored_correspondence,
)
from deftransfer.similarity import Similarity


def stored(folder, V, F):
    """A correspondence of the sphere ``(V, F)`` with itself scaled by 2, as written."""
    source = read_obj(write_obj_text(folder / "s.obj", V, F))
    target = read_obj(write_obj_text(folder / "t.obj", 2 * V, F))
    return stored_correspondence(
        folder / "c.npz", source=source, target=target,
        pairs=np.stack([np.arange(len(F))] * 2, 1), markers=np.array([[0, 0], [5, 5]]),
        V_source_deformed=2 * V, settings={"solver": "splu"}, stats={"pairs": len(F)},
        similarity=Similarity(2.0, np.diag([1.0, -1, -1]), [0.1, 0.2, 0.3]),
    )


def test_written_file_loads_back_the_same(tmp_path, sphere):
    written = stored(tmp_path, *sphere)
    path = written.path
    path.write_bytes(correspondence_bytes(written))
    loaded = load_correspondence(path)
    assert loaded.meta == written.meta
    assert loaded.meta["target_sha256"] == read_obj(tmp_path / "t.obj").sha256
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(loaded, name), getattr(written, name))
    sim = loaded.similarity
    assert sim.scale == 2.0 and sim.translation.tolist() == [0.1, 0.2, 0.3]
    np.testing.assert_array_equal(sim.rotation, np.diag([1.0, -1, -1]))
    for name, value in written.layout.items():
        np.testing.assert_array_equal(loaded.layout[name], value)


def two_spheres(folder, V, F):
    """A correspondence of two spheres with two spheres (a piece map of two pairs)."""
    from deftransfer.pieces import PieceMap

    V2, F2 = np.vstack([V, V + 3]), np.vstack([F, F + len(V)])
    labels = np.repeat([0, 1], len(V))
    pieces = PieceMap(source_labels=labels, target_labels=labels, source_names=("a", "b"),
                      target_names=("a", "b"), pairs=np.array([[0, 0], [1, 1]]),
                      how=("markers", "name"), marked=np.array([True, False]),
                      warnings=("a note",))
    source = read_obj(write_obj_text(folder / "s2.obj", V2, F2))
    target = read_obj(write_obj_text(folder / "t2.obj", 2 * V2, F2))
    return stored_correspondence(
        folder / "c2.npz", source=source, target=target,
        pairs=np.stack([np.arange(len(F2))] * 2, 1), markers=np.array([[0, 0], [5, 5]]),
        V_source_deformed=2 * V2, settings={"solver": "splu"}, stats={"pairs": len(F2)},
        similarity=Similarity(2.0, np.eye(3), [0, 0, 0]), pieces=pieces,
    )


def test_the_piece_map_loads_back_the_same(tmp_path, sphere):
    written = two_spheres(tmp_path, *sphere)
    written.path.write_bytes(correspondence_bytes(written))
    loaded = load_correspondence(written.path).pieces
    for name in ("source_labels", "target_labels", "pairs", "marked"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(written.pieces, name))
    assert (loaded.source_names, loaded.target_names, loaded.how, loaded.warnings) == (
        ("a", "b"), ("a", "b"), ("markers", "name"), ("a note",))
    # One surface on both sides stores no map.
    one = stored(tmp_path, *sphere)
    assert one.pieces is None and "pieces" not in one.meta


def test_a_format_2_file_is_still_read(tmp_path, good):
    path = edited(good, tmp_path / "v2.npz", format_version=2)
    loaded = load_correspondence(path)
    assert loaded.meta["format_version"] == 2 and loaded.pieces is None


def test_an_inconsistent_piece_map_is_refused(tmp_path, sphere):
    written = two_spheres(tmp_path, *sphere)
    data = correspondence_bytes(written)
    written.path.write_bytes(data)
    with np.load(written.path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["piece_pairs"] = np.array([[0, 0], [1, 7]])
    written.path.write_bytes(npz_bytes(**arrays))
    with pytest.raises(CorrespondenceError, match=r"c2\.npz: its piece map is inconsistent; the "
                       r"file is damaged: run deftransfer correspond again"):
        load_correspondence(written.path)


@pytest.fixture(scope="module", autouse=True)
def quick_gc():
    """The tests' gc.collect() goes through what was made since this module started only:
    late in a session a full collection takes 0.1 s, and every case here makes one."""
    gc.collect()
    gc.freeze()
    yield
    gc.unfreeze()


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A correspondence file as written, and its arrays and metadata."""
    from helpers import icosphere

    folder = tmp_path_factory.mktemp("good")
    path = folder / "c.npz"
    path.write_bytes(correspondence_bytes(stored(folder, *icosphere(1))))
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    return path, arrays


def edited(good, out, arrays=None, **meta_changes):
    """The good file with some arrays replaced and some metadata keys changed."""
    _, original = good
    changed = {**original, **(arrays or {})}
    meta = json.loads(str(changed["meta"][()]))
    meta.update(meta_changes)
    changed["meta"] = np.array(json.dumps(meta))
    out.write_bytes(npz_bytes(**changed))
    return out


def damaged(good, path, kind: str):
    data = good[0].read_bytes()
    pairs, V = good[1]["pairs"], good[1]["V_source"]
    if kind == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif kind == "cut-end":
        path.write_bytes(data[:-30])
    elif kind == "random-bytes":
        path.write_bytes(np.random.default_rng(7).bytes(len(data)))
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("pairs: 1 2 3\n")
    elif kind == "folder":
        path.mkdir()
    elif kind == "other-version":
        edited(good, path, format_version=99, deftransfer_version="9.9")
    elif kind == "not-ours":
        edited(good, path, format="something-else")
    elif kind == "pairs-shape":
        edited(good, path, {"pairs": pairs[:, :1]})
    elif kind == "pairs-range":
        edited(good, path, {"pairs": pairs + 100000})
    elif kind == "deformed-source":
        edited(good, path, {"V_source": V[:5]})
    elif kind == "target-path":
        edited(good, path, target_path=5)
    return path


BAD_CORRESPONDENCES = [
    pytest.param("missing", r"missing\.npz: no correspondence file; run deftransfer correspond "
                 r"first", id="missing"),
    pytest.param("folder", r"folder\.npz: no correspondence file", id="a-folder"),
    pytest.param("truncated", r"truncated\.npz: not a readable correspondence file .*; it may be "
                 r"truncated: run deftransfer correspond again", id="truncated"),
    pytest.param("cut-end", r"cut-end\.npz: not a readable correspondence file", id="cut-end"),
    pytest.param("random-bytes", r"random-bytes\.npz: not a readable correspondence file",
                 id="random-bytes"),
    pytest.param("empty", r"empty\.npz: not a readable correspondence file", id="empty"),
    pytest.param("text", r"text\.npz: not a readable correspondence file", id="text"),
    pytest.param("other-version", r"other-version\.npz: written by deftransfer 9\.9 in format "
                 r"99; this version reads formats 2, 3: run deftransfer correspond again",
                 id="other-version"),
    pytest.param("not-ours", r"not-ours\.npz: not a deftransfer correspondence file",
                 id="not-ours"),
    pytest.param("pairs-shape", r"pairs-shape\.npz: .*its pairs array has shape \(\d+, 1\)",
                 id="pairs-shape"),
    pytest.param("pairs-range", r"pairs-range\.npz: .*its triangle pairs refer to triangles the "
                 r"meshes do not have", id="pairs-out-of-range"),
    pytest.param("deformed-source", r"deformed-source\.npz: .*its deformed source does not fit "
                 r"its source mesh", id="deformed-source"),
    pytest.param("target-path", r"target-path\.npz: .*its target_path is not text",
                 id="target-path"),
]


@pytest.mark.parametrize(("kind", "match"), BAD_CORRESPONDENCES)
def test_a_bad_correspondence_file_is_refused_with_what_to_do(good, tmp_path, kind, match):
    with pytest.raises(CorrespondenceError, match=match):
        load_correspondence(damaged(good, tmp_path / f"{kind}.npz", kind))
    gc.collect()  # a leaked file handle would warn (an error) here, in this test


def test_a_corrupt_correspondence_file_is_closed(good, tmp_path):
    """np.load drops its file handle when the archive is corrupt; ours is closed."""
    bad = damaged(good, tmp_path / "truncated.npz", "truncated")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(CorrespondenceError):
            load_correspondence(bad)
        gc.collect()
    assert not [w for w in caught if issubclass(w.category, ResourceWarning)]
