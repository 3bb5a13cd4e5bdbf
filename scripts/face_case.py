"""A facial-blendshape case with exact truth, from the ICT FaceKit skin (MIT).

    python scripts/face_case.py --from ../shared/data/ict-face

The ICT model is linear: another identity's expressions are the identity's
neutral plus the generic expression deltas. So transferring the generic face's
expressions onto another identity has a known answer. To make it a real test
the other identity is

* another topology: re-meshed on its edge midpoints (every quad's midpoints make
  a diamond, every interior vertex's make a polygon around it), so no vertex is
  shared with the source and there are about twice as many; the truth of a
  midpoint is the mean of its edge's two truths (exact, the model being linear);
* another size and frame: scaled 1.7, turned 90 degrees about x then 30 about y,
  and moved.

Markers are the model's 68 landmarks, each paired with the midpoint of its
first edge (as a user would click near it). ``scripts/get_data.py`` (or this
script with ``--from``) writes ``models/face-target/{target.obj, markers.yml,
truth.npz}``, which ``configs/face-blendshapes.yaml`` reads; tests and
``scripts/bench.py`` build the case in memory with :func:`build_face_case`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from deftransfer.io import read_obj, read_obj_pose  # noqa: E402
from deftransfer.similarity import Similarity  # noqa: E402

EXPRESSIONS = (
    "browDown_L", "browOuterUp_L", "cheekSquint_R", "eyeBlink_R", "eyeWide_L", "jawForward",
    "jawRight", "mouthClose", "mouthFrown_L", "mouthLeft", "mouthRollLower", "mouthSmile_R",
)
#: The other identity: coefficients of identity004..007 (one unit each in the files).
IDENTITY = {"identity004": 2.0, "identity005": -1.5, "identity006": 1.5, "identity007": 1.0}
#: Where the other face stands: scale 1.7, 90 deg about x then 30 about y, moved.
PLACEMENT = Similarity(
    1.7,
    Rotation.from_euler("xy", [90, 30], degrees=True).as_matrix(),
    [12.0, -30.0, 7.5],
)


@dataclasses.dataclass(frozen=True)
class FaceCase:
    V_source: np.ndarray  # generic neutral (n, 3)
    F_source: np.ndarray
    source_poses: np.ndarray  # (12, n, 3) generic expressions
    V_target: np.ndarray  # the other identity, re-meshed and placed (n_t, 3)
    F_target: np.ndarray
    truth: np.ndarray  # (12, n_t, 3) its expressions
    markers: np.ndarray  # (68, 2)
    names: tuple[str, ...]


def edge_midpoint_remesh(quads: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The midpoint mesh of a quad (or triangle) mesh: (edges (e, 2), triangles (m, 3)
    over edge indices).

    Each quad ``a b c d`` gives the diamond of its edge midpoints (two triangles; a
    triangle gives its midpoint triangle); each interior vertex gives the polygon of
    the midpoints of its edges, fan triangulated from one of them (boundary vertices
    give none: the border is notched). Orientation follows the polygons'.
    """
    k = quads.shape[1]
    corners = np.stack([quads, np.roll(quads, -1, axis=1)], axis=2)  # (q, k, 2) edges in order
    keys = np.sort(corners, axis=2).reshape(-1, 2)
    edges, edge_of = np.unique(keys, axis=0, return_inverse=True)
    edge_of = edge_of.reshape(-1, k)  # edge index of (a b), (b c), (c d), (d a)
    diamonds = np.concatenate([edge_of[:, [0, i, i + 1]] for i in range(1, k - 1)])
    # Around vertex v = quads[:, k]: its quad's edges k-1 (into v) and k (out of v).
    # The diamond runs m_in -> m_out, so the polygon around v runs m_out -> m_in.
    v = quads.ravel()
    m_in = np.roll(edge_of, 1, axis=1).ravel()
    m_out = edge_of.ravel()
    # Interior vertices: every incident edge is in two quads.
    edge_quads = np.bincount(edge_of.ravel(), minlength=len(edges))
    boundary = np.zeros(n, bool)
    boundary[edges[edge_quads == 1].ravel()] = True
    keep = ~boundary[v]
    v, m_in, m_out = v[keep], m_in[keep], m_out[keep]
    order = np.argsort(v, kind="stable")
    v, m_in, m_out = v[order], m_in[order], m_out[order]
    first = np.r_[True, v[1:] != v[:-1]]
    apex = m_out[first][np.cumsum(first) - 1]  # one midpoint of each polygon
    fan = (m_in != apex) & (m_out != apex)
    polygons = np.stack([apex[fan], m_out[fan], m_in[fan]], axis=1)
    return edges, np.concatenate([diamonds, polygons])


