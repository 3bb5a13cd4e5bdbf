"""deftransfer inspect: a paragraph per file on what deftransfer reads of it."""

from __future__ import annotations

from helpers import run_cli
from test_io_gltf_read import helmet, skinned, sphere_gltf


def test_inspect_says_what_each_file_holds(tmp_path, capsys):
    g = sphere_gltf()
    g.doc["extensionsUsed"] = ["KHR_materials_unlit"]
    path = g.gltf(tmp_path / "ball.gltf", "ball data.bin", "ball%20data.bin")
    (tmp_path / "bad.glb").write_bytes(b"glTF" + b"\0" * 30)
    code, out, _ = run_cli(["inspect", str(helmet(tmp_path)), str(path),
                            str(skinned(tmp_path, joints=False)), str(tmp_path / "bad.glb"),
                            str(tmp_path / "walk.pc2")], capsys)
    assert code == 1
    helmet_text, ball, skin, bad, pc2 = (" ".join(p.split()) for p in out.split("\n\n"))
    assert "126 vertices, 240 triangles in 3 connected pieces; 3 parts by mesh: 'shell' 42 " \
        "vertices, 80 triangles, 'visor' 42 vertices, 80 triangles, 'mesh-2'" in helmet_text
    assert "materials 'metal', 'glass'; glTF binary (.glb); +Y up, metres" in helmet_text
    assert "no morph targets; no animations" in helmet_text
    assert "glTF JSON (.gltf) with its buffers in 'ball%20data.bin'" in ball
    assert "extensions KHR_materials_unlit" in ball
    assert "is skinned: not used: its vertices are not assigned to joints" in skin
    assert "warning: " in skin and "'rig' cannot place its mesh" in skin
    assert bad.startswith("refused: ") and "bad.glb" in bad
    assert "walk.pc2: a pose file (pc2), not a mesh" in pc2
