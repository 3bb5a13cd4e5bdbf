"""A glTF 2.0 asset as read: its JSON document and its buffers' bytes, from a ``.glb``
(the binary chunk) or a ``.gltf`` (JSON, with ``.bin`` files beside it or ``data:``
URIs), and the extensions it needs checked.

Buffers are read only from the asset's own folder: a URI that is absolute, leaves the
folder (``../``) or names a scheme (``https:``, ``file:``) is refused, naming it;
nothing is ever fetched. Images are never read (deftransfer reads geometry), but their
URIs obey the same rule, so a result written beside the asset cannot point elsewhere.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import importlib.util
import json
import os
import re
import struct
import urllib.parse
from pathlib import Path

from ...errors import DeftransferError, PoseError, quoted
from ..input_files import read_bytes

MAGIC = b"glTF"
JSON_CHUNK, BIN_CHUNK = 0x4E4F534A, 0x004E4942

#: Extensions that change geometry and are decoded here: name -> (the optional extra
#: that decodes it or None, the module that extra installs, a converter to do without).
GEOMETRY_EXTENSIONS = {
    "KHR_mesh_quantization": (None, None, ""),
    "KHR_draco_mesh_compression": (
        "draco", "DracoPy", "or save it uncompressed (Blender: import it, then export "
        "glTF 2.0 with Compression off)"),
    "EXT_meshopt_compression": (
        "meshopt", "meshopt", "or save it uncompressed (gltfpack -i IN -o OUT -noq)"),
}

#: Extensions that change no vertex position or triangle, ignored when required:
#: materials, textures, lights, metadata.
_HARMLESS = re.compile(r"^(KHR_materials_\w+|KHR_texture_\w+|EXT_texture_\w+|MSFT_texture_dds|"
                       r"KHR_lights_punctual|EXT_lights_\w+|KHR_xmp(_json_ld)?|"
                       r"KHR_node_visibility|KHR_animation_pointer)$")

#: Extensions that change geometry and are refused by name (no decoder here).
_REFUSED = {"EXT_mesh_gpu_instancing": "draws its meshes many times (GPU instancing); "
            "realise the instances first (npx gltf-transform uninstance IN OUT)",
            "KHR_meshopt_compression": "is compressed with KHR_meshopt_compression; save it "
            "uncompressed (gltfpack -i IN -o OUT -noq)"}


@dataclasses.dataclass(frozen=True, eq=False)
class GltfAsset:
    """A glTF document and the bytes of its buffers.

    Attributes
    ----------
    path : Path
        The ``.glb`` or ``.gltf`` file.
    doc : dict
        Its JSON document.
    buffers : tuple of bytes or None
        Every buffer's bytes, in document order (None: a buffer that holds no data,
        the fallback of a meshopt-compressed view).
    sha256 : str
        Hash of the file (not its buffers' files).
    binary : bool
        True for a glb.
    error : type
        The error kind raised for problems of this asset (MeshError, PoseError).
    decoded : dict
        Buffer views decoded from a compression extension, by index (filled as read).
    """

    path: Path
    doc: dict
    buffers: tuple[bytes | None, ...]
    sha256: str
    binary: bool
    error: type[DeftransferError] = PoseError
    decoded: dict = dataclasses.field(default_factory=dict, repr=False)

    @property
    def external(self) -> bool:
        """True if a buffer lives outside the file (a URI other than ``data:``)."""
        return any(isinstance(b, dict) and "uri" in b and not str(b["uri"]).startswith("data:")
                   for b in self.doc.get("buffers", []))


def glb_chunks(data: bytes, path: Path,
               error: type[DeftransferError] = PoseError) -> tuple[dict, bytes]:
    """The JSON document and the binary chunk of the glb file ``data`` (read from ``path``).

    Raises
    ------
    PoseError
        (or ``error``) Not a glb, another glTF version, invalid JSON, or truncated.
    """
    if len(data) < 20 or data[:4] != MAGIC:
        raise error(f"{path}: not a binary glTF file (.glb); export it as glb")
    version, total = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise error(f"{path}: glTF version {version}; deftransfer reads glTF 2.0")
    doc, binary, at = None, b"", 12
    while at + 8 <= min(total, len(data)):
        size, kind = struct.unpack_from("<II", data, at)
        body = data[at + 8 : at + 8 + size]
        if len(body) != size:
            break
        if kind == JSON_CHUNK and doc is None:
            try:
                doc = json.loads(body)
            except (ValueError, UnicodeDecodeError) as err:
                raise error(f"{path}: its JSON chunk is not valid JSON ({err})") from err
        elif kind == BIN_CHUNK and not binary:
            binary = body
        at += 8 + size
    if not isinstance(doc, dict) or total > len(data):
        raise error(f"{path}: truncated or damaged glb; export it again")
    return doc, binary


def _json_document(data: bytes, path: Path, error: type[DeftransferError]) -> dict:
    """The document of a ``.gltf`` file (UTF-8, with or without a byte-order mark)."""
    try:
        doc = json.loads(data.decode("utf-8-sig"))
    except (ValueError, UnicodeDecodeError) as err:
        raise error(f"{path}: not a glTF file (neither glb nor glTF JSON: {err}); export "
                    "it as glTF 2.0 (.glb or .gltf)") from err
    if not isinstance(doc, dict) or not isinstance(doc.get("asset"), dict):
        raise error(f"{path}: JSON without a glTF 'asset' entry; export it as glTF 2.0")
    version = str(doc["asset"].get("version", ""))
    if not version.startswith("2."):
        raise error(f"{path}: glTF version {quoted(version)}; deftransfer reads glTF 2.0")
    return doc


def read_asset(path: str | os.PathLike, error: type[DeftransferError] = PoseError,
               kind: str = "glb") -> GltfAsset:
    """The :class:`GltfAsset` of a ``.glb`` or ``.gltf`` file (by its first bytes).

    Raises
    ------
    PoseError
        (or ``error``) Not glTF 2.0, damaged or truncated, a buffer missing, short or
        outside the asset's folder, an image URI outside it, or an extension needed that
        is not decoded here (named, with the extra to install or a converter).
    """
    path = Path(path)
    data = read_bytes(path, error, kind)
    binary = data[:4] == MAGIC or path.suffix.lower() == ".glb"
    if binary:
        doc, chunk = glb_chunks(data, path, error)
    else:
        doc, chunk = _json_document(data, path, error), b""
    check_extensions(doc, path, error)
    entries = doc.get("buffers", [])
    if not isinstance(entries, list):
        raise error(f"{path}: its 'buffers' is not a list; export it again")
    buffers = tuple(_buffer(entry, i, path, chunk if binary else None, error)
                    for i, entry in enumerate(entries))
    for i, image in enumerate(doc.get("images", []) if isinstance(doc.get("images"), list)
                              else []):
        if isinstance(image, dict) and isinstance(image.get("uri"), str):
            _local_file(image["uri"], f"image {i}", path, error)
    return GltfAsset(path=path, doc=doc, buffers=buffers, sha256=hashlib.sha256(data).hexdigest(),
                     binary=binary, error=error)


def extension_problem(name: str) -> str | None:
    """Why the extension ``name``, required by a file, stops it being read (None if
    deftransfer reads files that need it)."""
    if name in GEOMETRY_EXTENSIONS:
        extra, module, convert = GEOMETRY_EXTENSIONS[name]
        if module is None or importlib.util.find_spec(module) is not None:
            return None
        return (f"is compressed with {name}; install the decoder: pip install "
                f"'deftransfer[{extra}]', {convert}")
    if _HARMLESS.match(name):
        return None
    if name in _REFUSED:
        return _REFUSED[name]
    return (f"needs the glTF extension {name}, which deftransfer does not read; export it "
            "without that extension")


def check_extensions(doc: dict, path: Path, error: type[DeftransferError]) -> None:
    """Refuse a document that needs an extension deftransfer cannot read, or uses a
    geometry extension whose decoder is not installed (by name)."""
    required = doc.get("extensionsRequired") or []
    used = doc.get("extensionsUsed") or []
    if not isinstance(required, list) or not isinstance(used, list):
        raise error(f"{path}: its extensionsRequired/extensionsUsed are not lists")
    names = [str(n) for n in required] + [
        str(n) for n in used if n in GEOMETRY_EXTENSIONS or n in _REFUSED]
    for name in dict.fromkeys(names):
        problem = extension_problem(name)
        if problem is not None:
            raise error(f"{path}: {problem}")


#: A URI scheme ("https:", "file:", "C:" of a Windows path is absolute too).
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


def _data_uri(uri: str, what: str, path: Path, error: type[DeftransferError]) -> bytes:
    head, sep, payload = uri.partition(",")
    if not sep:
        raise error(f"{path}: {what}'s data URI has no ',' before its data; export it again")
    try:
        if head.endswith(";base64"):
            return base64.b64decode(payload, validate=False)
        return urllib.parse.unquote_to_bytes(payload)
    except (ValueError, TypeError) as err:
        raise error(f"{path}: {what}'s data URI is not valid base64 ({err}); export it "
                    "again") from err


def _local_file(uri: str, what: str, path: Path, error: type[DeftransferError]) -> Path | None:
    """The file a relative URI names in the asset's folder (None for a ``data:`` URI);
    a URL, an absolute path or one leaving the folder is refused."""
    if uri.startswith("data:"):
        return None
    relative = urllib.parse.unquote(uri)
    if _SCHEME.match(uri) or relative.startswith(("/", "\\")) or os.path.isabs(relative):
        raise error(f"{path}: {what}'s URI {quoted(uri)} is a URL or an absolute path; "
                    "deftransfer reads only files in the asset's folder and never fetches: "
                    "put the file beside the asset and give its relative name")
    folder = path.parent.resolve()
    target = (folder / relative).resolve()
    if target != folder and folder not in target.parents:
        raise error(f"{path}: {what}'s URI {quoted(uri)} leaves the asset's folder; "
                    "deftransfer reads only files in it: move the file beside the asset")
    return target


def _buffer(entry: object, i: int, path: Path, chunk: bytes | None,
            error: type[DeftransferError]) -> bytes | None:
    """Buffer ``i``'s bytes: the glb's binary chunk, a data URI's or a file's."""
    if not isinstance(entry, dict):
        raise error(f"{path}: buffer {i} is not an object; export it again")
    length = entry.get("byteLength")
    if not isinstance(length, int) or length < 0:
        raise error(f"{path}: buffer {i} has no valid byteLength ({quoted(length)}); "
                    "export it again")
    uri = entry.get("uri")
    if uri is None:
        if chunk is not None and i == 0:
            data = chunk
        elif (entry.get("extensions") or {}).get("EXT_meshopt_compression", {}).get("fallback"):
            return None
        else:
            raise error(f"{path}: buffer {i} has no data (no URI, and only a glb's first "
                        "buffer may be its binary chunk); export it again")
        where = "the glb's binary chunk"
    elif not isinstance(uri, str):
        raise error(f"{path}: buffer {i}'s URI is not text ({quoted(uri)})")
    else:
        file = _local_file(uri, f"buffer {i}", path, error)
        if file is None:
            data = _data_uri(uri, f"buffer {i}", path, error)
            where = "its data URI"
        else:
            if not file.is_file():
                raise error(f"{path}: buffer {i}'s file {quoted(uri)} is missing (looked for "
                            f"{file}); copy it beside the asset, or export one .glb")
            data = read_bytes(file, error, "mesh")
            where = f"its file {quoted(uri)}"
    if len(data) < length:
        raise error(f"{path}: buffer {i} holds {len(data)} bytes in {where}, its byteLength "
                    f"says {length}: the data is truncated; export it again")
    return data[:length]
