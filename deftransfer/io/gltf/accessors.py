"""glTF accessors as float64 arrays: strided views, normalized and integer components
(``KHR_mesh_quantization``), sparse accessors, and views or primitives compressed with
``EXT_meshopt_compression`` or ``KHR_draco_mesh_compression`` (through the optional
``meshopt`` and ``draco`` extras).

An accessor is read as zeros only where glTF says its data is zeros: a sparse accessor
without a bufferView (the sparse values then replace some of them), or a morph target's
delta without one (no vertex moves). Every other accessor without data is refused: its
data is compressed, or the file is damaged.
"""

from __future__ import annotations

import importlib

import numpy as np

from ...errors import quoted
from .asset import GEOMETRY_EXTENSIONS, GltfAsset

COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
DTYPES = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
#: The largest value of each integer component: a normalized integer c stands for
#: c / max (signed ones clamped at -1), glTF 2.0 section 3.11.
NORMALIZED_MAX = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
DRACO = "KHR_draco_mesh_compression"
MESHOPT = "EXT_meshopt_compression"


def _decoder(asset: GltfAsset, extension: str):
    """The module that decodes ``extension`` (its optional extra), or the error naming it."""
    extra, module, convert = GEOMETRY_EXTENSIONS[extension]
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise asset.error(f"{asset.path}: is compressed with {extension}; install the "
                          f"decoder: pip install 'deftransfer[{extra}]', {convert}") from err


def _meshopt_view(asset: GltfAsset, index: int, ext: dict) -> bytes:
    """A view compressed with EXT_meshopt_compression, decoded (once)."""
    if index in asset.decoded:
        return asset.decoded[index]
    meshopt = _decoder(asset, MESHOPT)
    try:
        source = asset.buffers[int(ext["buffer"])]
        start, length = int(ext.get("byteOffset", 0)), int(ext["byteLength"])
        count, stride = int(ext["count"]), int(ext["byteStride"])
        if source is None or start + length > len(source):
            raise ValueError(f"its compressed bytes are not in buffer {ext['buffer']}")
        out = meshopt.decode_gltf_buffer(bytes(source[start : start + length]), count, stride,
                                         str(ext["mode"]), str(ext.get("filter", "NONE")))
        data = np.ascontiguousarray(out).tobytes()
        if len(data) != count * stride:
            raise ValueError(f"decoded {len(data)} bytes, expected {count * stride}")
    except (KeyError, IndexError, TypeError, ValueError, RuntimeError) as err:
        raise asset.error(f"{asset.path}: bufferView {index} cannot be decoded from "
                          f"{MESHOPT} ({err}); export it again") from err
    asset.decoded[index] = data
    return data


def view_bytes(asset: GltfAsset, index: int) -> tuple[bytes, int, int, int]:
    """(bytes, start, length, byteStride or 0) of bufferView ``index``, decoded first
    if it is compressed."""
    view = asset.doc["bufferViews"][int(index)]
    ext = (view.get("extensions") or {}).get(MESHOPT)
    if ext is not None:
        data = _meshopt_view(asset, int(index), ext)
        return data, 0, len(data), int(ext["byteStride"])
    b = int(view.get("buffer", 0))
    data = asset.buffers[b]
    if data is None:
        raise ValueError(f"bufferView {index} reads buffer {b}, which holds no data")
    start, length = int(view.get("byteOffset", 0)), int(view["byteLength"])
    if start < 0 or length < 0 or start + length > len(data):
        raise ValueError(f"bufferView {index} ends at byte {start + length}, its buffer {b} "
                         f"holds {len(data)}")
    return data, start, length, int(view.get("byteStride", 0))


