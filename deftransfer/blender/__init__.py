"""deftransfer inside Blender: an add-on (legacy add-on form, Blender 4.2 LTS to 5.x).

A panel in the 3D view's sidebar (N > deftransfer) holds the source and the target
mesh objects and the marker pairs; operators transfer the source's shape keys onto
the target as shape keys, and its animation as a PC2 point cache played by a Mesh
Cache modifier. Coordinates are mesh-local: object transforms are not applied.

This package runs only inside Blender (its modules import ``bpy``); no other module of
deftransfer imports it, but :mod:`.packaging` (no ``bpy``), with which ``deftransfer
blender --out DIR`` writes the installable zip, whose ``vendor/`` folder holds a copy
of the deftransfer package for a Blender that has no deftransfer of its own. The
modules import the library by its absolute name for that reason. The computing is done
by :mod:`.engine`: the library in Blender's Python when it can run there (SciPy, which the
add-on's Install button puts there: :mod:`.install`), else a ``deftransfer`` executable
(found on PATH, in venvs, pipx's and uv's folders, or set in the add-on's preferences).

In scripts (``bpy`` module or ``blender --background``)::

    import deftransfer.blender
    deftransfer.blender.register()
    bpy.ops.deftransfer.load_markers(filepath="markers.yml")
    bpy.ops.deftransfer.transfer_shape_keys()
"""

bl_info = {
    "name": "deftransfer",
    "author": "deftransfer",
    "version": (0, 1, 0),
    "blender": (4, 2, 0),
    "location": "3D View > Sidebar > deftransfer",
    "description": "Deformation transfer (Sumner & Popovic 2004): pick marker pairs, "
                   "transfer shape keys and animation from one mesh to another",
    "category": "Animation",
}


def _library_on_path() -> None:
    """Use the zip's copy of deftransfer when Blender's Python has none of its own."""
    import importlib.util
    import sys
    from pathlib import Path

    vendor = Path(__file__).resolve().parent / "vendor"
    if importlib.util.find_spec("deftransfer") is None and vendor.is_dir():
        sys.path.append(str(vendor))


_library_on_path()


def register() -> None:
    from . import install

    # What the Install button put into Blender's Python (SciPy ...), before anything
    # asks whether the library engine runs.
    install.use_site(install.blender_site_folder())
    from . import operators, props, ui

    props.register()
    operators.register()
    ui.register()


def unregister() -> None:
    from . import operators, props, ui

    ui.unregister()
    operators.unregister()
    props.unregister()
