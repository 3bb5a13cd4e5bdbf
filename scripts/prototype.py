"""A minimal deformation transfer, the yardstick of issue 29's speed goal (bench only).

    python scripts/prototype.py CONFIG OUT_DIR

The method as the original implementation built it (Sumner & Popovic 2004; the slides in
../shared/seed): NumPy and SciPy's ``splu`` for the sparse solves and libigl's
``point_mesh_squared_distance`` for the closest points (``pip install libigl``: a
benchmark-only install, never a dependency of deftransfer), no checks, no pages. It
reads a deftransfer config (the source and target references, the source poses and the
``"source:target"`` markers), builds the correspondence (vertices and fourth vertices as
unknowns, the markers eliminated, w_C = 0, 10, 50, 250, 1000, 2000, 3000, 5000 in units
of the target's size, a fresh ``splu`` per step), matches triangles by their centroids
(compatible normals, both ways), factorises the transfer once and writes the target in
every pose as OBJ files in OUT_DIR. Everything is vectorised: it is a fair opponent,
not a straw man. ``scripts/bench_prototype.py`` runs it beside deftransfer.
"""

from __future__ import annotations

import sys
from pathlib import Path

import igl
import numpy as np
import scipy.sparse as sp
import yaml
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

W_SMOOTH, W_IDENTITY = 1.0, 0.001
W_CLOSEST = (0, 10, 50, 250, 1000, 2000, 3000, 5000)


def read_obj(path):
    V, F = [], []
    for line in Path(path).read_text().splitlines():
        if line.startswith("v "):
            V.append(line.split()[1:4])
        elif line.startswith("f "):
            F.append([c.split("/")[0] for c in line.split()[1:4]])
    return np.array(V, float), np.array(F, np.int64) - 1


def write_obj(path, V, F):
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in V]
    lines += [f"f {a} {b} {c}" for a, b, c in F + 1]
    Path(path).write_text("\n".join(lines) + "\n")


