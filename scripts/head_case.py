"""A whole-head blendshape case with exact truth, from the ICT FaceKit head (MIT).

    python scripts/head_case.py --from ../shared/data/ict-head [--same-topology] [--out DIR]

The ICT model is linear (its README): identity ``c`` with expression ``e`` is
``generic + sum_k c_k (identity_k - generic) + (e - generic)``. So the generic
head's expressions carried onto another identity have a known answer. The other
identity is

* another head: :data:`IDENTITY` of the identity components 008..011;
* another topology, every part re-meshed on its own (:func:`polygon_midpoint_remesh`:
  each polygon, quad or triangle, gives the polygon of its edge midpoints; each
  interior vertex the polygon of the midpoints of its edges; a border vertex stays,
  fanned to its edges' midpoints), so no face is shared with the source and the
  32 teeth, 4 eyeball parts and 12 lash strips stay separate pieces; the truth of
  a midpoint is the mean of its edge's two truths (barycentric, exact: the model
  is linear);
* another size and frame: scaled 1.25, turned to Z-up (90 degrees about x) and
  moved (:data:`PLACEMENT`; axis-aligned, as heads are modelled, so the default
  ``rotation: auto`` keeps the markers' fit's nearest axis turn, the right one).

Besides the model's 12 expressions there is a look shape, :data:`LOOK`: the left
eyeball (sclera and iris) turned rigidly by 15 degrees about its centre (the
centre of the sphere fitted to its sclera), as a rig turns an eye; its truth
turns the target's own eyeball about its own centre.

Markers are the model's 68 landmarks only (all on the face), each paired with the
midpoint of its first edge on the target, as a user would click near it. With
``same_topology`` the target is the identity placed but not re-meshed, markers
paired with themselves.

The target carries its parts (the materials, as the source file's), so
correspondence can pair them by name; ``piece_truth`` says, for each target
triangle, which source triangle it was made from, so a benchmark can tell if a
triangle was paired with the right part. ``scripts/bench_head.py`` measures it;
``--out`` writes ``target.obj`` (with its materials), ``markers.yml`` and
``truth.npz`` for the CLI.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from deftransfer.io import read_obj, read_obj_pose  # noqa: E402
from deftransfer.mesh import Parts  # noqa: E402
from deftransfer.similarity import Similarity  # noqa: E402

#: The model's expressions in the folder, at full strength.
EXPRESSIONS = (
    "browInnerUp_L", "eyeBlink_L", "eyeBlink_R", "eyeLookDown_R", "eyeSquint_L", "jawForward",
    "jawLeft", "jawOpen", "mouthClose", "mouthPucker", "mouthRollUpper", "mouthSmile_R",
)
#: The look shape: the left eyeball turned about its centre.
LOOK = "eyeTurn_L"
#: Its turn: 15 degrees about the model's vertical axis (y, before placement).
LOOK_ROTATION = Rotation.from_euler("y", 15, degrees=True).as_matrix()
#: The materials of the turned eyeball (sclera first: its sphere gives the centre).
LOOK_PARTS = ("M_ScleraLeft", "M_IrisLeft")
#: The other identity: coefficients of identity008..011 (one unit each in the files).
IDENTITY = {"identity008": 3.0, "identity009": -2.5, "identity010": 2.5, "identity011": 2.0}
#: Where the other head stands: scale 1.25, Z-up (90 deg about x), moved.
PLACEMENT = Similarity(
    1.25, Rotation.from_euler("x", 90, degrees=True).as_matrix(), [4.0, -12.0, 30.0]
)


@dataclasses.dataclass(frozen=True)
class HeadCase:
    """The case: the generic head and its shapes, the other head and its truth.

    Attributes
    ----------
    V_source, F_source : the generic neutral head (26,719 vertices).
    parts_source : its materials (Parts).
    source_poses : (P, n, 3) its shapes (the 12 expressions, then the look).
    V_target, F_target, parts_target : the other head (re-meshed unless same topology).
    truth : (P, n_t, 3) its shapes.
    markers : (68, 2) landmark -> nearby target vertex.
    names : the shapes' names.
    piece_truth : (m_t,) int64, for each target triangle the source triangle it was
        made from (its part is the right part to pair it with).
    W : (n_t, n) sparse, target vertices as means of source-numbered vertices (the
        barycentric map that carries any per-vertex quantity over).
    """

    V_source: np.ndarray
    F_source: np.ndarray
    parts_source: Parts
    source_poses: np.ndarray
    V_target: np.ndarray
    F_target: np.ndarray
    parts_target: Parts
    truth: np.ndarray
    markers: np.ndarray
    names: tuple[str, ...]
    piece_truth: np.ndarray
    W: sp.csr_matrix


def polygons_of(F: np.ndarray, polygon_of_triangle: np.ndarray, sizes: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """The polygons' corners, flat (c,), and each polygon's first triangle, (p,), from
    a fan triangulation (a b c), (a c d), ..."""
    first = np.r_[True, polygon_of_triangle[1:] != polygon_of_triangle[:-1]]
    start = np.flatnonzero(first)
    corners = np.empty(int(sizes.sum()), np.int64)
    offsets = np.r_[0, np.cumsum(sizes)[:-1]]
    corners[offsets] = F[start, 0]
    corners[offsets + 1] = F[start, 1]
    # Triangle j of a polygon (from 0) gives its corner j + 2.
    j = np.arange(len(F)) - np.repeat(start, sizes - 2)
    corners[offsets[polygon_of_triangle] + j + 2] = F[:, 2]
    return corners, start


def polygon_midpoint_remesh(corners: np.ndarray, sizes: np.ndarray, n: int
                            ) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray, np.ndarray]:
    """Re-mesh polygons (any sizes) on their edge midpoints (see the module).

    Returns
    -------
    W : (n_new, n) sparse
        Each new vertex as a mean of old ones: the edges' midpoints, then the border
        vertices (kept).
    F : (m, 3) int64
        The new triangles.
    polygon : (m,) int64
        The polygon each new triangle lies in (for its part and its truth).
    edges : (e, 2) int64
        The old edges, in the order of their midpoints (the first ``e`` new vertices).
    """
    p = len(sizes)
    poly = np.repeat(np.arange(p), sizes)
    offsets = np.r_[0, np.cumsum(sizes)[:-1]]
    pos = np.arange(len(corners)) - offsets[poly]
    nxt = offsets[poly] + (pos + 1) % sizes[poly]
    prv = offsets[poly] + (pos - 1) % sizes[poly]
    keys = np.sort(np.stack([corners, corners[nxt]], axis=1), axis=1)
    edges, edge_of = np.unique(keys, axis=0, return_inverse=True)
    edge_of = edge_of.ravel()  # corner i's edge: corners[i] -> corners[nxt[i]]
    # Each polygon's midpoint polygon, fanned from its first edge's midpoint.
    inner = pos >= 1
    inner &= pos <= sizes[poly] - 2
    ci = np.flatnonzero(inner)
    mid = np.stack([edge_of[offsets[poly[ci]]], edge_of[ci], edge_of[nxt[ci]]], axis=1)
    mid_poly = poly[ci]
    # Around every corner's vertex v: the edge into v (m_in) and out of v (m_out).
    v, m_in, m_out = corners, edge_of[prv], edge_of
    uses = np.bincount(edge_of, minlength=len(edges))
    border = np.zeros(n, bool)
    border[edges[uses == 1].ravel()] = True
    kept = np.flatnonzero(border)
    new_of_kept = np.full(n, -1)
    new_of_kept[kept] = len(edges) + np.arange(len(kept))
    b = border[v]
    # Border vertices: (v, m_out, m_in) per corner.
    fan_b = np.stack([new_of_kept[v[b]], m_out[b], m_in[b]], axis=1)
    # Interior vertices: the polygon of their edges' midpoints, fanned from one of them.
    i = np.flatnonzero(~b)
    order = i[np.argsort(v[i], kind="stable")]
    vs = v[order]
    first = np.r_[True, vs[1:] != vs[:-1]]
    apex = m_out[order][first][np.cumsum(first) - 1]
    fan = (m_in[order] != apex) & (m_out[order] != apex)
    fan_i = np.stack([apex[fan], m_out[order][fan], m_in[order][fan]], axis=1)
    F = np.concatenate([mid, fan_b, fan_i]).astype(np.int64)
    polygon = np.concatenate([mid_poly, poly[b], poly[order][fan]])
    rows = np.r_[np.repeat(np.arange(len(edges)), 2), len(edges) + np.arange(len(kept))]
    cols = np.r_[edges.ravel(), kept]
    vals = np.r_[np.full(2 * len(edges), 0.5), np.ones(len(kept))]
    W = sp.csr_matrix((vals, (rows, cols)), shape=(len(edges) + len(kept), n))
    return W, F, polygon, edges


def sphere_centre(P: np.ndarray) -> np.ndarray:
    """The centre of the least-squares sphere through points ``P`` (k, 3)."""
    A = np.c_[2 * P, np.ones(len(P))]
    x = np.linalg.lstsq(A, (P**2).sum(axis=1), rcond=None)[0]
    return x[:3]


def turned_eyeball(X: np.ndarray, F: np.ndarray, parts: Parts) -> np.ndarray:
    """``X`` with the :data:`LOOK_PARTS` eyeball turned by :data:`LOOK_ROTATION` about
    its sclera's centre."""
    tri = [parts.triangles(name) for name in LOOK_PARTS]
    sclera = np.unique(F[tri[0]])
    ball = np.unique(F[np.concatenate(tri)])
    c = sphere_centre(X[sclera])
    out = X.copy()
    out[ball] = (X[ball] - c) @ LOOK_ROTATION.T + c
    return out


