"""The correspondence file (``correspondence.npz``): written by correspond, read by transfer.

An ``.npz`` archive of named arrays (:data:`ARRAYS`, and the target's polygon
layout as ``target_<name>``) plus ``meta``, a JSON text of what made it: the
inputs' paths and hashes, the settings and statistics. It is read within the input
limit of its kind (1 GiB, or ``DEFTRANSFER_MAX_INPUT_MB``), for the file and for its
arrays once decompressed together, so a zip bomb is refused before it is inflated.
To store something new, add a row to :data:`ARRAYS` (its shape is then checked on
load) and a field to :class:`StoredCorrespondence`, or a key to the meta dict; bump
:data:`FORMAT_VERSION` when the format grows, and keep reading the versions in
:data:`READS`.

Format 3 adds the piece map (:class:`deftransfer.pieces.PieceMap`) of meshes of
many pieces: ``source_pieces`` (n_s,) and ``target_pieces`` (n_t,), every vertex's
piece (-1: in no triangle), ``piece_pairs`` (k, 2), and in ``meta["pieces"]`` the
pieces' names, how each pair was made, which source pieces hold markers, and the
warnings. A format-2 file (or a single surface on both sides) has no piece arrays:
its map is the one pair of the two surfaces.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import CorrespondenceError
from ..mesh import Mesh
from ..pieces import PieceMap
from ..settings import Settings
from ..similarity import Similarity
from .input_files import input_limit, open_input
from .npz import NpzTooLarge, npz_arrays, npz_bytes
from .obj import obj_polygon_arrays

FORMAT = "deftransfer-correspondence"
FORMAT_VERSION = 3  # 2: the rest-pose similarity (gradients in the target's frame); 3: pieces
#: The format versions this version reads (2 has no piece map).
READS = (2, 3)
CORRESPONDENCE_NAME = "correspondence.npz"

#: The arrays of a correspondence file: name -> (number of columns, dtype kind).
ARRAYS: dict[str, tuple[int, str]] = {
    "V_source": (3, "f"),
    "F_source": (3, "i"),
    "V_target": (3, "f"),
    "F_target": (3, "i"),
    "pairs": (2, "i"),
    "markers": (2, "i"),
    "V_source_deformed": (3, "f"),
}

#: The piece map's arrays (format 3, meshes of several pieces): name -> dimensions.
PIECE_ARRAYS: dict[str, int] = {"source_pieces": 1, "target_pieces": 1, "piece_pairs": 2}

#: The kind of input file (its size limit, and what messages call it).
_KIND = "correspondence"

#: The target's polygon layout (see :func:`obj_polygon_arrays`), stored as ``target_<name>``.
_LAYOUT = ("polygon_sizes", "polygon_of_triangle", "corner_vn")


@dataclasses.dataclass(frozen=True, eq=False)
class StoredCorrespondence:
    """A correspondence file, loaded and checked (or about to be written)."""

    path: Path
    meta: dict
    V_source: np.ndarray
    F_source: np.ndarray
    V_target: np.ndarray
    F_target: np.ndarray
    pairs: np.ndarray
    markers: np.ndarray
    V_source_deformed: np.ndarray
    layout: dict = dataclasses.field(default_factory=dict)
    #: The piece map of meshes of several pieces; None for a single surface on both sides
    #: (and for format-2 files).
    pieces: PieceMap | None = None

    @property
    def settings(self) -> Settings:
        return Settings.from_mapping(self.meta["settings"], f"{self.path}: settings")

    @property
    def similarity(self) -> Similarity:
        """The rest-pose similarity, source -> target, that the correspondence used."""
        return Similarity.from_dict(self.meta["similarity"])


def correspondence_meta(
    *, source: Mesh, target: Mesh, settings: Mapping, stats: Mapping,
    similarity: Similarity, pieces: PieceMap | None = None,
) -> dict:
    """What a correspondence file records besides arrays: inputs, settings, statistics,
    the piece map's names and notes."""
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "deftransfer_version": __version__,
        # Absolute, so transfer works from any folder.
        "source_path": os.path.abspath(source.path) if source.path else "",
        "target_path": os.path.abspath(target.path) if target.path else "",
        "target_sha256": target.sha256,
        "source_faces_digest": source.faces_digest,
        "settings": dict(settings),
        "stats": dict(stats),
        "similarity": similarity.to_dict(),
    }
    if pieces is not None:
        meta["pieces"] = {k: v for k, v in pieces.to_dict().items() if k != "pairs"}
    return json.loads(json.dumps(meta, sort_keys=True))


