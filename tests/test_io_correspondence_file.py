import numpy as np
from conftest import write_obj_text

from deftransfer.io import (
    ARRAYS,
    correspondence_bytes,
    load_correspondence,
    read_obj,
    stored_correspondence,
)
from deftransfer.similarity import Similarity


def test_written_file_loads_back_the_same(tmp_path, sphere):
    V, F = sphere
    source = read_obj(write_obj_text(tmp_path / "s.obj", V, F))
    target = read_obj(write_obj_text(tmp_path / "t.obj", 2 * V, F))
    path = tmp_path / "c.npz"
    stored = stored_correspondence(
        path, source=source, target=target, pairs=np.stack([np.arange(len(F))] * 2, 1),
        markers=np.array([[0, 0], [5, 5]]), V_source_deformed=2 * V,
        settings={"solver": "splu"}, stats={"pairs": len(F)},
        similarity=Similarity(2.0, np.diag([1.0, -1, -1]), [0.1, 0.2, 0.3]),
    )
    path.write_bytes(correspondence_bytes(stored))
    loaded = load_correspondence(path)
    assert loaded.meta == stored.meta and loaded.meta["target_sha256"] == target.sha256
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(loaded, name), getattr(stored, name))
    sim = loaded.similarity
    assert sim.scale == 2.0 and sim.translation.tolist() == [0.1, 0.2, 0.3]
    np.testing.assert_array_equal(sim.rotation, np.diag([1.0, -1, -1]))
    for name, value in stored.layout.items():
        np.testing.assert_array_equal(loaded.layout[name], value)
