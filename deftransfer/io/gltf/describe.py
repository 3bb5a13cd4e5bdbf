"""What deftransfer reads of a glTF file besides its mesh, for ``deftransfer inspect``:
the container, its extensions, morph targets, animations, skins, and the meshes a
scene holds but that are left out."""

from __future__ import annotations

import os

from ...errors import MeshError, quoted
from .accessors import accessor
from .asset import read_asset
from .read import scene_mesh


def _listed(names: list[str], limit: int = 6) -> str:
    shown = ", ".join(quoted(n) for n in names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def _animations(asset) -> list[str]:
    """One phrase per animation: its name, what it moves, its keyframes and length."""
    out = []
    for i, anim in enumerate(asset.doc.get("animations", [])):
        paths = sorted({str(c.get("target", {}).get("path")) for c in anim.get("channels", [])})
        times = [accessor(asset, s["input"]) for s in anim.get("samplers", [])]
        frames = max((len(t) for t in times), default=0)
        length = max((float(t.max()) for t in times if len(t)), default=0.0)
        out.append(f"{quoted(anim.get('name') or f'animation {i}')} ({'/'.join(paths)}, "
                   f"{frames} keyframes over {length:.3g} s)")
    return out


def gltf_facts(path: str | os.PathLike, object: str | None = None) -> list[str]:
    """Phrases on what a glTF file holds beside the mesh :func:`~.read.read_gltf` reads:
    container and generator, axis and units, extensions, morph targets, animations
    (the frames a weights animation plays), skins and the meshes left out.

    Raises
    ------
    MeshError
        The file cannot be read (as :func:`~.read.read_gltf` says).
    """
    asset = read_asset(path, MeshError, "mesh")
    doc = asset.doc
    scene = scene_mesh(asset, object=object)
    kind = "glTF binary (.glb)" if asset.binary else "glTF JSON (.gltf)"
    files = [b.get("uri") for b in doc.get("buffers", []) if isinstance(b, dict)
             and isinstance(b.get("uri"), str) and not b["uri"].startswith("data:")]
    if files:
        kind += f" with its buffers in {_listed(files)}"
    generator = doc.get("asset", {}).get("generator")
    facts = [kind + (f", written by {quoted(generator)}" if generator else ""),
             "+Y up, metres (glTF's convention; read as stored, node transforms applied)"]
    used = [str(e) for e in doc.get("extensionsUsed") or []]
    if used:
        required = set(doc.get("extensionsRequired") or [])
        facts.append("extensions " + ", ".join(e + (" (required)" if e in required else "")
                                               for e in used))
    P = len(scene.deltas)
    if P:
        names = scene.names or [f"{asset.path.stem}-{k + 1:04d}" for k in range(P)]
        facts.append(f"{P} morph targets (poses: {_listed(names)})")
    else:
        facts.append("no morph targets")
    animations = _animations(asset)
    facts.append(f"animations {'; '.join(animations)}" if animations else "no animations")
    skins = [(p.name, p.skin) for p in scene.instances if p.skin is not None]
    for name, how in skins:
        facts.append(f"{quoted(name)} is skinned: {how}")
    compressed = sorted({e for p in scene.instances for e in p.compressed})
    if compressed:
        facts.append(f"decoded from {', '.join(compressed)}")
    if scene.left_out:
        facts.append(f"left out (no morph targets, beside meshes with them): "
                     f"{_listed(list(scene.left_out))}; --object NAME reads one of them")
    return facts

