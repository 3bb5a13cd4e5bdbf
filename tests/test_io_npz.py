"""The ``.npz`` poses (written, streamed and read lazily), and bounded reads of ``.npz``
archives (the correspondence file, npz poses): a member that would decompress past the
input limit is refused, with one line, before it is inflated.

The zip bombs here are small files that declare 2 GiB: nothing near that is allocated.
"""

from __future__ import annotations

import io
import struct
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers import bend, write_obj_text, write_sphere_job

from deftransfer.cli import main
from deftransfer.commands import run_correspond
from deftransfer.errors import CorrespondenceError, PoseError
from deftransfer.io import (
    PoseSet,
    correspondence_target,
    load_correspondence,
    npz_bytes,
    npz_pose_bytes,
    npz_poses,
    read_obj,
)
from deftransfer.io.frames import FileFrames, ZipMemberFrames
from deftransfer.io.npz import NpzTooLarge, npz_arrays, npz_sink
from deftransfer.io.sinks import written_files


def test_poses_round_trip_with_names(tmp_path, sphere):
    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "ball.obj", V, F))
    poses = PoseSet(mesh=mesh, V_poses=np.stack([bend(V, 0.5), bend(V, -1)]), names=("x", "y"))
    (tmp_path / "p.npz").write_bytes(npz_pose_bytes(poses))
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:  # what a Python user does
        assert z["names"].tolist() == ["x", "y"] and float(z["fps"]) == 30.0
        np.testing.assert_array_equal(z["F"], F)
    names, back = npz_poses(tmp_path / "p.npz", mesh)
    assert names == ["x", "y"]
    np.testing.assert_array_equal(back, poses.V_poses)


def test_an_archive_without_poses_is_refused(tmp_path, sphere):
    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "ball.obj", V, F))
    (tmp_path / "c.npz").write_bytes(npz_bytes(pairs=np.zeros((3, 2), int)))
    with pytest.raises(PoseError, match=r"c\.npz: not a deftransfer poses archive"):
        npz_poses(tmp_path / "c.npz", mesh)
    (tmp_path / "w.npz").write_bytes(npz_bytes(poses=np.zeros((1, 5, 3)), names=np.array(["a"])))
    with pytest.raises(PoseError, match=r"w\.npz: its poses have shape \(1, 5, 3\)"):
        npz_poses(tmp_path / "w.npz", mesh)


def test_the_streamed_archive_is_byte_identical_to_the_whole_one(tmp_path, sphere):
    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "ball.obj", V, F))
    poses = PoseSet(mesh=mesh, V_poses=np.stack([bend(V, a) for a in np.linspace(-1, 1, 7)]),
                    names=tuple("abcdefg"), name="ball", fps=24)
    whole = npz_pose_bytes(poses)  # np.lib.format.write_array + zipfile.writestr
    for chunk in (1, 3, 64):
        assert dict(written_files(npz_sink, poses, chunk)) == {"ball.npz": whole}


@pytest.mark.parametrize("compressed", [False, True])
def test_poses_are_read_lazily_from_a_stored_or_compressed_member(tmp_path, sphere, compressed):
    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "ball.obj", V, F))
    V_poses = np.stack([bend(V, a) for a in np.linspace(-1, 1, 5)])
    save = np.savez_compressed if compressed else np.savez
    save(tmp_path / "p.npz", poses=V_poses, names=np.array(list("abcde")))
    names, back = npz_poses(tmp_path / "p.npz", mesh)
    assert names == list("abcde")
    assert isinstance(back, ZipMemberFrames if compressed else FileFrames)
    np.testing.assert_array_equal(back[3:5], V_poses[3:5])
    np.testing.assert_array_equal(back[1], V_poses[1])  # backwards: the stream starts again
    np.testing.assert_array_equal(back, V_poses)
    V_poses[4, 7, 1] = np.inf
    save(tmp_path / "p.npz", poses=V_poses, names=np.array(list("abcde")))
    with pytest.raises(PoseError, match=r"p\.npz: its poses have shape \(5, 162, 3\) and its "
                       r"names \(5,\); expected \(P, 162, 3\) finite numbers"):
        npz_poses(tmp_path / "p.npz", mesh)


GIB2 = 2 << 30


def npy(shape: tuple, dtype: str = "<f8", body: bytes = b"") -> bytes:
    """An ``.npy`` member: a header for ``shape`` (of any size), then ``body``."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue() + body


def archive(members: dict[str, bytes], *, declare: dict[str, int] | None = None) -> bytes:
    """A zip of ``members`` (deflated), with the uncompressed sizes of some members in
    the central directory replaced by ``declare``'s (what a reader trusts)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(zipfile.ZipInfo(name, (1980, 1, 1, 0, 0, 0)), data,
                        compress_type=zipfile.ZIP_DEFLATED)
    data = bytearray(buf.getvalue())
    for name, size in (declare or {}).items():
        at = data.index(b"PK\x01\x02")
        while True:  # the central directory entry of ``name``
            n = struct.unpack_from("<H", data, at + 28)[0]
            if bytes(data[at + 46:at + 46 + n]) == name.encode():
                break
            at = data.index(b"PK\x01\x02", at + 4)
        struct.pack_into("<I", data, at + 24, size)
    return bytes(data)


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> dict:
    """The members of a real correspondence file, and its folder."""
    d = write_sphere_job(tmp_path_factory.mktemp("npz"), poses={"p1": 0.3})
    run_correspond(d / "src.obj", d / "tgt.obj", d / "m.txt", out_dir=d / "out", html=False)
    with zipfile.ZipFile(d / "out" / "correspondence.npz") as zf:
        members = {name: zf.read(name) for name in zf.namelist()}
    return {"dir": d, "members": members}