def build_head_case(ict: Path, *, same_topology: bool = False) -> HeadCase:
    """The generic head, its 13 shapes, the other head and their truth (see the module)."""
    neutral = read_obj(ict / "generic_neutral_mesh.obj")
    V, F, parts = neutral.V, neutral.F, neutral.parts
    identity = V + sum(c * (read_obj_pose(ict / f"{name}.obj", neutral) - V)
                       for name, c in IDENTITY.items())
    poses = np.stack([read_obj_pose(ict / f"{name}.obj", neutral) for name in EXPRESSIONS]
                     + [turned_eyeball(V, F, parts)])
    truth = identity + (poses[:-1] - V)
    truth = np.concatenate([truth, turned_eyeball(identity, F, parts)[None]])
    landmarks = np.array(json.loads((ict / "vertex_indices.json").read_text())
                         ["idx_to_landmark_verts"], np.int64)
    names = (*EXPRESSIONS, LOOK)
    if same_topology:
        n = len(V)
        return HeadCase(
            V_source=V, F_source=F, parts_source=parts, source_poses=poses,
            V_target=PLACEMENT.apply(identity), F_target=F.copy(), parts_target=parts,
            truth=PLACEMENT.apply(truth), markers=np.stack([landmarks, landmarks], axis=1),
            names=names, piece_truth=np.arange(len(F), dtype=np.int64),
            W=sp.identity(n, format="csr"),
        )
    corners, first_tri = polygons_of(F, neutral.polygon_of_triangle, neutral.polygon_sizes)
    W, F_target, polygon, edges = polygon_midpoint_remesh(corners, neutral.polygon_sizes,
                                                          len(V))
    n_edges = len(edges)
    # Each landmark's first edge (lowest index): one look-up per landmark.
    first = np.full(len(V), -1)
    first[edges.ravel()[::-1]] = np.repeat(np.arange(n_edges), 2)[::-1]
    markers = np.stack([landmarks, first[landmarks]], axis=1)
    source_tri = first_tri[polygon]
    return HeadCase(
        V_source=V, F_source=F, parts_source=parts, source_poses=poses,
        V_target=PLACEMENT.apply(W @ identity), F_target=F_target,
        parts_target=Parts(parts.names, parts.of_triangle[source_tri], parts.kind),
        truth=PLACEMENT.apply(np.stack([W @ X for X in truth])), markers=markers, names=names,
        piece_truth=source_tri, W=W,
    )


