"""The output transaction: the only code that writes a command's output folder (``--out``).

=================  ==================================================================
``filesystem``     the one file-system seam every write goes through
                   (:data:`filesystem.FILES`), write errors as one line, result files
                   open for writing, flushes, renames into place
``atomic``         staging folders and their owner locks, commit records, atomic
                   writes of single files
``replace_rules``  what a result may replace (never an input; only a previous result)
``commit``         all-or-nothing :class:`Staging` of a run's files into their
                   folders, folder locks, finishing (or undoing) a commit a run left
                   half done
=================  ==================================================================

Only the commands (:mod:`deftransfer.commands`, :mod:`deftransfer.batch`, the pages'
helpers and the Blender add-on's engine) use it; the file formats (:mod:`deftransfer.io`)
make bytes and never import it (tests/test_architecture.py).
"""

from __future__ import annotations

from .atomic import write_bytes_atomic, write_text_atomic
from .commit import Staging, finish_interrupted_commits, folder_lock
from .filesystem import StagedFile, write_error

__all__ = [
    "StagedFile",
    "Staging",
    "finish_interrupted_commits",
    "folder_lock",
    "write_bytes_atomic",
    "write_error",
    "write_text_atomic",
]
