import os
import time

import pytest

from deftransfer.errors import OutputError
from deftransfer.output import write_bytes_atomic, write_text_atomic
from deftransfer.output.atomic import STAGING_PREFIX, remove_stale_temporaries


def test_atomic_writes_replace_a_file_whole_and_leave_no_temporary(tmp_path):
    path = tmp_path / "sub" / "page.html"
    write_text_atomic(path, "old")
    real = os.replace

    def fail(a, b):
        raise OSError(28, "No space left on device")

    os.replace = fail
    try:
        with pytest.raises(OutputError, match=r"page\.html: cannot write \(No space left"):
            write_bytes_atomic(path, b"new")
    finally:
        os.replace = real
    assert path.read_text() == "old"
    write_bytes_atomic(path, b"new")
    assert path.read_bytes() == b"new" and os.listdir(path.parent) == ["page.html"]


def test_an_atomic_write_into_a_file_names_it(tmp_path):
    (tmp_path / "results").write_text("a file")
    with pytest.raises(OutputError, match=r"results: is a file, not a folder"):
        write_bytes_atomic(tmp_path / "results" / "a.obj", b"x")


def test_stale_temporaries_are_removed_and_live_ones_kept(tmp_path):
    import fcntl

    dead = tmp_path / f"{STAGING_PREFIX}dead"
    dead.mkdir()
    (dead / ".lock").write_text("")
    (dead / "1-p1.obj").write_bytes(b"x" * 1000)
    live = tmp_path / f"{STAGING_PREFIX}live"
    live.mkdir()
    fd = os.open(live / ".lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)  # a running process owns it
    legacy = tmp_path / ".p1-1a2b3c4d.obj.part"  # the temporary files of earlier versions
    legacy.write_bytes(b"half")
    young = tmp_path / ".p2-5e6f7a8b.obj.part"
    young.write_bytes(b"half")
    old = time.time() - 3600
    os.utime(legacy, (old, old))
    user = tmp_path / ".notes.part"
    user.write_text("the user's")
    try:
        assert remove_stale_temporaries(tmp_path) == 2
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
            [live.name, young.name, user.name])
    finally:
        os.close(fd)
    assert remove_stale_temporaries(tmp_path) == 1  # its owner is gone now
    assert not live.exists()
