"""What the library engine needs, installed into Blender's own Python in one step (the
add-on's Install button), and removed again; nothing of deftransfer here (the standard
library only, and bpy in :func:`blender_site_folder`), so it runs before the add-on can
import anything else, and outside Blender.

Blender's Python has NumPy but not SciPy (nor the rest of deftransfer's requirements,
:data:`REQUIREMENTS`). :func:`install` runs Blender's pip into a staging folder beside
the add-on's site folder (:data:`SITE_NAME`, in Blender's user scripts folder: per user
and per Blender version, no administrator rights needed), pinned to the NumPy that
Blender has (pip picks the releases whose wheels fit it and Blender's Python), removes
the NumPy it brought (Blender's own stays the one used), checks in a fresh Blender Python
that the lot imports beside Blender's NumPy, and only then moves the folder in, in one
rename: Blender never sees a half-installed SciPy. :func:`use_site` puts the folder on
``sys.path`` after Blender's own packages. Every failure is an :class:`InstallError`
of one line that says what failed and the command to run by hand.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

#: deftransfer's requirements but NumPy (Blender's own is used), as pyproject.toml has
#: them (tests/test_blender_addon.py checks that they agree).
REQUIREMENTS = (
    "scipy>=1.9",
    "pyyaml>=6",
    "tqdm>=4.60",
    "plotly>=5.10",
    "pymetis>=2025.2; sys_platform != 'win32'",
)
#: The module each requirement is imported as, for the check before moving the folder in.
IMPORTS = {"scipy": "scipy.sparse.linalg", "pyyaml": "yaml", "tqdm": "tqdm",
           "plotly": "plotly", "pymetis": "pymetis"}
#: The add-on's site folder, in Blender's user scripts folder.
SITE_NAME = "deftransfer-site-packages"
#: What pip may spend on one connection (seconds) and how often it tries again: no
#: network fails in seconds, not minutes.
PIP_TIMEOUT, PIP_RETRIES = 15, 1
#: The distributions Blender has already, dropped from the staging folder.
BLENDER_HAS = ("numpy",)


class InstallError(Exception):
    """An install or an uninstall that failed: one line, the fix included."""


@dataclasses.dataclass
class Progress:
    """What an install running in a thread has reached, for the add-on's panel: the
    last line pip printed that says what it does, and how many such lines so far."""

    running: bool = False
    line: str = ""
    steps: int = 0
    result: str = ""
    failed: bool = False

    def saw(self, line: str) -> None:
        line = line.strip()
        if line.startswith(("Collecting", "Downloading", "Using cached", "Processing",
                            "Installing")):
            self.line, self.steps = line[:90], self.steps + 1


#: The install this session (one at a time), read by the add-on's panel.
progress = Progress()


def site_folder(user_scripts: str | os.PathLike) -> Path:
    """The add-on's site folder in Blender's user scripts folder ``user_scripts``."""
    return Path(user_scripts) / SITE_NAME


def blender_site_folder() -> Path:
    """The add-on's site folder of the Blender running here (the one function here that
    needs bpy, and imports it)."""
    import bpy

    return site_folder(bpy.utils.user_resource("SCRIPTS"))


#: A staging folder older than this (seconds) is an install that Blender's end cut short.
STALE_STAGING = 24 * 3600


def use_site(folder: Path) -> bool:
    """Put ``folder`` on ``sys.path`` (after Blender's own packages) if it is there;
    removes what an earlier uninstall could not (files Windows held) and the staging
    folders of installs cut short (Blender quit while pip ran). True if added."""
    now = time.time()
    for leftover in folder.parent.glob(f".{SITE_NAME}-*"):
        old = leftover.name.startswith(f".{SITE_NAME}-old-")
        try:
            stale = now - leftover.stat().st_mtime > STALE_STAGING
        except OSError:
            continue
        if old or stale:
            shutil.rmtree(leftover, ignore_errors=True)
    if not folder.is_dir():
        return False
    if str(folder) not in sys.path:
        sys.path.append(str(folder))
    importlib.invalidate_caches()
    return True


def shell_command(args: list[str]) -> str:
    """``args`` as one line to paste into a terminal (cmd.exe's quoting on Windows)."""
    if os.name == "nt":
        return subprocess.list2cmdline(args)
    import shlex

    return shlex.join(args)


def requirements_here(platform: str = sys.platform) -> list[str]:
    """:data:`REQUIREMENTS` for ``platform``: their markers (``sys_platform`` only) decided
    here, so that the command to run by hand needs no quoting beyond the specifiers'."""
    out = []
    for requirement in REQUIREMENTS:
        spec, _, marker = (part.strip() for part in requirement.partition(";"))
        if marker:
            found = re.fullmatch(r"sys_platform\s*(==|!=)\s*'([^']*)'", marker)
            if found is None:
                raise ValueError(f"{requirement}: a marker this module does not decide")
            if (platform == found[2]) != (found[1] == "=="):
                continue
        out.append(spec)
    return out


def blender_python() -> str:
    """The executable of the Python running here. Not simply ``sys.executable``: in a
    Blender built on the system's Python (Linux distributions' packages) that is
    whatever ``python3.11`` comes first on PATH, maybe another Python; the one in
    ``sys.prefix`` is this one (Blender's bundled Python, a venv's, the system's)."""
    version = f"{sys.version_info[0]}.{sys.version_info[1]}"
    prefix = Path(sys.prefix)
    candidates = ([prefix / "python.exe", prefix / "bin" / "python.exe"] if os.name == "nt"
                  else [prefix / "bin" / f"python{version}", prefix / "bin" / "python3"])
    for path in candidates:
        if path.is_file():
            return str(path)
    return sys.executable


def pip_args(python: str, target: Path, numpy_version: str) -> list[str]:
    """The pip command that installs :data:`REQUIREMENTS` into ``target``, pinned to
    ``numpy_version`` (Blender's)."""
    # --no-compile: Python compiles what is imported, when it is (the install takes half
    # the time: 22 s instead of 43 s here, SciPy's 1,600 modules not compiled up front).
    # -I: nothing of the environment (PYTHONPATH, the user's site); -u: pip's lines as it
    # prints them (the panel shows them), not when its buffer fills.
    return [python, "-I", "-u", "-m", "pip", "install", "--target", str(target), "--no-input",
            "--disable-pip-version-check", "--no-warn-script-location", "--no-compile",
            "--progress-bar", "off", "--timeout", str(PIP_TIMEOUT), "--retries",
            str(PIP_RETRIES), *requirements_here(), f"numpy=={numpy_version}"]


def installed(folder: Path) -> dict[str, str]:
    """The distributions in ``folder``: normalised name -> version."""
    out = {}
    for info in sorted(folder.glob("*.dist-info")):
        name, _, version = info.name[:-len(".dist-info")].partition("-")
        out[re.sub(r"[-_.]+", "-", name).lower()] = version
    return out


_NETWORK = ("Failed to establish a new connection", "Temporary failure in name resolution",
            "Name or service not known", "nodename nor servname", "Network is unreachable",
            "Connection refused", "ConnectTimeout", "Read timed out", "ProxyError",
            "SSLError", "getaddrinfo failed", "No route to host", "Could not fetch URL")
_BLOCKED = ("Permission denied", "[Errno 13]", "Read-only file system", "[Errno 30]",
            "Access is denied", "[WinError 5]")
_CONFLICT = ("ResolutionImpossible", "conflicting dependencies", "No matching distribution",
             "Could not find a version that satisfies")


def failure(output: str, numpy_version: str, python_version: str) -> str:
    """What went wrong, in a few words, from pip's ``output``."""
    lines = [ln.strip() for ln in output.splitlines() if ln.strip()]
    if any(p in output for p in _NETWORK):
        return "pip could not reach the package index (no network, or a proxy in the way)"
    if "No module named pip" in output:
        return "Blender's Python has no pip (run it with -m ensurepip first)"
    if any(p in output for p in _BLOCKED):
        detail = next((ln for ln in lines if any(p in ln for p in _BLOCKED)), "")
        return f"the site folder cannot be written ({detail[-120:]})"
    if "No space left on device" in output or "[Errno 28]" in output:
        return "the disk is full"
    if any(p in output for p in _CONFLICT):
        wanted = next((ln for ln in lines if "requirement" in ln or "distribution" in ln),
                      lines[-1] if lines else "")
        return (f"no release fits Blender's NumPy {numpy_version} and Python "
                f"{python_version} ({wanted[-140:]})")
    errors = [ln for ln in lines if ln.startswith("ERROR")] or lines or ["no output"]
    return f"pip failed ({errors[-1][-160:]})"


def _by_hand(python: str, folder: Path, numpy_version: str) -> str:
    return f"run by hand: {shell_command(pip_args(python, folder, numpy_version))}"


def _run(args: list[str], on_line: Callable[[str], None]) -> tuple[int, str]:
    """Run ``args``, each line of its output to ``on_line``; -> exit code, the output."""
    env = {**os.environ, "PYTHONNOUSERSITE": "1", "PIP_NO_INPUT": "1"}
    with subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          encoding="utf-8", errors="replace", env=env) as proc:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            on_line(line)
    return proc.returncode, "".join(lines)


def _import_check(python: str, staging: Path) -> str:
    """'' if what ``staging`` holds imports in a fresh Python beside its NumPy, else the
    last line of the error."""
    have = installed(staging)
    modules = [module for name, module in IMPORTS.items() if name in have]
    code = ("import sys; sys.path.append(sys.argv[1]); import importlib; "
            "[importlib.import_module(m) for m in sys.argv[2:]]")
    done = subprocess.run([python, "-I", "-c", code, str(staging), *modules],
                          capture_output=True, text=True, encoding="utf-8", errors="replace",
                          check=False)
    if done.returncode == 0:
        return ""
    return (done.stderr.strip().splitlines() or ["?"])[-1][-160:]


def _drop_blenders(staging: Path) -> None:
    """Remove what Blender has already (its NumPy) from ``staging``."""
    for name in BLENDER_HAS:
        for path in [*staging.glob(f"{name}-*.dist-info"), staging / name,
                     staging / f"{name}.libs", *staging.glob(f"{name}*.data")]:
            shutil.rmtree(path, ignore_errors=True)
    shutil.rmtree(staging / "bin", ignore_errors=True)  # console scripts: not needed here


def _aside(folder: Path) -> Path:
    return folder.with_name(f".{SITE_NAME}-old-{os.getpid()}-{time.monotonic_ns()}")


def install(folder: Path, *, python: str | None = None, numpy_version: str | None = None,
            on_line: Callable[[str], None] = lambda line: None) -> str:
    """Install :data:`REQUIREMENTS` into ``folder`` (replacing what is there) by the pip of
    ``python`` (default: :func:`blender_python`), pinned to ``numpy_version`` (default:
    this Python's NumPy); returns the one line that says what was installed and how long
    it took.

    Raises
    ------
    InstallError
        pip failed (no network, no release that fits, a folder that cannot be written),
        or what it installed does not import; nothing of it is left behind.
    """
    if numpy_version is None:
        import numpy

        numpy_version = numpy.__version__
    python = python or blender_python()
    python_version = ".".join(map(str, sys.version_info[:2]))
    start = time.perf_counter()
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{SITE_NAME}-", dir=folder.parent))
    except OSError as err:
        raise InstallError(f"cannot write {folder.parent} ({err.strerror or err}); make it "
                           f"writable, or {_by_hand(python, folder, numpy_version)}") from err
    try:
        try:
            code, output = _run(pip_args(python, staging, numpy_version), on_line)
        except OSError as err:
            code, output = 1, f"{python}: {err.strerror or err}"
        if code != 0:
            raise InstallError(f"installing SciPy failed: "
                               f"{failure(output, numpy_version, python_version)}; "
                               f"{_by_hand(python, folder, numpy_version)}")
        _drop_blenders(staging)
        problem = _import_check(python, staging)
        if problem:
            raise InstallError(f"SciPy was installed but does not import beside Blender's "
                               f"NumPy {numpy_version} ({problem}); "
                               f"{_by_hand(python, folder, numpy_version)}")
        versions = installed(staging)
        _move_in(staging, folder, python, numpy_version)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    seconds = time.perf_counter() - start
    named = [re.split(r"[<>=;! ]", r, maxsplit=1)[0] for r in REQUIREMENTS]
    listed = ", ".join(f"{name} {versions[name]}" for name in named if name in versions)
    more = len(versions) - sum(name in versions for name in named)
    restart = ("; restart Blender to use them (the SciPy it loaded already stays until then)"
               if "scipy" in sys.modules else "")
    return (f"{listed}{f' and {more} packages they need' if more else ''} installed into "
            f"{folder} in {seconds:.0f} s{restart}")


def _move_in(staging: Path, folder: Path, python: str, numpy_version: str) -> None:
    """``staging`` becomes ``folder`` in one rename (an older ``folder`` moved aside
    first, and back if the rename fails)."""
    old = _aside(folder) if folder.exists() else None
    try:
        if old is not None:
            os.replace(folder, old)
        os.replace(staging, folder)
    except OSError as err:
        if old is not None and not folder.exists():
            os.replace(old, folder)
        raise InstallError(f"cannot move the new packages into {folder} "
                           f"({err.strerror or err}); close what uses them, or "
                           f"{_by_hand(python, folder, numpy_version)}") from err
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)  # Windows may hold files: use_site ends it


def uninstall(folder: Path) -> str:
    """Remove ``folder`` (taken off ``sys.path``); returns the one line to report.

    Raises
    ------
    InstallError
        It cannot be moved away (the message says how to remove it by hand).
    """
    if not folder.is_dir():
        return f"nothing to uninstall: {folder} is not there"
    if str(folder) in sys.path:
        sys.path.remove(str(folder))
    trash = _aside(folder)
    try:
        os.replace(folder, trash)
    except OSError as err:
        raise InstallError(f"cannot remove {folder} ({err.strerror or err}); quit Blender "
                           "and delete that folder") from err
    shutil.rmtree(trash, ignore_errors=True)  # what Windows holds goes at the next start
    loaded = "scipy" in sys.modules
    return (f"removed {folder}" + ("; SciPy stays loaded until Blender restarts" if loaded
                                   else ""))
