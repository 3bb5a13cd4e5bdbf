"""Rigid and still pieces: a tooth rides the jaw as a tooth, an eyeball turns as a ball.

The transfer's energy asks each target triangle to deform like its source
triangles; a separate piece of the target (a tooth, an eyeball, a lash strip)
then bends wherever the correspondence pairs it with several source triangles
that do not agree, and a rigid source motion comes out bent. The pieces are
separate connected components, so their unknowns decouple from the rest of the
system: after the solve, each target piece whose source counterpart moves rigidly
is replaced by the rigid motion itself, with no factorisation.

* A piece is the source vertices of the source pieces the correspondence pairs a
  target piece with. In a pose it is *still* when none of its vertices moves more
  than the still tolerance, and *rigid* when its best rigid motion (the least
  squares fit, :func:`rigid_fits`) leaves an RMS residual of at most
  :data:`deftransfer.settings.RIGID_TOLERANCE` of its RMS radius and at most
  :data:`deftransfer.settings.RIGID_SHARE` of its RMS displacement (a piece that
  barely moves, and moves unevenly, is not rigid).
* A still piece's target stays at rest, exactly. A rigid piece's target turns by
  the source's rotation conjugated by the rest similarity (``R_sim R R_sim^T``: the
  scale cancels), about its own centroid, which goes where the solve put it (the
  translation the surrounding correspondence gives it).
* A target piece that no pair covers has no source counterpart: it follows the
  surface it sits on (its nearest vertices on covered pieces), moved rigidly with it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .errors import ConfigError, quoted
from .geometry import lengths
from .mesh import Parts
from .pieces import PairedMeshes
from .settings import RIGID_SHARE, RIGID_TOLERANCE

#: Vertices of the covered pieces an orphan piece (one with no source counterpart)
#: is carried by, at least: its nearest ones to each of its vertices, and this many
#: nearest to its centroid, so a fit of a rigid motion to them is well posed.
ORPHAN_SUPPORT = 8

#: Rigid pieces of a pose compared for a shared motion, at most (each with each).
GROUPED_PIECES = 512


@dataclasses.dataclass(frozen=True)
class RigidFits:
    """The best rigid motions of groups of vertices in each pose.

    Attributes
    ----------
    rotation : (P, G, 3, 3) float array
        Each group's rotation (``x -> R x`` on offsets from its centroid).
    centroid_rest : (G, 3) float array
    centroid_pose : (P, G, 3) float array
    residual : (P, G) float array
        RMS distance of the fitted motion from the pose's vertices.
    radius : (G,) float array
        RMS distance of the group's vertices from their rest centroid.
    displacement : (P, G) float array
        RMS displacement of the group's vertices.
    """

    rotation: np.ndarray
    centroid_rest: np.ndarray
    centroid_pose: np.ndarray
    residual: np.ndarray
    radius: np.ndarray
    displacement: np.ndarray


def rigid_fits(W: sp.csr_matrix, V: np.ndarray, poses: np.ndarray, *,
               precise: bool = False) -> RigidFits:
    """Least-squares rigid motions (Kabsch) of vertex groups from ``V`` to each pose: the
    fits of :class:`MovingFits` (of many poses of one rest, build that once).

    Parameters
    ----------
    W : (G, n) sparse 0/1 matrix
        Row g marks the vertices of group g (groups may overlap).
    V : (n, 3) float array
    poses : (P, n, 3) float array
    precise : bool
        Measure the residual vertex by vertex (to round-off) rather than from the
        moments (``var_a + var_b - 2 tr(R H)``, which cancels to about 1e-8 of the
        radius: enough to tell a rigid piece, not to measure one).

    Examples
    --------
    >>> V = np.eye(3)
    >>> turn = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> fits = rigid_fits(sp.csr_matrix(np.ones((1, 3))), V, (V @ turn.T + 2)[None])
    >>> bool(np.allclose(fits.rotation[0, 0], turn)), bool(fits.residual[0, 0] < 1e-7)
    (True, True)
    """
    return MovingFits(W, V).fits(np.asarray(poses, np.float64), precise=precise)


def _fits(H: np.ndarray, c_rest: np.ndarray, c_pose: np.ndarray, var_a: np.ndarray,
          var_b: np.ndarray, msd: np.ndarray) -> RigidFits:
    """The fits from the groups' moments: cross moments H (P, G, 3, 3), centroids, the
    variances of the rest and posed vertices about them and the mean squared displacement;
    the residual from the moments, ``var_a + var_b - 2 tr(R H)``."""
    R, s, D = _rotations(H)
    residual = var_a + var_b - 2 * (s * D).sum(axis=2)
    return RigidFits(R, c_rest, c_pose, np.sqrt(np.maximum(residual, 0.0)),
                     np.sqrt(np.maximum(var_a, 0.0)), np.sqrt(np.maximum(msd, 0.0)))


class MovingFits:
    """Least-squares rigid motions (Kabsch) of fixed vertex groups from fixed rest
    positions to poses: the rest moments are summed once, and a pose adds only what its
    moving vertices change (a blendshape leaves 25-97 % of a head's vertices exactly
    where they are). Each pose's fits are its own, bit for bit, in any batch.

    Moments are taken about each group's rest centroid (well scaled), one sparse
    product per pose over all groups, then a batched 3x3 SVD: no loop over groups. A
    reflection is never fitted (the sign of the smallest singular value's axis is
    flipped instead).

    Parameters
    ----------
    W : (G, n) sparse 0/1 matrix
        Row g marks the vertices of group g (groups may overlap).
    V : (n, 3) float array
        The rest positions.
    """

    def __init__(self, W: sp.csr_matrix, V: np.ndarray) -> None:
        W = sp.csr_matrix(W)
        W.sum_duplicates()
        self.V = np.asarray(V, np.float64)
        G = W.shape[0]
        self._group = np.repeat(np.arange(G), np.diff(W.indptr))  # of each entry, in order
        self._vertex = W.indices.astype(np.int64)
        self._weight = np.maximum(np.diff(W.indptr), 1).astype(np.float64)
        # Offsets from each group's own rest centroid keep its moments well scaled.
        self.centroid = np.zeros((G, 3))
        np.add.at(self.centroid, self._group, self.V[self._vertex])
        self.centroid /= self._weight[:, None]
        A = self.V[self._vertex] - self.centroid[self._group]
        self._A = A
        self._sums = self._summed(np.c_[A, (A[:, :, None] * A[:, None, :]).reshape(-1, 9),
                                        (A * A).sum(axis=1)], np.arange(len(A)))  # (G, 13)

    def _summed(self, X: np.ndarray, entries: np.ndarray) -> np.ndarray:
        """Per group, the sums of the rows X (k, c) of its ``entries`` (k,), in order."""
        G = len(self._weight)
        counts = np.bincount(self._group[entries], minlength=G)
        S = sp.csr_matrix((np.ones(len(entries)), np.arange(len(entries)),
                           np.r_[0, np.cumsum(counts)]), shape=(G, len(entries)))
        return S @ X

    def fits(self, poses: np.ndarray, distance: np.ndarray | None = None, *,
             precise: bool = False) -> RigidFits:
        """The groups' fits to each pose (P, n, 3); ``distance`` (P, n) is each vertex's
        distance from rest, if the caller has it; ``precise``: see :func:`rigid_fits`."""
        P, G = len(poses), len(self._weight)
        if distance is None:
            distance = lengths(poses - self.V)
        w = self._weight
        S_A, S_AA, S_A2 = self._sums[:, :3], self._sums[:, 3:12], self._sums[:, 12]
        c_a = S_A / w[:, None]  # zero to round-off
        H = np.empty((P, G, 3, 3))
        c_pose = np.empty((P, G, 3))
        var_b = np.empty((P, G))
        msd = np.empty((P, G))
        for p in range(P):  # B = A + d: only the moving entries add to the sums
            moving = np.flatnonzero(distance[p][self._vertex] > 0)
            at = self._vertex[moving]
            d = poses[p][at] - self.V[at]
            A = self._A[moving]
            X = np.empty((len(moving), 14))  # d, A d^T, 2 A.d + |d|^2, |d|^2
            X[:, :3] = d
            for i in range(3):
                np.multiply(A[:, i, None], d, out=X[:, 3 + 3 * i:6 + 3 * i])
            dd = np.einsum("ij,ij->i", d, d)
            X[:, 12] = 2 * np.einsum("ij,ij->i", A, d) + dd
            X[:, 13] = dd
            S = self._summed(X, moving)
            c_b = (S_A + S[:, :3]) / w[:, None]
            H[p] = ((S_AA + S[:, 3:12]) / w[:, None]).reshape(G, 3, 3) \
                - c_a[:, :, None] * c_b[:, None, :]
            var_b[p] = (S_A2 + S[:, 12]) / w - (c_b * c_b).sum(axis=1)
            msd[p] = S[:, 13] / w
            c_pose[p] = self.centroid + c_b
        var_a = S_A2 / w - (c_a * c_a).sum(axis=1)
        fits = _fits(H, self.centroid + c_a, c_pose, var_a, var_b, msd)
        if precise:
            residual = _residuals(self._group, self._vertex, fits, self.V, poses, w)
            fits = dataclasses.replace(fits, residual=np.sqrt(np.maximum(residual, 0.0)))
        return fits


def _rotations(H: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rotations maximising ``tr(R H)`` for cross moments H (..., 3, 3) (Kabsch),
    with H's singular values and the signs that keep them rotations."""
    U, s, Vt = np.linalg.svd(H)
    Ut, Vtt = U.transpose(0, 1, 3, 2), Vt.transpose(0, 1, 3, 2)
    d = np.sign(np.linalg.det(np.matmul(Vtt, Ut)))
    D = np.ones(s.shape)
    D[..., 2] = np.where(d == 0, 1.0, d)
    return np.matmul(Vtt * D[..., None, :], Ut), s, D