def with_fourth(V, F):
    """Vertices and one fourth vertex per triangle (paper Eq. 1)."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(b - a, c - a)
    return np.vstack([V, a + n / np.sqrt(np.linalg.norm(n, axis=1))[:, None]])


def gradient_operator(V4, F):
    """G (3m, n + m): row 3 i + k of G X is column k of T_i for the unknowns X."""
    n, m = len(V4) - len(F), len(F)
    a, b, c = V4[F[:, 0]], V4[F[:, 1]], V4[F[:, 2]]
    d = V4[n + np.arange(m)]
    W = np.linalg.inv(np.stack([b - a, c - a, d - a], axis=2))  # V^-1, (m, 3, 3)
    rows = np.repeat(3 * np.arange(m)[:, None] + np.arange(3), 4, axis=1)
    corners = np.c_[F, n + np.arange(m)]
    cols = np.repeat(corners[:, None, :], 3, axis=1)
    vals = np.concatenate([-W.sum(axis=1)[:, :, None], W.transpose(0, 2, 1)], axis=2)
    return sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * m, n + m))


def adjacency(F):
    """Pairs of triangles that share an edge."""
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    tri = np.tile(np.arange(len(F)), 3)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    e, t = edges[order], tri[order]
    same = (e[1:] == e[:-1]).all(axis=1)
    return np.c_[t[:-1][same], t[1:][same]]


def normals(V, F, vertex=False):
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    if vertex:
        n = np.stack([np.bincount(F.ravel(), np.repeat(n[:, i], 3), len(V)) for i in range(3)], 1)
    return n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]


def correspond(Vs, Fs, Vt, Ft, markers):
    n, m = len(Vs), len(Fs)
    G = gradient_operator(with_fourth(Vs, Fs), Fs)
    adj = adjacency(Fs)
    k = len(adj)
    D = sp.csr_matrix((np.r_[np.ones(k), -np.ones(k)], (np.r_[np.arange(k), np.arange(k)],
                                                         np.r_[adj[:, 0], adj[:, 1]])), (k, m))
    SG = sp.kron(D, sp.identity(3)) @ G
    Q = (W_SMOOTH * SG.T @ SG + W_IDENTITY * G.T @ G).tocsr()
    b = W_IDENTITY * (G.T @ np.tile(np.eye(3), (m, 1)))
    known = markers[:, 0]
    free = np.setdiff1d(np.arange(n + m), known)
    X = with_fourth(Vs, Fs)
    X[known] = Vt[markers[:, 1]]
    size = np.linalg.norm(Vt.max(0) - Vt.min(0))
    pulled = np.setdiff1d(np.arange(n), known)
    Q_ff, Q_fk = Q[free][:, free].tocsc(), Q[free][:, known]
    face_n = normals(Vt, Ft)
    for w_c in W_CLOSEST:
        w = np.zeros(n + m)
        rhs = b.copy()
        if w_c:
            _, tri, C = igl.point_mesh_squared_distance(X[pulled], Vt, Ft)
            ok = (normals(X[:n], Fs, vertex=True)[pulled] * face_n[tri]).sum(1) > 0
            w[pulled] = w_c / size**2 * ok
            rhs[pulled] += w[pulled, None] * C
        A = (Q_ff + sp.diags(w[free])).tocsc()
        lu = splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True})
        X[free] = lu.solve(rhs[free] - Q_fk @ X[known])
    return X[:n]


def match(Vd, Fs, Vt, Ft):
    """Triangle pairs: each triangle of either mesh with the closest compatible centroid."""
    Cs, Ct = Vd[Fs].mean(1), Vt[Ft].mean(1)
    Ns, Nt = normals(Vd, Fs), normals(Vt, Ft)

    def one_way(Ca, Na, Cb, Nb):
        _, idx = cKDTree(Cb).query(Ca, k=8)
        ok = (Na[:, None, :] * Nb[idx]).sum(2) > 0
        first = ok.argmax(1)
        has = ok.any(1)
        return np.flatnonzero(has), idx[has, first[has]]

    a, b = one_way(Cs, Ns, Ct, Nt)
    c, d = one_way(Ct, Nt, Cs, Ns)
    return np.unique(np.r_[np.c_[a, b], np.c_[d, c]], axis=0)


def main(config: str, out: str) -> int:
    config = Path(config)
    spec = yaml.safe_load(config.read_text())
    root = config.parent
    Vs, Fs = read_obj(root / spec["source"]["reference"])
    Vt, Ft = read_obj(root / spec["target"]["reference"])
    markers = np.array([[int(x) for x in str(p).split(":")] for p in spec["markers"]])
    pairs = match(correspond(Vs, Fs, Vt, Ft, markers), Fs, Vt, Ft)
    # Transfer: min sum_j ||S_sj - T_tj||^2 over the target's vertices and fourth vertices;
    # a target triangle no pair covers keeps its shape (T = I).
    n_t = len(Vt)
    G = gradient_operator(with_fourth(Vt, Ft), Ft)
    bare = np.setdiff1d(np.arange(len(Ft)), pairs[:, 1])
    rows = np.r_[pairs[:, 1], bare]
    P = sp.kron(sp.csr_matrix((np.ones(len(rows)), (np.arange(len(rows)), rows)),
                              (len(rows), len(Ft))), sp.identity(3))
    PG = (P @ G).tocsr()
    Q = (PG.T @ PG).tocsc()
    fixed = markers[0, 1]
    free = np.setdiff1d(np.arange(Q.shape[0]), [fixed])
    lu = splu(Q[free][:, free].tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
              options={"SymmetricMode": True})
    Q_fk = Q[free][:, [fixed]]
    Gs = gradient_operator(with_fourth(Vs, Fs), Fs)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for i, pose in enumerate(spec["source"]["poses"]):
        Vp, _ = read_obj(root / pose)
        S = (Gs @ with_fourth(Vp, Fs)).reshape(-1, 3, 3)  # S_i^T, row k = column k of S_i
        rhs = PG.T @ np.r_[S[pairs[:, 0]].reshape(-1, 3), np.tile(np.eye(3), (len(bare), 1))]
        X = np.empty((Q.shape[0], 3))
        X[fixed] = Vt[fixed]
        X[free] = lu.solve(rhs[free] - Q_fk @ X[[fixed]])
        write_obj(out / f"target-{i + 1:02d}.obj", X[:n_t], Ft)
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
