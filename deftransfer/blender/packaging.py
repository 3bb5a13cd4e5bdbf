"""The Blender add-on's installable zip (``deftransfer blender --out DIR``).

The zip holds one folder, :data:`ADDON_NAME`: the add-on (the modules of
:mod:`deftransfer.blender` but this one, which imports nothing of Blender's: the
``deftransfer blender`` command uses it outside Blender) and, in ``vendor/``, this
version of the deftransfer package's Python files. Blender's own Python lacks SciPy,
so the vendored copy serves the file formats (NumPy only) while a ``deftransfer``
executable computes; a deftransfer installed into Blender's Python is used instead of
the copy. The archive is deterministic: the same package gives the same bytes.

:func:`run_blender_addon` is the command: like the add-on, a front end of the library
(it uses the commands' report and the output transaction; no command imports it).
"""

from __future__ import annotations

import io
import os
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from deftransfer.commands.report import Report

#: The add-on's module name in Blender (the zip's one folder).
ADDON_NAME = "deftransfer_blender"
ZIP_NAME = f"{ADDON_NAME}.zip"
_COMMENT = b"deftransfer Blender add-on"
_PACKAGE = Path(__file__).resolve().parent.parent
_EPOCH = (1980, 1, 1, 0, 0, 0)


def _entries() -> Iterator[tuple[str, Path]]:
    for path in sorted((_PACKAGE / "blender").glob("*.py")):
        if path.name != Path(__file__).name:
            yield f"{ADDON_NAME}/{path.name}", path
    for path in sorted(_PACKAGE.rglob("*.py")):
        rel = path.relative_to(_PACKAGE)
        if rel.parts[0] != "blender" and "__pycache__" not in rel.parts:
            yield f"{ADDON_NAME}/vendor/deftransfer/{rel.as_posix()}", path


def addon_zip_bytes() -> bytes:
    """The installable zip of the add-on (see the module notes)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, path in _entries():
            info = zipfile.ZipInfo(name, _EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, path.read_bytes())
        archive.comment = _COMMENT
    return buffer.getvalue()


def is_addon_zip(path: Path) -> bool:
    """True if ``path`` is a zip this module wrote (an earlier version may be replaced)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return archive.comment == _COMMENT
    except (OSError, zipfile.BadZipFile):
        return False


def run_blender_addon(out_dir: str | os.PathLike) -> Report:
    """``deftransfer blender``: write ``out_dir/deftransfer_blender.zip``, the add-on to
    install in Blender (Edit > Preferences > Add-ons > Install from Disk). It replaces
    only an add-on zip this command wrote."""
    from deftransfer.commands.report import Report, finish_interrupted
    from deftransfer.output import Staging

    out_dir = Path(out_dir)
    report = Report(out_dir=out_dir)
    report.notes += finish_interrupted(out_dir)
    with Staging() as stage:
        stage.add(out_dir / ZIP_NAME, addon_zip_bytes(), replaces=is_addon_zip)
        report.files = stage.commit()
    return report