def stored_correspondence(
    path: str | os.PathLike, *, source: Mesh, target: Mesh, pairs: np.ndarray,
    markers: np.ndarray, V_source_deformed: np.ndarray, settings: Mapping, stats: Mapping,
    similarity: Similarity, pieces: PieceMap | None = None,
) -> StoredCorrespondence:
    """The correspondence file for ``path`` of a correspondence just computed (``pieces``:
    its piece map, stored where either mesh has several pieces)."""
    if pieces is not None and len(pieces.source_names) == 1 and len(pieces.target_names) == 1:
        pieces = None
    return StoredCorrespondence(
        path=Path(path),
        meta=correspondence_meta(source=source, target=target, settings=settings, stats=stats,
                                 similarity=similarity, pieces=pieces),
        V_source=source.V, F_source=source.F, V_target=target.V, F_target=target.F,
        pairs=pairs, markers=markers, V_source_deformed=V_source_deformed,
        layout=obj_polygon_arrays(target), pieces=pieces,
    )


def correspondence_bytes(stored: StoredCorrespondence) -> bytes:
    """The ``.npz`` file of a correspondence (with what ``transfer`` needs and checks)."""
    pieces = {}
    if stored.pieces is not None:
        pieces = {"source_pieces": stored.pieces.source_labels,
                  "target_pieces": stored.pieces.target_labels,
                  "piece_pairs": stored.pieces.pairs}
    return npz_bytes(
        meta=np.array(json.dumps(stored.meta, sort_keys=True)),
        **{name: getattr(stored, name) for name in ARRAYS},
        **{f"target_{k}": stored.layout[k] for k in _LAYOUT},
        **pieces,
    )


def correspondence_target(path: str | os.PathLike) -> str | None:
    """The target path recorded in a correspondence file ("" if it came from arrays);
    None if the file is not a readable correspondence file."""
    try:
        with open_input(Path(path), CorrespondenceError, _KIND) as fh:
            meta = json.loads(str(npz_arrays(fh, ["meta"], limit=input_limit(_KIND))["meta"][()]))
    except Exception:  # anything unreadable is "not a correspondence file" here
        return None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        return None
    target = meta.get("target_path", "")
    return target if isinstance(target, str) else None


def load_correspondence(path: str | os.PathLike) -> StoredCorrespondence:
    """Load a correspondence file written by ``deftransfer correspond``.

    Raises
    ------
    CorrespondenceError
        Missing, truncated or corrupt, or written by another format version.
    """
    path = Path(path)
    if not path.is_file():
        raise CorrespondenceError(
            f"{path}: no correspondence file; run deftransfer correspond first",
            parameter="correspondence",
        )
    try:
        with open_input(path, CorrespondenceError, _KIND) as fh:
            z = npz_arrays(fh, ["meta", *ARRAYS, *(f"target_{k}" for k in _LAYOUT)],
                           limit=input_limit(_KIND), optional=list(PIECE_ARRAYS))
        meta = json.loads(str(z["meta"][()]))
        arrays = {k: z[k] for k in ARRAYS}
        layout = {k: z[f"target_{k}"] for k in _LAYOUT}
        piece_arrays = {k: z[k] for k in PIECE_ARRAYS if k in z}
    except CorrespondenceError:
        raise
    except NpzTooLarge as big:
        raise CorrespondenceError(big.message(
            path, "a correspondence", "the file is damaged or not deftransfer's: run "
            "deftransfer correspond again")) from None
    except Exception as err:  # zipfile, pickle, key and value errors alike: all "corrupt"
        raise CorrespondenceError(
            f"{path}: not a readable correspondence file ({type(err).__name__}: {err}); "
            "it may be truncated: run deftransfer correspond again"
        ) from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CorrespondenceError(f"{path}: not a deftransfer correspondence file")
    if meta.get("format_version") not in READS:
        raise CorrespondenceError(
            f"{path}: written by deftransfer {meta.get('deftransfer_version', '?')} in format "
            f"{meta.get('format_version')!r}; this version reads formats "
            f"{', '.join(map(str, READS))}: run deftransfer correspond again"
        )
    _check_stored(path, meta, arrays)
    _check_layout(path, layout, len(arrays["F_target"]))
    pieces = _stored_pieces(path, meta, piece_arrays, n_source=len(arrays["V_source"]),
                            n_target=len(arrays["V_target"]))
    return StoredCorrespondence(path=path, meta=meta, layout=layout, pieces=pieces, **arrays)