def obj_with_parts(V: np.ndarray, F: np.ndarray, parts: Parts) -> bytes:
    """An OBJ file of ``V``, ``F`` with a ``usemtl`` line before each part's faces."""
    order = np.argsort(parts.of_triangle, kind="stable")
    lines = [b"mtllib ICTFaceModelMaterial.mtl"]
    lines += [b"v %.9g %.9g %.9g" % tuple(x) for x in V.tolist()]
    of = parts.of_triangle[order]
    for k, t in enumerate(order.tolist()):
        if k == 0 or of[k] != of[k - 1]:
            lines.append(b"usemtl " + parts.names[of[k]].encode())
        lines.append(b"f %d %d %d" % tuple(F[t] + 1))
    return b"\n".join(lines) + b"\n"


def write_head_case(case: HeadCase, out: Path) -> str:
    """Write the case's target (with its materials), markers and truth into ``out``."""
    from deftransfer.io.npz import npz_bytes

    out.mkdir(parents=True, exist_ok=True)
    (out / "target.obj").write_bytes(obj_with_parts(case.V_target, case.F_target,
                                                    case.parts_target))
    (out / "markers.yml").write_text(
        "# ICT landmarks (generic head) -> a nearby vertex of the other head\n"
        "markers:\n" + "".join(f'  - "{s}:{t}"\n' for s, t in case.markers.tolist()))
    (out / "truth.npz").write_bytes(npz_bytes(truth=case.truth, names=np.array(case.names),
                                              piece_truth=case.piece_truth))
    return (f"{out}: target.obj ({len(case.V_target)} vertices, {len(case.F_target)} triangles, "
            f"{len(case.parts_target.names)} materials), markers.yml ({len(case.markers)} "
            f"markers), truth.npz ({len(case.names)} shapes' truth)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--from", dest="src", type=Path, required=True,
                        help="the ict-head folder (e.g. ../shared/data/ict-head)")
    parser.add_argument("--same-topology", action="store_true",
                        help="the identity placed but not re-meshed")
    parser.add_argument("--out", type=Path, help="write target.obj, markers.yml, truth.npz here")
    args = parser.parse_args()
    case = build_head_case(args.src, same_topology=args.same_topology)
    print(f"head: {len(case.V_source)} v / {len(case.F_source)} t -> "
          f"{len(case.V_target)} v / {len(case.F_target)} t, {len(case.markers)} markers, "
          f"{len(case.names)} shapes")
    if args.out:
        print(write_head_case(case, args.out))


if __name__ == "__main__":
    main()