def bomb(stored: dict, path: Path, *, declared: int = GIB2, header_shape=None) -> Path:
    """The correspondence file with V_source replaced by a member of 1 MiB of zeros that
    declares ``declared`` bytes (and an .npy header of ``header_shape``)."""
    shape = header_shape or ((declared - 128) // 8,)
    members = {**stored["members"], "V_source.npy": npy(shape, body=bytes(1 << 20))}
    path.write_bytes(archive(members, declare={"V_source.npy": declared}))
    return path


def test_the_real_file_reads_as_before(stored):
    load_correspondence(stored["dir"] / "out" / "correspondence.npz")


def test_a_member_declaring_2_gib_is_refused_in_one_line_without_allocating(stored, tmp_path):
    path = bomb(stored, tmp_path / "bomb.npz")
    assert path.stat().st_size < 100_000
    tracemalloc.start()
    try:
        with pytest.raises(CorrespondenceError) as caught:
            load_correspondence(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 << 20, peak
    assert str(caught.value) == (
        f"{path}: its V_source array would take 2.0 GiB once decompressed, more than the "
        "1.0 GiB deftransfer reads from a correspondence file; the file is damaged or not "
        "deftransfer's: run deftransfer correspond again (if it is right, set "
        "DEFTRANSFER_MAX_INPUT_MB to a larger size in MiB)")
    # the replace check reads only the meta, not the bomb
    assert correspondence_target(path) == str(stored["dir"] / "tgt.obj")


def test_an_npy_header_declaring_more_than_the_limit_is_refused(stored, tmp_path):
    """The zip entry says 1 MiB; the .npy header inside says 2 GiB."""
    path = bomb(stored, tmp_path / "header.npz", declared=(1 << 20) + 128,
                header_shape=(GIB2 // 8,))
    with pytest.raises(CorrespondenceError, match="its V_source array would take 2.0 GiB"):
        load_correspondence(path)


def test_a_header_larger_than_its_entry_is_a_damaged_file(stored, tmp_path):
    path = bomb(stored, tmp_path / "lie.npz", declared=(1 << 20) + 128,
                header_shape=(1 << 20,))  # 8 MiB said, 1 MiB there
    with pytest.raises(CorrespondenceError, match=r"not a readable correspondence file "
                       r"\(ValueError: V_source: its header says 8388608 bytes"):
        load_correspondence(path)


def test_the_limit_follows_deftransfer_max_input_mb(stored, tmp_path, monkeypatch):
    """A real deflate bomb: 64 MiB of zeros in a 64 KiB member, past a 16 MiB limit."""
    members = {**stored["members"], "V_source.npy": npy((8 << 20,), body=bytes(64 << 20))}
    path = tmp_path / "real-bomb.npz"
    path.write_bytes(archive(members))
    assert path.stat().st_size < 1 << 20
    monkeypatch.setenv("DEFTRANSFER_MAX_INPUT_MB", "16")
    with pytest.raises(CorrespondenceError, match="would take 64.0 MiB once decompressed, "
                       "more than the 16.0 MiB"):
        load_correspondence(path)
    monkeypatch.setenv("DEFTRANSFER_MAX_INPUT_MB", "128")
    with pytest.raises(CorrespondenceError, match="V_source array has shape"):
        load_correspondence(path)  # read (within the limit), then refused for its shape


def test_the_cli_says_one_line(stored, tmp_path, capsys):
    path = bomb(stored, tmp_path / "bomb.npz")
    code = main(["transfer", "--poses", str(stored["dir"] / "p1.obj"), "--correspondence",
                 str(path), "--out", str(tmp_path / "out"), "-q"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith(f"deftransfer: error: {path}: its V_source "
                                                   "array would take 2.0 GiB")


def test_npz_poses_are_bounded_too(stored, tmp_path):
    mesh = read_obj(stored["dir"] / "src.obj")
    good = npz_pose_bytes(PoseSet(mesh=mesh, V_poses=mesh.V[None], names=("p",)))
    with zipfile.ZipFile(io.BytesIO(good)) as zf:
        members = {name: zf.read(name) for name in zf.namelist()}
    members["poses.npy"] = npy((GIB2 // 8,), body=bytes(1 << 20))
    path = tmp_path / "poses.npz"
    path.write_bytes(archive(members, declare={"poses.npy": GIB2}))
    with pytest.raises(PoseError, match=r"poses.npz: its poses array would take 2.0 GiB once "
                       r"decompressed, more than the 1.0 GiB deftransfer reads from an npz "
                       r"poses file; the file is damaged or not a poses archive"):
        npz_poses(path, mesh)


def test_npz_arrays_reads_what_np_load_reads():
    arrays = {"a": np.arange(12.0).reshape(3, 4), "b": np.asfortranarray(np.eye(3, dtype=int)),
              "s": np.array("text"), "e": np.zeros((0, 3))}
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    buf.seek(0)
    got = npz_arrays(buf, list(arrays), limit=1 << 20)
    for name, value in arrays.items():
        np.testing.assert_array_equal(got[name], value)
        assert got[name].dtype == value.dtype and got[name].flags.writeable
    buf.seek(0)
    with pytest.raises(NpzTooLarge):
        npz_arrays(buf, ["a", "b"], limit=100)
    buf = io.BytesIO()
    np.savez(buf, o=np.array([{"x": 1}], dtype=object))
    buf.seek(0)
    with pytest.raises(ValueError, match="Python objects"):
        npz_arrays(buf, ["o"], limit=1 << 20)