def _rows(asset: GltfAsset, view: int, offset: int, dtype: np.dtype, count: int,
          width: int, what: str) -> np.ndarray:
    """``count`` rows of ``width`` ``dtype`` values from a buffer view (strided or not)."""
    data, start, length, stride = view_bytes(asset, view)
    row = dtype.itemsize * width
    stride = stride or row
    if count == 0:
        return np.zeros((0, width), dtype)
    end = int(offset) + (count - 1) * stride + row
    if int(offset) < 0 or end > length:
        raise ValueError(f"{what} take {end} bytes of its bufferView {view}, which holds "
                         f"{length}")
    raw = np.frombuffer(data, np.uint8, count=end - int(offset), offset=start + int(offset))
    rows = np.lib.stride_tricks.as_strided(raw, (count, row), (stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, width)


def as_float(X: np.ndarray, component: int, normalized: bool) -> np.ndarray:
    """Stored components as float64: a normalized integer c as c / max (glTF 2.0)."""
    if normalized and component in NORMALIZED_MAX:
        out = X.astype(np.float64) / NORMALIZED_MAX[component]
        return np.maximum(out, -1.0) if component in (5120, 5122) else out
    return X.astype(np.float64)


def accessor(asset: GltfAsset, index: int, *, zeros: bool = False) -> np.ndarray:
    """Accessor ``index`` as a float64 (count, components) array.

    Normalized integers are dequantized exactly (c / 127, 255, 32767 or 65535), other
    integers kept as they are (``KHR_mesh_quantization``); a sparse accessor's values
    replace its base (its bufferView's data, else zeros). ``zeros=True`` reads an accessor
    without any data as zeros (a morph target that moves nothing).

    Raises
    ------
    MeshError or PoseError
        (``asset.error``) An accessor without data, one that overflows its view, an
        unknown type or a sparse index out of range; the message names the accessor.
    """
    try:
        acc = asset.doc["accessors"][int(index)]
        width = COMPONENTS[acc["type"]]
        component = int(acc["componentType"])
        dtype = np.dtype(DTYPES[component])
        count = int(acc["count"])
        if count < 0:
            raise ValueError(f"count {count}")
        sparse = acc.get("sparse")
        if "bufferView" in acc:
            X = _rows(asset, acc["bufferView"], acc.get("byteOffset", 0), dtype, count, width,
                      f"its {count} {acc['type']} elements")
            out = as_float(X, component, bool(acc.get("normalized")))
        elif sparse or zeros:
            out = np.zeros((count, width))
        else:
            raise ValueError("it holds no data (no bufferView; compressed data that was not "
                             "decoded, or a damaged file)")
        if sparse:
            k = int(sparse["count"])
            idx, val = sparse["indices"], sparse["values"]
            rows = _rows(asset, idx["bufferView"], idx.get("byteOffset", 0),
                         np.dtype(DTYPES[int(idx["componentType"])]), k, 1,
                         "its sparse indices")[:, 0].astype(np.int64)
            if k and (rows.min() < 0 or rows.max() >= count):
                raise ValueError(f"a sparse index {int(rows.max())} of {count} elements")
            values = _rows(asset, val["bufferView"], val.get("byteOffset", 0), dtype, k, width,
                           "its sparse values")
            out = out.copy() if not out.flags.writeable else out
            out[rows] = as_float(values, component, bool(acc.get("normalized")))
        return out
    except asset.error:
        raise
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as err:
        raise asset.error(f"{asset.path}: accessor {index} cannot be read ({err}); export the "
                          "file again") from err


def draco_primitive(asset: GltfAsset, prim: dict, k: int) -> dict[str, np.ndarray] | None:
    """The attributes (by semantic) and ``"indices"`` of a Draco-compressed primitive,
    decoded; None for a primitive without ``KHR_draco_mesh_compression``."""
    ext = (prim.get("extensions") or {}).get(DRACO)
    if ext is None:
        return None
    draco = _decoder(asset, DRACO)
    try:
        data, start, length, _ = view_bytes(asset, ext["bufferView"])
        mesh = draco.decode(bytes(data[start : start + length]))
        out: dict[str, np.ndarray] = {}
        for semantic, uid in ext.get("attributes", {}).items():
            found = mesh.get_attribute_by_unique_id(int(uid))
            if found is None and semantic == "POSITION":
                X = np.asarray(mesh.points)
            elif found is None:
                raise ValueError(f"its {semantic} (Draco attribute {uid}) is missing")
            else:
                X = np.asarray(found["data"])
            acc = asset.doc["accessors"][int(prim["attributes"][semantic])]
            X = X.reshape(len(X), -1)
            if X.dtype.kind in "iu":
                X = as_float(X, int(acc["componentType"]), bool(acc.get("normalized")))
            if len(X) != int(acc["count"]):
                raise ValueError(f"{semantic} decodes to {len(X)} elements, its accessor "
                                 f"says {acc['count']}")
            out[semantic] = X.astype(np.float64)
        faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), np.int64)
        out["indices"] = faces.reshape(-1, 1).astype(np.float64)
    except asset.error:
        raise
    except Exception as err:  # noqa: BLE001 - the decoder's own errors, wrapped
        raise asset.error(f"{asset.path}: primitive {k}'s {DRACO} data cannot be decoded "
                          f"({type(err).__name__}: {quoted(str(err))}); export it again") from err
    return out
