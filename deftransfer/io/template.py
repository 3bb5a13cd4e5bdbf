"""The bundled template head (``deftransfer/template/``): its neutral, shapes and landmarks.

The ICT FaceKit's whole neutral head (MIT, USC Institute for Creative Technologies; the
folder's ``LICENSE``) with its expression shapes, built by ``scripts/make_template.py``:
``neutral.obj.xz`` (the head's OBJ file as shipped, xz-compressed: 452 KB for 2.56 MB,
read in 35 ms; + its ``.mtl``), ``shapes.npz`` (sparse float32 offsets: ``<name>.index``,
``<name>.offset``) and ``template.json`` (shape order, derived shapes, the 68 iBUG landmarks
and their names, the credit). Read with :func:`read_template`.
"""

from __future__ import annotations

import dataclasses
import json
import lzma
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import MeshError
from ..mesh import Mesh
from .obj import read_obj

#: The templates the package ships: name -> folder in the package.
TEMPLATES = {"arkit": "template"}
#: A template's neutral head in its folder: its OBJ file, xz-compressed (the mesh read from
#: it is named ``neutral.obj``).
NEUTRAL = "neutral.obj.xz"


@dataclasses.dataclass(frozen=True, eq=False)
class Template:
    """A template head: the neutral mesh, its shapes as offsets, its named landmarks.

    Attributes
    ----------
    mesh : Mesh
        The neutral head (parts, materials and texture coordinates as the file has them).
    offsets : dict of str to (n, 3) float64 array
        Each shape (ICT names) as offsets from ``mesh.V``.
    derived : dict of str to str
        Shapes that are not the model's own -> how they were made ("mirrored from ...").
    landmarks : (68,) int64 array
        The landmarks' vertices, iBUG 68-point order.
    landmark_names : tuple of str
        Their names, sides the character's own.
    meta : dict
        ``template.json`` as read (credit, mirror residuals...).
    folder : Path
        Where the files are.
    """

    mesh: Mesh
    offsets: dict[str, np.ndarray]
    derived: dict[str, str]
    landmarks: np.ndarray
    landmark_names: tuple[str, ...]
    meta: dict
    folder: Path

    @property
    def credit(self) -> str:
        """One line of credit for the template's makers."""
        return str(self.meta["credit"])


def template_folder(name: str = "arkit") -> Path:
    """The package folder of the template ``name``.

    Raises
    ------
    MeshError
        An unknown template name.
    """
    if name not in TEMPLATES:
        raise MeshError(f"unknown template {name!r}; the package has: {', '.join(TEMPLATES)}")
    return Path(str(resources.files("deftransfer") / TEMPLATES[name]))


def read_template(name: str = "arkit") -> Template:
    """Read the bundled template ``name`` (its neutral head, shapes and landmarks).

    Returns
    -------
    Template

    Raises
    ------
    MeshError
        An unknown template, or its files missing or inconsistent (a broken install).

    Examples
    --------
    >>> t = read_template()
    >>> t.mesh.V.shape, len(t.landmarks), t.offsets["jawOpen"].shape
    ((26719, 3), 68, (26719, 3))
    """
    folder = template_folder(name)
    try:
        meta = json.loads((folder / "template.json").read_text(encoding="utf-8"))
        data = lzma.decompress((folder / NEUTRAL).read_bytes())
        mesh = read_obj(folder / NEUTRAL.removesuffix(".xz"), data=data)
        with np.load(folder / "shapes.npz") as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError, lzma.LZMAError) as err:
        raise MeshError(f"{folder}: the {name} template is unreadable ({err}); "
                        "reinstall deftransfer") from err
    n = len(mesh.V)
    offsets = {}
    for shape in meta["shapes"]:
        index, offset = arrays.get(f"{shape}.index"), arrays.get(f"{shape}.offset")
        if index is None or offset is None or len(index) != len(offset) or (
                len(index) and (index.min() < 0 or index.max() >= n)):
            raise MeshError(f"{folder / 'shapes.npz'}: shape {shape!r} is missing or out of "
                            f"range of the neutral's {n} vertices; reinstall deftransfer")
        D = np.zeros((n, 3))
        D[index.astype(np.int64)] = offset
        offsets[shape] = D
    landmarks = np.asarray(meta["landmarks"], np.int64)
    return Template(mesh=mesh, offsets=offsets, derived=dict(meta.get("derived", {})),
                    landmarks=landmarks, landmark_names=tuple(meta["landmark_names"]),
                    meta=meta, folder=folder)
