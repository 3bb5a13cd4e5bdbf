"""What the add-on computes, without Blender (no bpy here): the correspondence and
the transfer of poses given as arrays, by the deftransfer library in Blender's own
Python when it can import it, else by a ``deftransfer`` executable.

Both engines keep a correspondence in a folder of its own, named by
:func:`cache_key` (the meshes and the markers), as ``correspondence.npz``: the add-on
corresponds again only when the meshes or the markers change. The executable also
finds its input OBJs and the marker file there.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from deftransfer import __version__
from deftransfer.errors import DeftransferError, caught_warnings
from deftransfer.io import (
    CORRESPONDENCE_NAME,
    markers_yaml,
    obj_bytes,
    pc2_poses,
    read_obj,
    write_bytes_atomic,
    write_text_atomic,
)
from deftransfer.mesh import Mesh

#: What messages call the markers of the add-on's list.
MARKERS_NAME = "the panel's markers"


@dataclasses.dataclass
class Messages:
    """What a step has to say: ``(level, text)`` lines, level ``"INFO"`` or
    ``"WARNING"`` (the levels of Blender's ``Operator.report``)."""

    lines: list[tuple[str, str]] = dataclasses.field(default_factory=list)

    def info(self, text: str) -> None:
        self.lines.append(("INFO", text))

    def warning(self, text: str) -> None:
        self.lines.append(("WARNING", text))


def cache_key(source: Mesh, target: Mesh, markers: np.ndarray) -> str:
    """A name for the correspondence of these meshes and markers (changes with any of
    them, and with deftransfer's version)."""
    digest = hashlib.sha256(__version__.encode())
    for array, dtype in ((source.V, "<f8"), (source.F, "<i8"), (target.V, "<f8"),
                         (target.F, "<i8"), (markers, "<i8")):
        a = np.ascontiguousarray(array, dtype)
        digest.update(repr(a.shape).encode() + a.tobytes())
    return digest.hexdigest()[:20]


def library_available() -> bool:
    """True if the deftransfer library runs here (its pipeline needs SciPy)."""
    return importlib.util.find_spec("scipy") is not None


def find_executable(setting: str = "") -> str | None:
    """The ``deftransfer`` executable: ``setting`` when given, else the one on PATH."""
    if setting:
        path = Path(os.path.expanduser(setting))
        return str(path) if path.is_file() else None
    return shutil.which("deftransfer")


class LibraryEngine:
    """The deftransfer library, in process."""

    name = "the deftransfer library"

    def correspond(self, source: Mesh, target: Mesh, markers: np.ndarray, folder: Path,
                   messages: Messages) -> None:
        """Write ``folder/correspondence.npz``; warnings and notes go to ``messages``."""
        from deftransfer.commands import run_correspond

        with caught_warnings() as caught:
            report, _ = run_correspond(source, target, markers, out_dir=folder, html=False,
                                       markers_name=MARKERS_NAME)
        for warning in caught:
            messages.warning(warning)
        for note in report.notes:
            messages.info(note)
        c = report.counts
        messages.info(f"correspondence: {c['pairs']} triangle pairs, {c['target_unmatched']} "
                      f"of {c['target_triangles']} target triangles unmatched, target = "
                      f"source x {c['similarity']}")

    def transfer(self, folder: Path, V_poses: np.ndarray, *, shapes: bool,
                 messages: Messages) -> np.ndarray:
        """The target in every pose of ``V_poses`` (P, n, 3), by the correspondence in
        ``folder``; ``shapes``: independent shapes (``still`` on), else frames."""
        from deftransfer.commands import transfer_arrays
        from deftransfer.io import load_correspondence

        stored = load_correspondence(folder / CORRESPONDENCE_NAME)
        with caught_warnings() as caught:
            report, results = transfer_arrays(stored, V_poses, shapes=shapes,
                                              where="the source's poses")
        for warning in caught:
            messages.warning(warning)
        for note in report.notes:
            messages.info(note)
        return results


class ExecutableEngine:
    """A ``deftransfer`` executable, with the meshes, markers and poses as files."""

    def __init__(self, executable: str) -> None:
        self.executable = executable
        self.name = f"deftransfer ({executable})"

    def _run(self, args: list[str], messages: Messages) -> str:
        """Run the executable quietly; its warnings and notes go to ``messages``, its
        error is raised; returns what it printed on stdout."""
        try:
            done = subprocess.run([self.executable, *args, "--quiet"], capture_output=True,
                                  text=True, encoding="utf-8", errors="replace", check=False)
        except OSError as err:
            raise DeftransferError(f"{self.executable}: cannot run it ({err.strerror or err}); "
                                   "set the deftransfer executable in the add-on's "
                                   "preferences") from err
        errors = []
        for line in done.stderr.splitlines():
            for prefix, add in (("deftransfer: warning: ", messages.warning),
                                ("deftransfer: note: ", messages.info),
                                ("deftransfer: error: ", errors.append)):
                if line.startswith(prefix):
                    add(line[len(prefix):])
        if done.returncode != 0:
            detail = errors[0] if errors else (done.stderr.strip().splitlines() or ["?"])[-1]
            raise DeftransferError(f"{Path(self.executable).name} {args[0]} failed: {detail}")
        return done.stdout

    def correspond(self, source: Mesh, target: Mesh, markers: np.ndarray, folder: Path,
                   messages: Messages) -> None:
        """Write ``folder/correspondence.npz`` (see :meth:`LibraryEngine.correspond`)."""
        folder.mkdir(parents=True, exist_ok=True)
        files = folder / "source.obj", folder / "target.obj", folder / "markers.yml"
        write_bytes_atomic(files[0], obj_bytes(source, source.V, "deftransfer add-on: source"))
        write_bytes_atomic(files[1], obj_bytes(target, target.V, "deftransfer add-on: target"))
        write_text_atomic(files[2], markers_yaml(markers, f"deftransfer add-on: "
                                                 f"{MARKERS_NAME}"))
        out = self._run(["correspond", *map(str, files), "--out", str(folder), "--no-html"],
                        messages)
        messages.info(out.strip().rsplit(";", 2)[0])

    def transfer(self, folder: Path, V_poses: np.ndarray, *, shapes: bool,
                 messages: Messages) -> np.ndarray:
        """The target in every pose (see :meth:`LibraryEngine.transfer`)."""
        source, target = read_obj(folder / "source.obj"), read_obj(folder / "target.obj")
        with tempfile.TemporaryDirectory(prefix="deftransfer-") as tmp:
            poses = []
            for k, V in enumerate(V_poses):
                poses.append(Path(tmp) / f"pose-{k + 1:04d}.obj")
                write_bytes_atomic(poses[-1], obj_bytes(source, V))
            out = Path(tmp) / "out"
            self._run(["transfer", "--poses", *map(str, poses), "--correspondence",
                       str(folder / CORRESPONDENCE_NAME), "--format", "pc2", "--no-html",
                       "--out", str(out), *(["--shapes"] if shapes else [])], messages)
            (cache,) = out.glob("*.pc2")
            _, frames = pc2_poses(cache, target)
            return np.asarray(frames)  # read now: the folder goes with the block


def engine_for(choice: str, executable: str = "") -> LibraryEngine | ExecutableEngine:
    """The engine to use: ``choice`` ``"AUTO"`` (the library when it runs here, else
    the executable), ``"LIBRARY"`` or ``"EXECUTABLE"``; ``executable`` as set in the
    preferences ("" for the one on PATH).

    Raises
    ------
    DeftransferError
        The engine asked for is not there.
    """
    if choice in ("AUTO", "LIBRARY") and library_available():
        return LibraryEngine()
    if choice == "LIBRARY":
        raise DeftransferError("the deftransfer library cannot run in Blender's Python (no "
                               "SciPy); install deftransfer into it or choose the executable "
                               "in the add-on's preferences")
    found = find_executable(executable)
    if found is None:
        where = executable or "on PATH"
        raise DeftransferError(f"no deftransfer executable {where}, and Blender's Python "
                               "cannot run the library (no SciPy); pip install deftransfer, "
                               "then set its executable in the add-on's preferences")
    return ExecutableEngine(found)