def _residuals(group: np.ndarray, vertex: np.ndarray, fits: RigidFits, V: np.ndarray,
               poses: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Mean squared residuals (P, G) of the fitted motions, vertex by vertex over the
    groups' ``(group, vertex)`` entries, from rest ``V`` (n, 3) to ``poses`` (P, n, 3)."""
    offsets = V[vertex] - fits.centroid_rest[group]
    out = np.empty((len(poses), len(weight)))
    for p in range(len(poses)):
        error = (np.einsum("kij,kj->ki", fits.rotation[p][group], offsets)
                 - (poses[p][vertex] - fits.centroid_pose[p][group]))
        out[p] = np.bincount(group, (error * error).sum(axis=1), minlength=len(weight)) / weight
    return out


@dataclasses.dataclass(frozen=True)
class PieceReport:
    """What :class:`RigidPieces` did in one pose: names of the target's parts
    (its named parts, else ``piece N``) with how many of their pieces were kept
    still or moved rigidly, and the orphan pieces carried by their surface."""

    still: dict[str, int]
    rigid: dict[str, int]
    carried: dict[str, int]


class RigidPieces:
    """The target pieces that move rigidly, or not at all, with their source counterparts.

    Parameters
    ----------
    meshes : PairedMeshes
        The source and target references, their kept pairs and their named parts
        (for ``rigid``/``not_rigid`` and the reports).
    rotation : (3, 3) float array
        The rest similarity's rotation (source -> target frame).
    held : (n_t,) bool array
        Target vertices constraints hold (their pieces are left alone).
    marked : (n_t,) bool array
        Target marker vertices (a marked piece without pairs is placed by them).
    rigid, not_rigid : sequence of str
        Part names (of either mesh) whose pieces are always, or never, rigid.
    still_tolerance : float
        Source vertices moving less than this (absolute, source units) are still.

    Raises
    ------
    ConfigError
        A ``rigid``/``not_rigid`` name that neither mesh's parts have, or a name in both.
    """

    def __init__(
        self,
        meshes: PairedMeshes,
        *,
        rotation: np.ndarray,
        held: np.ndarray,
        marked: np.ndarray,
        rigid: tuple[str, ...] = (),
        not_rigid: tuple[str, ...] = (),
        still_tolerance: float,
    ) -> None:
        V_source, F_source, F_target = meshes.V_source, meshes.F_source, meshes.F_target
        pairs, source_parts, target_parts = meshes.pairs, meshes.source_parts, meshes.target_parts
        self.V_source, self.V_target = V_source, meshes.V_target
        self._rotation = np.asarray(rotation, np.float64)
        self._still_tolerance = still_tolerance
        n_s = len(V_source)
        n_sp, s_piece = meshes.source_components
        n_tp, t_piece = meshes.target_components
        self._t_piece = t_piece
        has_faces = np.zeros(n_tp, bool)
        has_faces[t_piece[F_target[:, 0]]] = True
        # Which source pieces each target piece is paired with.
        link = sp.csr_matrix((np.ones(len(pairs)), (t_piece[F_target[pairs[:, 1], 0]],
                                                    s_piece[F_source[pairs[:, 0], 0]])),
                             shape=(n_tp, n_sp))
        link.data[:] = 1.0
        s_members = sp.csr_matrix((np.ones(n_s), (s_piece, np.arange(n_s))), shape=(n_sp, n_s))
        blocked = np.zeros(n_tp, bool)
        blocked[t_piece[held]] = True
        covered = np.asarray(link.sum(axis=1)).ravel() > 0
        self.pieces = np.flatnonzero(covered & has_faces & ~blocked & (n_tp > 1))
        W = (link[self.pieces] @ s_members).tocsr()
        W.data[:] = 1.0
        self._W = W
        self._fits = MovingFits(W, V_source)
        self._members = [np.flatnonzero(t_piece == g) for g in range(n_tp)]
        if target_parts is not None or source_parts is None:
            self.names = _piece_names(target_parts, t_piece[F_target[:, 0]], n_tp)
        else:  # a target that names no parts: its pieces take their counterparts' names
            self.names = _piece_names(
                Parts(source_parts.names, source_parts.of_triangle[pairs[:, 0]]),
                t_piece[F_target[pairs[:, 1], 0]], n_tp)
        forced, never = self._overrides(rigid, not_rigid, source_parts, target_parts,
                                        F_source, F_target, s_piece, t_piece, link)
        self._forced, self._never = forced[self.pieces], never[self.pieces]
        has_marker = np.zeros(n_tp, bool)
        has_marker[t_piece[marked]] = True
        orphans = np.flatnonzero(has_faces & ~covered & ~blocked & ~has_marker)
        self._setup_orphans(orphans, covered & has_faces, F_target)

    @staticmethod
    def _overrides(rigid, not_rigid, source_parts, target_parts, F_source, F_target,
                   s_piece, t_piece, link) -> tuple[np.ndarray, np.ndarray]:
        """Target pieces forced rigid, and forced not rigid: (n_tp,) bool each."""
        both = sorted(set(rigid) & set(not_rigid))
        if both:
            raise ConfigError(f"constraints: part {quoted(both[0])} is both rigid and not_rigid")
        out = []
        for key, names in (("rigid", rigid), ("not_rigid", not_rigid)):
            mask = np.zeros(link.shape[0], bool)
            for name in names:
                hit = False
                for parts, F, piece, to_target in ((source_parts, F_source, s_piece, True),
                                                   (target_parts, F_target, t_piece, False)):
                    if parts is None or name not in parts.names:
                        continue
                    hit = True
                    pieces = np.zeros(piece.max() + 1, bool)
                    pieces[piece[F[parts.triangles(name), 0]]] = True
                    if to_target:  # target pieces paired with these source pieces
                        pieces = np.asarray(link @ pieces.astype(float)).ravel() > 0
                    mask |= pieces
                if not hit:
                    known = sorted({*(source_parts.names if source_parts else ()),
                                    *(target_parts.names if target_parts else ())})
                    raise ConfigError(
                        f"constraints {key}: no part is named {quoted(name)} (the meshes' "
                        f"parts: {', '.join(known) if known else 'none: they name no parts'})")
            out.append(mask)
        return out[0], out[1]

    def _setup_orphans(self, orphans: np.ndarray, covered: np.ndarray,
                       F_target: np.ndarray) -> None:
        """Each orphan piece's support: its nearest vertices on covered pieces."""
        self.orphans = orphans
        on_covered = np.flatnonzero(covered[self._t_piece])
        on_covered = np.intersect1d(on_covered, np.unique(F_target))
        if not len(orphans) or len(on_covered) < 3:
            self.orphans = orphans[:0]
            return
        from scipy.spatial import cKDTree  # here: most transfers have no orphan (0.1 s import)

        tree = cKDTree(self.V_target[on_covered])
        rows, cols = [], []
        k = min(ORPHAN_SUPPORT, len(on_covered))
        for row, g in enumerate(orphans):  # one query per piece, vectorised inside
            members = self._members[g]
            _, near = tree.query(self.V_target[members], k=1)
            _, around = tree.query(self.V_target[members].mean(axis=0), k=k)
            support = np.unique(np.r_[np.ravel(near), np.ravel(around)])
            rows.append(np.full(len(support), row))
            cols.append(on_covered[support])
        support = sp.csr_matrix(
            (np.ones(sum(map(len, rows))), (np.concatenate(rows), np.concatenate(cols))),
            shape=(len(orphans), len(self.V_target)))
        self._support_fits = MovingFits(support, self.V_target)

    def apply(self, X: np.ndarray, poses: np.ndarray,
              distance: np.ndarray | None = None) -> list[PieceReport]:
        """Move the target pieces of the solved poses ``X`` (P, n_t, 3, changed in place)
        rigidly, or keep them at rest, as their source counterparts move in ``poses``
        (P, n_s, 3); then carry the orphan pieces. Returns one report per pose.
        ``distance`` (P, n_s) is each source vertex's distance from rest, when the caller
        has it."""
        P = len(X)
        still = np.zeros((P, len(self.pieces)), bool)
        rigid = np.zeros((P, len(self.pieces)), bool)
        if len(self.pieces):
            if distance is None:
                distance = lengths(poses - self.V_source)
            moving = (distance > self._still_tolerance).astype(np.float64)
            still = ((self._W @ moving.T) == 0).T & ~self._never
            for j, g in enumerate(self.pieces):
                at = np.flatnonzero(still[:, j])
                if len(at):
                    X[np.ix_(at, self._members[g])] = self.V_target[self._members[g]]
            # Only the pieces that move in some pose are fitted (a shape moves few).
            fitted = np.flatnonzero(~still.all(axis=0) & ~self._never)
            fits = self._fits.fits(poses, distance)
            fits = RigidFits(fits.rotation[:, fitted], fits.centroid_rest[fitted],
                             fits.centroid_pose[:, fitted], fits.residual[:, fitted],
                             fits.radius[fitted], fits.displacement[:, fitted])
            deviation = fits.residual <= RIGID_TOLERANCE * fits.radius
            share = fits.residual <= RIGID_SHARE * fits.displacement
            rigid[:, fitted] = ~still[:, fitted] & (self._forced[fitted] | (deviation & share))
            for p in range(P):
                self._move_rigidly(X[p], fits, p, np.flatnonzero(rigid[p, fitted]), fitted)
        carried = self._carry_orphans(X)
        return [PieceReport(self._count(self.pieces[still[p]]), self._count(self.pieces[rigid[p]]),
                            carried) for p in range(P)]

    def _move_rigidly(self, X: np.ndarray, fits: RigidFits, p: int, at: np.ndarray,
                      fitted: np.ndarray) -> None:
        """Move the rigid pieces ``fitted[at]`` of pose ``p`` on the solved target ``X``
        (n_t, 3, in place). Pieces whose sources move by one rigid motion (the lower
        teeth with the jaw, an iris with its sclera) move as one: about their joint
        centroid, to where the solve put it, so they keep their places to each other."""
        if not len(at):
            return
        R, c, c_pose = fits.rotation[p, at], fits.centroid_rest[at], fits.centroid_pose[p, at]
        group = np.arange(len(at))
        if 1 < len(at) <= GROUPED_PIECES:  # beyond, each on its own (this is quadratic)
            # Piece i's motion at piece j's centroid against j's own motion there.
            at_j = np.einsum("iab,jb->ija", R, c) - np.einsum("iab,ib->ia", R, c)[:, None] \
                + c_pose[:, None]
            apart = np.linalg.norm(at_j - c_pose[None], axis=2)
            same = (apart <= RIGID_TOLERANCE * fits.radius[at][None]) & (
                np.linalg.norm(R[:, None] - R[None], axis=(2, 3)) <= RIGID_TOLERANCE)
            _, group = connected_components(sp.csr_matrix(same & same.T), directed=False)
        turn = np.matmul(np.matmul(self._rotation, R), self._rotation.T)
        for g in np.unique(group):
            ids = np.flatnonzero(group == g)
            members = np.concatenate([self._members[self.pieces[fitted[at[i]]]] for i in ids])
            rest = self.V_target[members]
            X[members] = (rest - rest.mean(axis=0)) @ turn[ids[0]].T + X[members].mean(axis=0)

    def _carry_orphans(self, X: np.ndarray) -> dict[str, int]:
        if not len(self.orphans):
            return {}
        fits = self._support_fits.fits(X)
        for j, g in enumerate(self.orphans):
            members = self._members[g]
            rest = self.V_target[members] - fits.centroid_rest[j]
            X[:, members] = (np.einsum("pij,nj->pni", fits.rotation[:, j], rest)
                             + fits.centroid_pose[:, j, None])
        return self._count(self.orphans)

    def _count(self, pieces: np.ndarray) -> dict[str, int]:
        names, counts = np.unique(np.asarray([self.names[g] for g in pieces], object),
                                  return_counts=True) if len(pieces) else ((), ())
        return {str(n): int(c) for n, c in zip(names, counts, strict=True)}


def _piece_names(parts: Parts | None, piece_of: np.ndarray, n: int) -> list[str]:
    """Each piece's name: the most common part name of its triangles (``piece_of``: the
    piece of each of the triangles ``parts`` names), else ``piece N``."""
    names = [f"piece {g}" for g in range(n)]
    if parts is None or not len(piece_of):
        return names
    counts = sp.csr_matrix((np.ones(len(piece_of)), (piece_of, parts.of_triangle)),
                           shape=(n, len(parts.names))).toarray()
    best = counts.argmax(axis=1)
    for g in np.flatnonzero(counts.sum(axis=1) > 0):
        if parts.names[best[g]]:
            names[g] = parts.names[best[g]]
    return names


#: :func:`piece_notes` names at most this many poses (a clip's would fill the summary).
NOTED_POSES = 12


def piece_notes(reports: list[PieceReport], names: list[str] | tuple[str, ...]) -> list[str]:
    """Summary lines: the poses that moved pieces rigidly, with what (at most
    :data:`NOTED_POSES` of them), and how many poses kept pieces still or carried
    pieces without a counterpart on their surface.

    Examples
    --------
    >>> piece_notes([PieceReport({"eye": 2}, {"M_Teeth": 16}, {}),
    ...              PieceReport({"eye": 2}, {}, {})], ["jawOpen", "smile"])
    ['rigid pieces: jawOpen: M_Teeth (16)', 'still pieces (exactly at rest): in 2 of 2 poses']
    """
    rigid = [f"{name}: " + ", ".join(f"{k} ({v})" for k, v in r.rigid.items())
             for name, r in zip(names, reports, strict=True) if r.rigid]
    lines = []
    if rigid:
        more = len(rigid) - NOTED_POSES
        lines.append("rigid pieces: " + "; ".join(rigid[:NOTED_POSES])
                     + (f"; and in {more} more poses" if more > 0 else ""))
    still = sum(bool(r.still) for r in reports)
    if still:
        lines.append(f"still pieces (exactly at rest): in {still} of {len(reports)} poses")
    if reports and reports[0].carried:
        lines.append("pieces with no source counterpart, carried by their surface: "
                     + ", ".join(f"{k} ({v})" for k, v in reports[0].carried.items()))
    return lines
