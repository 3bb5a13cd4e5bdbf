"""What the add-on computes, without Blender (no bpy here): the correspondence and
the transfer of poses given as arrays, by the deftransfer library in Blender's own
Python when it can import it, else by a ``deftransfer`` executable.

Both engines keep a correspondence in a folder of its own, named by
:func:`cache_key` (the meshes and the markers), as ``correspondence.npz``: the add-on
corresponds again only when the meshes or the markers change. The executable also
finds its input OBJs and the marker file there. ``arkit`` (the template's shapes on a
target, as ``deftransfer arkit``) keeps the template's correspondence with the target
the same way (:func:`cache_key` of the template, the target and the markers: the
ARKit button corresponds once per head and markers) and writes the shapes in a scratch
folder, removed after.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib.util
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from deftransfer import __version__
from deftransfer.errors import DeftransferError, caught_warnings
from deftransfer.flags import flags_of
from deftransfer.io import (
    CORRESPONDENCE_NAME,
    markers_yaml,
    npz_poses,
    obj_bytes,
    pc2_poses,
    read_obj,
)
from deftransfer.mesh import Mesh
from deftransfer.output import write_bytes_atomic, write_text_atomic
from deftransfer.output.filesystem import unwritable
from deftransfer.settings import Constraints, Settings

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


#: What :func:`cache_key` takes for the source of ``deftransfer arkit``: the bundled
#: template (deftransfer's version names its mesh).
TEMPLATE_SOURCE = "arkit template"


def cache_key(source: Mesh | str, target: Mesh, markers: np.ndarray,
              settings: Settings | None = None) -> str:
    """A name for the correspondence of these meshes, markers and ``settings`` (changes
    with any of them, and with deftransfer's version); ``source`` :data:`TEMPLATE_SOURCE`
    for the template's (the ARKit button's)."""
    digest = hashlib.sha256(__version__.encode())
    digest.update(repr(sorted((settings or Settings()).to_dict().items())).encode())
    arrays = [(target.V, "<f8"), (target.F, "<i8"), (markers, "<i8")]
    if isinstance(source, str):
        digest.update(source.encode())
    else:
        arrays[:0] = [(source.V, "<f8"), (source.F, "<i8")]
    for array, dtype in arrays:
        a = np.ascontiguousarray(array, dtype)
        digest.update(repr(a.shape).encode() + a.tobytes())
    return digest.hexdigest()[:20]


def library_available() -> bool:
    """True if the deftransfer library runs here (its pipeline needs SciPy)."""
    return importlib.util.find_spec("scipy") is not None


def executable_candidates(home: Path | None = None,
                          environ: dict[str, str] | None = None) -> list[Path]:
    """Where a ``deftransfer`` executable may be, besides PATH (which Blender started
    from a desktop menu often lacks): an active venv or conda environment, pipx's and
    uv's tool folders (their bin folders and the tool's own venv), virtualenvwrapper's
    ``$WORKON_HOME/deftransfer``, and the usual venvs in the home folder, in that order."""
    home = Path.home() if home is None else home
    env = os.environ if environ is None else environ
    windows = os.name == "nt"
    name, bin_name = ("deftransfer.exe", "Scripts") if windows else ("deftransfer", "bin")
    bins = [Path(env[k]) / bin_name for k in ("VIRTUAL_ENV", "CONDA_PREFIX") if env.get(k)]
    bins += [Path(env[k]) for k in ("PIPX_BIN_DIR", "UV_TOOL_BIN_DIR", "XDG_BIN_HOME")
             if env.get(k)]
    bins.append(home / ".local" / "bin")  # pipx's and uv's default
    tool_homes = [Path(env[k]) / sub for k, sub in (("PIPX_HOME", "venvs"), ("UV_TOOL_DIR", ""),
                                                    ("WORKON_HOME", "")) if env.get(k)]
    tool_homes += [home / ".local" / "share" / "pipx" / "venvs", home / ".local" / "pipx" /
                   "venvs", home / "Library" / "Application Support" / "pipx" / "venvs",
                   home / "pipx" / "venvs", home / ".local" / "share" / "uv" / "tools"]
    for k in ("LOCALAPPDATA", "APPDATA"):
        if env.get(k):
            tool_homes += [Path(env[k]) / "pipx" / "pipx" / "venvs",
                           Path(env[k]) / "uv" / "tools"]
    bins += [h / "deftransfer" / bin_name for h in tool_homes]
    bins += [home / v / bin_name for v in (".venv", "venv", ".venvs/deftransfer",
                                           "venvs/deftransfer", ".virtualenvs/deftransfer")]
    return [b / name for b in bins]


def find_executable(setting: str = "", *, home: Path | None = None,
                    environ: dict[str, str] | None = None) -> str | None:
    """The ``deftransfer`` executable: ``setting`` when given, else the one on PATH, else
    the first of :func:`executable_candidates` that is there."""
    if setting:
        path = Path(os.path.expanduser(setting))
        return str(path) if path.is_file() else None
    env = os.environ if environ is None else environ
    on_path = shutil.which("deftransfer", path=env.get("PATH"))
    if on_path:
        return on_path
    for path in executable_candidates(home, env):
        if path.is_file() and os.access(path, os.X_OK):
            return str(path)
    return None


@dataclasses.dataclass(frozen=True)
class EngineStatus:
    """Which engine computes, or why none can: for the panel, before Transfer."""

    engine: str  # "LIBRARY", "EXECUTABLE", or "" (none)
    text: str  # one line: what computes, or what is missing and the fix
    brief: str  # the same, short, for the panel (its button is the fix)
    executable: str = ""

    @property
    def ready(self) -> bool:
        return bool(self.engine)


#: The fix the panel offers when neither engine runs.
NO_ENGINE_FIX = ("press Install in the panel (SciPy into Blender's Python, about a minute), "
                 "or pip install deftransfer and set its executable in the add-on's "
                 "preferences")


def engine_status(choice: str, executable: str = "") -> EngineStatus:
    """The engine ``choice`` (``"AUTO"``, ``"LIBRARY"`` or ``"EXECUTABLE"``) gives with
    the ``executable`` setting ("" to look for one), and why not when none."""
    if choice != "EXECUTABLE" and library_available():
        scipy = _version("scipy")
        return EngineStatus("LIBRARY", f"the deftransfer library (SciPy {scipy} in Blender's "
                                       "Python)", f"Engine: the library (SciPy {scipy})")
    if choice == "LIBRARY":
        return EngineStatus("", "the library engine needs SciPy in Blender's Python, which "
                                "has none; press Install in the panel or the add-on's "
                                "preferences",
                            "No engine: the library needs SciPy in Blender's Python")
    found = find_executable(executable)
    if found is not None:
        return EngineStatus("EXECUTABLE", f"the deftransfer executable {found}",
                            f"Engine: the executable {found}", found)
    if executable:
        return EngineStatus("", f"no deftransfer executable at {executable} (the add-on's "
                                "preferences); fix the path, or clear it to look for one",
                            f"No engine: no deftransfer executable at {executable}")
    if choice == "EXECUTABLE":
        return EngineStatus("", "no deftransfer executable was found (PATH, venvs, pipx, "
                                "uv); pip install deftransfer, or set its path in the "
                                "add-on's preferences",
                            "No engine: no deftransfer executable was found; set it in the "
                            "add-on's preferences")
    return EngineStatus("", "no engine: Blender's Python has no SciPy and no deftransfer "
                            f"executable was found; {NO_ENGINE_FIX}",
                        "No engine: Blender's Python has no SciPy, and no deftransfer "
                        "executable was found")


_cached: dict[tuple[str, str], tuple[float, EngineStatus]] = {}
#: How long the panel's status is kept (seconds): the panel redraws often, and looking
#: for an executable reads a dozen folders.
STATUS_SECONDS = 2.0


def cached_status(choice: str, executable: str = "") -> EngineStatus:
    """:func:`engine_status`, kept :data:`STATUS_SECONDS` (:func:`forget_status` ends it)."""
    now = time.monotonic()
    kept = _cached.get((choice, executable))
    if kept is None or now - kept[0] > STATUS_SECONDS:
        kept = _cached[choice, executable] = now, engine_status(choice, executable)
    return kept[1]


def forget_status() -> None:
    """After an install or an uninstall: the next status is looked up afresh."""
    _cached.clear()


def _version(name: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return "?"


class LibraryEngine:
    """The deftransfer library, in process."""

    name = "the deftransfer library"

    def correspond(self, source: Mesh, target: Mesh, markers: np.ndarray, folder: Path,
                   messages: Messages, settings: Settings | None = None) -> None:
        """Write ``folder/correspondence.npz`` with ``settings`` (the panel's options);
        warnings and notes go to ``messages``."""
        from deftransfer.commands import run_correspond

        with caught_warnings() as caught:
            report, _ = run_correspond(source, target, markers, out_dir=folder, html=False,
                                       markers_name=MARKERS_NAME, settings=settings)
        for warning in caught:
            messages.warning(warning)
        for note in report.notes:
            messages.info(note)
        c = report.counts
        messages.info(f"correspondence: {c['pairs']} triangle pairs, {c['target_unmatched']} "
                      f"of {c['target_triangles']} target triangles unmatched, target = "
                      f"source x {c['similarity']}")

    def transfer(self, folder: Path, V_poses: np.ndarray, *, shapes: bool,
                 messages: Messages, constraints: Constraints | None = None) -> np.ndarray:
        """The target in every pose of ``V_poses`` (P, n, 3), by the correspondence in
        ``folder``; ``shapes``: independent shapes (``still`` on), else frames;
        ``constraints``: the panel's."""
        from deftransfer.commands import transfer_arrays
        from deftransfer.io import load_correspondence

        stored = load_correspondence(folder / CORRESPONDENCE_NAME)
        with caught_warnings() as caught:
            report, results = transfer_arrays(stored, V_poses, shapes=shapes,
                                              constraints=constraints,
                                              where="the source's poses")
        for warning in caught:
            messages.warning(warning)
        for note in report.notes:
            messages.info(note)
        return results


    def arkit(self, target: Mesh, markers: Path, folder: Path, *, names: str,
              messages: Messages) -> tuple[list[str], np.ndarray]:
        """The bundled template's shapes on ``target`` (``deftransfer arkit``, with the
        marker file ``markers``: template vertex first), named as ``names`` says ("arkit"
        or "ict"): their names and the target in each, (K, n, 3). The template's
        correspondence with ``target`` is ``folder``'s (named by :func:`cache_key`) when
        it has one, else made and kept there."""
        from deftransfer.commands import run_arkit
        from deftransfer.settings import OutputOptions, TemplateOptions

        def run(path: Path, out: Path, correspondence: Path | None) -> None:
            with caught_warnings() as caught:
                _, report = run_arkit(path, markers, out_dir=out, correspondence=correspondence,
                                      template=TemplateOptions(names=names),
                                      output=OutputOptions(formats=("npz",), html=False))
            for warning in caught:
                messages.warning(warning)
            for note in report.notes:
                messages.info(note)

        return _template_shapes(run, target, folder, messages)


#: What the ARKit button says when it reuses the template's correspondence.
TEMPLATE_REUSED = "correspondence: the template's, unchanged mesh and markers"


def _template_shapes(run: Callable[[Path, Path, Path | None], None], target: Mesh,
                     folder: Path, messages: Messages) -> tuple[list[str], np.ndarray]:
    """``arkit`` of either engine: ``run(target_file, out, correspondence)`` runs
    ``deftransfer arkit`` into ``out``, reusing ``correspondence`` (None: making it);
    the target's file and a correspondence made are kept in ``folder``."""
    kept = folder / CORRESPONDENCE_NAME
    reuse = kept.is_file()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise unwritable(folder, err) from err
    path = folder / "target.obj"
    write_bytes_atomic(path, obj_bytes(target, target.V, "deftransfer add-on: target"))
    with _scratch_folder() as tmp:
        out = Path(tmp) / "out"
        run(path, out, kept if reuse else None)
        if reuse:
            messages.info(TEMPLATE_REUSED)
        else:
            write_bytes_atomic(kept, (out / CORRESPONDENCE_NAME).read_bytes())
        names, frames = npz_poses(out / "target.npz", target)
        return list(names), np.asarray(frames)  # read now: the folder goes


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
            if detail.startswith(("unrecognized arguments", "argument COMMAND: invalid choice")):
                detail += (f"; it is older than the add-on (deftransfer {__version__}): update "
                           "it (pip install -U deftransfer)")
            raise DeftransferError(f"{Path(self.executable).name} {args[0]} failed: {detail}")
        return done.stdout

    def correspond(self, source: Mesh, target: Mesh, markers: np.ndarray, folder: Path,
                   messages: Messages, settings: Settings | None = None) -> None:
        """Write ``folder/correspondence.npz`` (see :meth:`LibraryEngine.correspond`):
        ``settings`` as the CLI's flags."""
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise unwritable(folder, err) from err
        files = folder / "source.obj", folder / "target.obj", folder / "markers.yml"
        write_bytes_atomic(files[0], obj_bytes(source, source.V, "deftransfer add-on: source"))
        write_bytes_atomic(files[1], obj_bytes(target, target.V, "deftransfer add-on: target"))
        write_text_atomic(files[2], markers_yaml(markers, f"deftransfer add-on: "
                                                 f"{MARKERS_NAME}"))
        out = self._run(["correspond", *map(str, files), "--out", str(folder), "--no-html",
                         *flags_of(settings or Settings(), command="correspond")], messages)
        messages.info(out.strip().rsplit(";", 2)[0])

    def transfer(self, folder: Path, V_poses: np.ndarray, *, shapes: bool,
                 messages: Messages, constraints: Constraints | None = None) -> np.ndarray:
        """The target in every pose (see :meth:`LibraryEngine.transfer`): ``constraints``
        as the CLI's flags."""
        source, target = read_obj(folder / "source.obj"), read_obj(folder / "target.obj")
        with _scratch_folder() as tmp:
            poses = []
            for k, V in enumerate(V_poses):
                poses.append(Path(tmp) / f"pose-{k + 1:04d}.obj")
                write_bytes_atomic(poses[-1], obj_bytes(source, V))
            out = Path(tmp) / "out"
            self._run(["transfer", "--poses", *map(str, poses), "--correspondence",
                       str(folder / CORRESPONDENCE_NAME), "--format", "pc2", "--no-html",
                       "--out", str(out), *(["--shapes"] if shapes else []),
                       *flags_of(constraints or Constraints(), command="transfer")], messages)
            (cache,) = out.glob("*.pc2")
            _, frames = pc2_poses(cache, target)
            return np.asarray(frames)  # read now: the folder goes with the block


    def arkit(self, target: Mesh, markers: Path, folder: Path, *, names: str,
              messages: Messages) -> tuple[list[str], np.ndarray]:
        """The template's shapes on ``target`` (see :meth:`LibraryEngine.arkit`)."""

        def run(path: Path, out: Path, correspondence: Path | None) -> None:
            reuse = ["--correspondence", str(correspondence)] if correspondence else []
            self._run(["arkit", str(path), "--markers", str(markers), *reuse, "--out",
                       str(out), "--format", "npz", "--no-html", "--names", names], messages)

        return _template_shapes(run, target, folder, messages)


@contextlib.contextmanager
def _scratch_folder() -> Iterator[str]:
    """A temporary folder for the executable's poses and results, removed after."""
    try:
        scratch = tempfile.TemporaryDirectory(prefix="deftransfer-")
    except OSError as err:
        raise unwritable(Path(tempfile.gettempdir()), err) from err
    with scratch as tmp:
        yield tmp


def engine_for(choice: str, executable: str = "") -> LibraryEngine | ExecutableEngine:
    """The engine to use: ``choice`` ``"AUTO"`` (the library when it runs here, else
    the executable), ``"LIBRARY"`` or ``"EXECUTABLE"``; ``executable`` as set in the
    preferences ("" to look for one: :func:`find_executable`).

    Raises
    ------
    DeftransferError
        The engine asked for is not there (:func:`engine_status` says why).
    """
    status = engine_status(choice, executable)
    if status.engine == "LIBRARY":
        return LibraryEngine()
    if status.engine == "EXECUTABLE":
        return ExecutableEngine(status.executable)
    raise DeftransferError(status.text)
