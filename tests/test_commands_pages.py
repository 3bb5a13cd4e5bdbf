"""The pages the commands stage (deftransfer.commands.pages): the index keeps the poses
of earlier transfers into the folder."""

from __future__ import annotations

from deftransfer.cli import main


def test_index_keeps_poses_of_earlier_transfers(inputs, tmp_path, capsys):
    import shutil

    out = shutil.copytree(inputs / "corr", tmp_path / "out")  # a correspondence, no pages
    for pose in ("p1", "p2"):
        assert main(["transfer", "--poses", str(inputs / f"{pose}.obj"), "--out",
                     str(out), "-q"]) == 0
    index = (out / "index.html").read_text()
    assert 'href="p2.html"' in index and 'href="p1.html"' in index
    assert "p1 (earlier transfer)" in index