def build_face_case(ict: Path) -> FaceCase:
    neutral = read_obj(ict / "generic_neutral_mesh.obj")
    if not (neutral.polygon_sizes == 4).all():
        raise SystemExit(f"{ict}: expected the ICT skin's quads")
    quads = neutral.F.reshape(-1, 2, 3)
    quads = np.c_[quads[:, 0], quads[:, 1, 2]]  # fan (a b c), (a c d) -> a b c d
    V = neutral.V
    identity = V + sum(c * (read_obj_pose(ict / f"{name}.obj", neutral) - V)
                       for name, c in IDENTITY.items())
    poses = np.stack([read_obj_pose(ict / f"{name}.obj", neutral) for name in EXPRESSIONS])
    edges, F_target = edge_midpoint_remesh(quads, len(V))

    def remeshed(X):
        return PLACEMENT.apply(X[..., edges, :].mean(axis=-2))

    landmarks = np.array(json.loads((ict / "vertex_indices.json").read_text())
                         ["idx_to_landmark_verts"], np.int64)
    # Each landmark's first edge (lowest index) as its target marker: 68 look-ups.
    markers = np.array([[m, np.flatnonzero((edges == m).any(axis=1))[0]] for m in landmarks],
                       np.int64)
    return FaceCase(
        V_source=V, F_source=neutral.F, source_poses=poses,
        V_target=remeshed(identity), F_target=F_target,
        truth=remeshed(identity + (poses - V)), markers=markers, names=EXPRESSIONS,
    )


def face_errors(results: np.ndarray, case: FaceCase) -> dict:
    """The README's measures: motion error (rms |result - truth| / rms |truth - rest|, no
    alignment) per pose, and the drift of vertices the expression leaves still."""
    motion = case.truth - case.V_target
    rel = (np.sqrt(((results - case.truth) ** 2).sum(-1).mean(-1))
           / np.sqrt((motion**2).sum(-1).mean(-1)))
    still = np.linalg.norm(motion, axis=-1) == 0
    drift = np.linalg.norm(results - case.V_target, axis=-1)
    size = np.linalg.norm(np.ptp(case.V_target, axis=0))
    return {
        "motion_error_percent": 100 * float(rel.mean()),
        "worst_motion_error_percent": 100 * float(rel.max()),
        "still_fraction": float(still.mean()),
        "still_drift_max_percent": 100 * float(drift[still].max()) / size,
        "still_drift_rms_percent": 100 * float(np.sqrt((drift[still] ** 2).mean())) / size,
    }


def write_face_case(ict: Path, out: Path) -> str:
    """Write the case's target, markers and truth into ``out``; returns a line saying so."""
    from deftransfer.io import mesh_from_arrays, obj_bytes
    from deftransfer.io.npz import npz_bytes

    case = build_face_case(ict)
    out.mkdir(parents=True, exist_ok=True)
    (out / "target.obj").write_bytes(obj_bytes(mesh_from_arrays(case.V_target, case.F_target),
                                               case.V_target))
    (out / "markers.yml").write_text(
        "# ICT landmarks (generic face) -> the midpoint of one of their edges on the other face\n"
        "markers:\n" + "".join(f'  - "{s}:{t}"\n' for s, t in case.markers.tolist()))
    (out / "truth.npz").write_bytes(npz_bytes(truth=case.truth, names=np.array(case.names)))
    return (f"{out}: target.obj ({len(case.V_target)} vertices, {len(case.F_target)} triangles), "
            f"markers.yml ({len(case.markers)} markers), truth.npz (the expressions' truth)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--from", dest="src", type=Path,
                        help="the ict-face folder (e.g. ../shared/data/ict-face)")
    args = parser.parse_args()
    if args.src is None:
        print("The ICT FaceKit (MIT) is at github.com/ICT-VGL/ICT-FaceKit (FaceXModel/); the "
              "project's shared data folder has the skin as ict-face/. Run with --from DIR, or "
              "python scripts/get_data.py --from ../shared/data, which also links it.")
        return
    print(write_face_case(args.src, ROOT / "models" / "face-target"))


if __name__ == "__main__":
    main()
