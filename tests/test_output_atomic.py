import os

import pytest

from deftransfer.errors import OutputError
from deftransfer.output import write_bytes_atomic, write_text_atomic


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
