"""The rest-pose similarity between two characters, fitted to their markers.

A target is rarely the source's size or in its frame (a Z-up export, a scan in
its scanner's coordinates). The similarity ``x -> s R x + t`` that best maps the
source's marker vertices onto the target's says how: the correspondence deforms
the source *after* this map, so its identity energy means "no deformation beyond
the similarity", and the transfer expresses source deformations in the target's
frame through ``R`` (``R S R^T``) and moves the target by ``s R`` times the
source's motion.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .errors import MarkerError

#: Markers whose spread across their second principal direction is below this
#: fraction of the first are taken as collinear: the rotation about that line is
#: then undetermined (its error grows like the inverse of this ratio).
COLLINEAR = 1e-3


@dataclasses.dataclass(frozen=True, eq=False)
class Similarity:
    """``x -> scale * rotation @ x + translation``.

    Attributes
    ----------
    scale : float
        Positive.
    rotation : (3, 3) float array
        Proper rotation (determinant +1).
    translation : (3,) float array
    """

    scale: float = 1.0
    rotation: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale", float(self.scale))
        object.__setattr__(self, "rotation", np.asarray(self.rotation, np.float64).reshape(3, 3))
        object.__setattr__(self, "translation",
                           np.asarray(self.translation, np.float64).reshape(3))

    def apply(self, V: np.ndarray) -> np.ndarray:
        """Points ``V (..., 3)`` mapped by the similarity."""
        return self.apply_vectors(V) + self.translation

    def apply_vectors(self, D: np.ndarray) -> np.ndarray:
        """Displacements ``D (..., 3)`` mapped by the linear part ``s R``."""
        return self.scale * (np.asarray(D, np.float64) @ self.rotation.T)

    def inverse(self) -> Similarity:
        R_inv = self.rotation.T
        return Similarity(1.0 / self.scale, R_inv, -(R_inv @ self.translation) / self.scale)

    def then(self, other: Similarity) -> Similarity:
        """The similarity ``other(self(x))``."""
        return Similarity(
            self.scale * other.scale,
            other.rotation @ self.rotation,
            other.apply(self.translation),
        )

    @property
    def angle_degrees(self) -> float:
        """The rotation's angle about its axis, in degrees (0 to 180)."""
        R = self.rotation
        # atan2 of sine and cosine: arccos alone loses half the digits near 0.
        sin = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
        return float(np.degrees(np.arctan2(sin, (np.trace(R) - 1.0) / 2.0)))

    def summary(self) -> str:
        """``scale 1.7, rotation 93.4 deg`` (for progress lines and pages)."""
        return f"scale {self.scale:.4g}, rotation {self.angle_degrees:.1f} deg"

    def to_dict(self) -> dict:
        return {
            "scale": self.scale,
            "rotation": self.rotation.tolist(),
            "translation": self.translation.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Similarity:
        return cls(d["scale"], d["rotation"], d["translation"])


def fit_similarity(
    P_source: np.ndarray, P_target: np.ndarray, *, rotation: bool = True,
    where: str = "markers",
) -> Similarity:
    """The similarity minimising ``sum |s R p_i + t - q_i|^2`` (Umeyama 1991).

    Parameters
    ----------
    P_source, P_target : (k, 3) float arrays
        Corresponding points (the marker vertices of the source and the target).
    rotation : bool
        False: ``R`` is the identity (both point sets are in one frame); only the
        scale and the translation are fitted.
    where : str
        What the points are, for messages.

    Returns
    -------
    Similarity

    Raises
    ------
    MarkerError
        Fewer than three points, or points (nearly) on one line or at one spot on
        either side: the rotation is then undetermined.

    Notes
    -----
    S. Umeyama, "Least-squares estimation of transformation parameters between
    two point patterns", IEEE PAMI 13(4), 1991, Eq. 38-42: with the centred point
    sets' cross-covariance ``U D V^T``, ``R = U diag(1, 1, det(U V^T)) V^T``,
    ``s = tr(D diag(1, 1, det)) / var(p)``. Coplanar points are fine.

    Examples
    --------
    >>> P = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> fit = fit_similarity(P, 2 * P + 1)
    >>> round(fit.scale, 12), round(fit.angle_degrees, 6)
    (2.0, 0.0)
    """
    P = np.asarray(P_source, np.float64).reshape(-1, 3)
    Q = np.asarray(P_target, np.float64).reshape(-1, 3)
    if len(P) != len(Q):
        raise ValueError(f"{len(P)} source points but {len(Q)} target points")
    if len(P) < (3 if rotation else 2):
        raise MarkerError(
            f"{where}: {len(P)} marker(s) cannot fix the target's scale and orientation; give "
            + ("at least 3 markers, not all on one line" if rotation else "at least 2 markers")
        )
    mu_p, mu_q = P.mean(axis=0), Q.mean(axis=0)
    Pc, Qc = P - mu_p, Q - mu_q
    for side, X in (("source", Pc), ("target", Qc)):
        sv = np.linalg.svd(X, compute_uv=False)
        if not sv[0] > 0:
            raise MarkerError(
                f"{where}: the {len(P)} {side} marker vertices are all at one spot, so the "
                "scale is undetermined; spread the markers over the body"
            )
        if rotation and sv[1] < COLLINEAR * sv[0]:
            raise MarkerError(
                f"{where}: the {len(P)} {side} marker vertices lie (nearly) on one line, so the "
                "rotation about it is undetermined; add markers away from that line"
            )
    if rotation:
        U, D, Vt = np.linalg.svd(Qc.T @ Pc / len(P))
        E = np.ones(3)
        E[2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
        R = (U * E) @ Vt
        s = float((D * E).sum() / (Pc**2).sum(axis=1).mean())
    else:
        R = np.eye(3)
        s = float((Pc * Qc).sum() / (Pc**2).sum())
    if not s > 0:
        hint = ("the two characters do not face the same way: use rotation 'markers'"
                if not rotation else "the markers do not describe one shape (check that they "
                "are not shuffled)")
        raise MarkerError(
            f"{where}: the best similarity from source to target markers has scale {s:.3g}; "
            + hint
        )
    return Similarity(s, R, mu_q - s * R @ mu_p)


def similarity_residuals(
    similarity: Similarity, P_source: np.ndarray, P_target: np.ndarray
) -> np.ndarray:
    """Distances ``|similarity(p_i) - q_i|``: (k,), in the target's units."""
    return np.linalg.norm(similarity.apply(P_source) - np.asarray(P_target, np.float64), axis=1)