def _stored_pieces(path: Path, meta: dict, a: dict, *, n_source: int, n_target: int
                   ) -> PieceMap | None:
    """The piece map of a loaded file, checked; None where it has none."""
    if not a:
        return None
    bad = CorrespondenceError(f"{path}: its piece map is inconsistent; the file is damaged: run "
                              "deftransfer correspond again")
    info = meta.get("pieces")
    if set(a) != set(PIECE_ARRAYS) or not isinstance(info, dict):
        raise bad
    try:
        s, t, pairs = (np.asarray(a[k]) for k in PIECE_ARRAYS)
        names_s = tuple(str(x) for x in info["source_names"])
        names_t = tuple(str(x) for x in info["target_names"])
        how = tuple(str(x) for x in info["how"])
        marked = np.asarray(info["marked"], bool)
        notes = tuple(str(x) for x in info.get("warnings", ()))
    except (KeyError, TypeError, ValueError):
        raise bad from None
    ok = (s.shape == (n_source,) and t.shape == (n_target,) and pairs.ndim == 2
          and pairs.shape[1] == 2 and all(x.dtype.kind == "i" for x in (s, t, pairs))
          and len(how) == len(pairs) and marked.shape == (len(names_s),)
          and s.min(initial=0) >= -1 and s.max(initial=-1) < len(names_s)
          and t.min(initial=0) >= -1 and t.max(initial=-1) < len(names_t)
          and (not len(pairs) or (pairs.min() >= 0 and pairs[:, 0].max() < len(names_s)
                                  and pairs[:, 1].max() < len(names_t))))
    if not ok:
        raise bad
    return PieceMap(source_labels=s.astype(np.int64), target_labels=t.astype(np.int64),
                    source_names=names_s, target_names=names_t,
                    pairs=pairs.astype(np.int64), how=how, marked=marked, warnings=notes)


def _check_layout(path: Path, layout: dict, m: int) -> None:
    sizes, poly, corner_vn = (layout[k] for k in _LAYOUT)
    ok = (
        all(a.ndim == 1 and a.dtype.kind == "i" for a in (sizes, poly, corner_vn))
        and len(poly) == m and len(corner_vn) == int(sizes.sum()) and (sizes >= 3).all()
        and int((sizes - 2).sum()) == m and (len(poly) == 0 or 0 <= poly.min())
        and (len(poly) == 0 or poly.max() < len(sizes))
    )
    if not ok:
        raise CorrespondenceError(
            f"{path}: its target layout arrays are inconsistent; the file is damaged: run "
            "deftransfer correspond again"
        )


def _check_stored(path: Path, meta: dict, a: dict) -> None:
    """Shapes, index ranges and metadata types of a loaded correspondence file."""

    def bad(what: str) -> CorrespondenceError:
        return CorrespondenceError(
            f"{path}: {what}; the file is damaged: run deftransfer correspond again"
        )

    for key in ("source_path", "target_path", "target_sha256", "source_faces_digest"):
        if not isinstance(meta.get(key, ""), str):
            raise bad(f"its {key} is not text")
    if not isinstance(meta.get("settings"), dict):
        raise bad("it has no settings")
    try:
        sim = Similarity.from_dict(meta["similarity"])
        ok = sim.scale > 0 and all(np.isfinite(x).all() for x in (sim.rotation, sim.translation))
    except (KeyError, TypeError, ValueError):
        ok = False
    if not ok:
        raise bad("its rest-pose similarity is missing or malformed")
    for name, (dims, kind) in ARRAYS.items():
        x = a[name]
        if x.ndim != 2 or x.shape[1] != dims or x.dtype.kind != kind or len(x) == 0:
            raise bad(f"its {name} array has shape {x.shape} and type {x.dtype}")
    n_s, n_t = len(a["V_source"]), len(a["V_target"])
    if a["V_source_deformed"].shape != a["V_source"].shape:
        raise bad("its deformed source does not fit its source mesh")
    for name, n in (("F_source", n_s), ("F_target", n_t)):
        if a[name].min() < 0 or a[name].max() >= n:
            raise bad(f"its {name} refers to vertices its mesh does not have")
    pairs, markers = a["pairs"], a["markers"]
    if (pairs.min() < 0 or pairs[:, 0].max() >= len(a["F_source"])
            or pairs[:, 1].max() >= len(a["F_target"])):
        raise bad("its triangle pairs refer to triangles the meshes do not have")
    if markers.min() < 0 or markers[:, 0].max() >= n_s or markers[:, 1].max() >= n_t:
        raise bad("its markers refer to vertices the meshes do not have")
