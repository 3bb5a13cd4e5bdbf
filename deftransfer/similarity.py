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
import itertools

import numpy as np

from .errors import MarkerError
from .options import axis_turns
from .settings import AXIS_SNAP_DEGREES

#: Markers whose spread across their second principal direction is below this
#: fraction of the first are taken as collinear: the rotation about that line is
#: then undetermined (its error grows like the inverse of this ratio).
COLLINEAR = 1e-3

#: Snapping that moves the rotation by more than this is said in one line (a target
#: truly turned by a yaw near a quarter turn would be snapped too).
SNAP_NOTE_DEGREES = 3.0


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
        return rotation_angle(self.rotation)

    def summary(self) -> str:
        """``scale 1.7, rotation 90.0 deg about x`` (for progress lines and pages)."""
        return f"scale {self.scale:.4g}, rotation {rotation_text(self.rotation)}"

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
    P_source: np.ndarray, P_target: np.ndarray, *, where: str = "markers",
) -> Similarity:
    """The similarity minimising ``sum |s R p_i + t - q_i|^2`` (Umeyama 1991).

    Parameters
    ----------
    P_source, P_target : (k, 3) float arrays
        Corresponding points (the marker vertices of the source and the target).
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
    ``s = tr(D diag(1, 1, det)) / var(p)``. Coplanar points are fine. For a
    rotation known beforehand, see :func:`fit_with_rotation`.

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
    if len(P) < 3:
        raise MarkerError(
            f"{where}: {len(P)} marker(s) cannot fix the target's scale and orientation; give "
            "at least 3 markers, not all on one line"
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
        if sv[1] < COLLINEAR * sv[0]:
            raise MarkerError(
                f"{where}: the {len(P)} {side} marker vertices lie (nearly) on one line, so the "
                "rotation about it is undetermined; add markers away from that line"
            )
    U, D, Vt = np.linalg.svd(Qc.T @ Pc / len(P))
    E = np.ones(3)
    E[2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = (U * E) @ Vt
    s = float((D * E).sum() / (Pc**2).sum(axis=1).mean())
    if not s > 0:
        raise MarkerError(
            f"{where}: the best similarity from source to target markers has scale {s:.3g}; "
            "the markers do not describe one shape (check that they are not shuffled)"
        )
    return Similarity(s, R, mu_q - s * R @ mu_p)


def similarity_residuals(
    similarity: Similarity, P_source: np.ndarray, P_target: np.ndarray
) -> np.ndarray:
    """Distances ``|similarity(p_i) - q_i|``: (k,), in the target's units."""
    return np.linalg.norm(similarity.apply(P_source) - np.asarray(P_target, np.float64), axis=1)


def rotation_angle(R: np.ndarray) -> float:
    """The angle of rotation ``R`` about its axis, in degrees (0 to 180)."""
    R = np.asarray(R, np.float64)
    # atan2 of sine and cosine: arccos alone loses half the digits near 0.
    sin = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return float(np.degrees(np.arctan2(sin, (np.trace(R) - 1.0) / 2.0)))


def rotation_axis(R: np.ndarray) -> np.ndarray:
    """The unit axis of rotation ``R`` (turning by :func:`rotation_angle` about it, right-handed).

    The identity has no axis: it gives ``(0, 0, 0)``. A half turn's axis has
    either sign; the one with its largest component positive is given.
    """
    R = np.asarray(R, np.float64)
    angle = rotation_angle(R)
    if angle < 1e-9:
        return np.zeros(3)
    if angle < 179.0:
        axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    else:  # near a half turn the skew part vanishes: R + I = 2 a a^T there
        S = (R + R.T) / 2.0 + np.eye(3)
        axis = S[:, np.argmax(np.diag(S))]
        skew = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
        if skew @ axis < 0 or (not skew.any() and axis[np.argmax(np.abs(axis))] < 0):
            axis = -axis
    return axis / np.linalg.norm(axis)


def rotation_text(R: np.ndarray) -> str:
    """``90.0 deg about x``, ``12.3 deg about (0.11, 0.99, 0.05)``, ``0.0 deg``."""
    angle = rotation_angle(R)
    text = f"{angle:.1f} deg"
    if round(angle, 1) == 0:
        return text
    axis = rotation_axis(R)
    k = int(np.argmax(np.abs(axis)))
    if abs(axis[k]) > 1 - 1e-9:
        return f"{text} about {'-' if axis[k] < 0 else ''}{'xyz'[k]}"
    return f"{text} about ({axis[0]:.2f}, {axis[1]:.2f}, {axis[2]:.2f})"


def _axis_rotations() -> np.ndarray:
    """The 24 proper rotations that map coordinate axes onto coordinate axes."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            A = np.zeros((3, 3))
            A[np.arange(3), perm] = signs
            if np.linalg.det(A) > 0:
                out.append(A)
    return np.array(out)


#: The 24 axis-aligned rotations (signed permutation matrices of determinant +1):
#: Y-up or Z-up, facing +-X, +-Y or +-Z.
AXIS_ROTATIONS = _axis_rotations()


def nearest_axis_rotation(R: np.ndarray) -> tuple[np.ndarray, float]:
    """The axis-aligned rotation nearest ``R`` and the angle between them (degrees).

    Examples
    --------
    >>> A, angle = nearest_axis_rotation(axis_rotation("x90") @ axis_rotation("z3"))
    >>> A.astype(int).tolist(), round(angle, 6)
    ([[1, 0, 0], [0, 0, -1], [0, 1, 0]], 3.0)
    """
    R = np.asarray(R, np.float64)
    # The angle between A and R grows as trace(A^T R) falls.
    best = int(np.argmax(np.einsum("kij,ij->k", AXIS_ROTATIONS, R)))
    A = AXIS_ROTATIONS[best].copy()
    return A, rotation_angle(A.T @ R)


def axis_rotation(spec: str) -> np.ndarray:
    """The rotation a text such as ``x90``, ``y-90`` or ``x90,y180`` names.

    Each item turns by its degrees about a coordinate axis (right-handed); items
    apply in the order written, about the fixed axes: ``x90,y180`` turns about x
    first. Multiples of 90 degrees give exact matrices.

    Raises
    ------
    ConfigError
        A text that is not such a list.

    Examples
    --------
    >>> axis_rotation("x90").astype(int).tolist()
    [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    """
    R = np.eye(3)
    for k, degrees in axis_turns(spec):
        quarter = degrees / 90.0
        if quarter == round(quarter):  # exact: no cos(90 deg) = 6e-17
            c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][int(round(quarter)) % 4]
        else:
            c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
        i, j = [(1, 2), (2, 0), (0, 1)][k]
        turn = np.eye(3)
        turn[i, i], turn[i, j], turn[j, i], turn[j, j] = c, -s, s, c
        R = turn @ R
    return R


def fit_with_rotation(
    P_source: np.ndarray, P_target: np.ndarray, R: np.ndarray, *, where: str = "markers",
    hint: str = "the two characters do not face the way this rotation says: use rotation "
    "'markers'",
) -> Similarity:
    """The scale and translation minimising ``sum |s R p_i + t - q_i|^2`` for a given ``R``.

    Raises
    ------
    MarkerError
        Fewer than two points, all source points at one spot, or a best scale that
        is not positive (the characters face another way than ``R`` says).
    """
    P = np.asarray(P_source, np.float64).reshape(-1, 3)
    Q = np.asarray(P_target, np.float64).reshape(-1, 3)
    if len(P) < 2:
        raise MarkerError(
            f"{where}: {len(P)} marker(s) cannot fix the target's scale; give at least 2 markers"
        )
    R = np.asarray(R, np.float64)
    mu_p, mu_q = P.mean(axis=0), Q.mean(axis=0)
    Pc, Qc = (P - mu_p) @ R.T, Q - mu_q
    var = (Pc**2).sum()
    if not var > 0:
        raise MarkerError(
            f"{where}: the {len(P)} source marker vertices are all at one spot, so the "
            "scale is undetermined; spread the markers over the body"
        )
    s = float((Pc * Qc).sum() / var)
    if not s > 0:
        raise MarkerError(
            f"{where}: the best similarity from source to target markers has scale {s:.3g}; "
            + hint
        )
    return Similarity(s, R, mu_q - s * R @ mu_p)


@dataclasses.dataclass(frozen=True, eq=False)
class RestFit:
    """The rest-pose similarity a correspondence uses, and how its rotation was chosen.

    Attributes
    ----------
    similarity : Similarity
        The one used.
    fit : Similarity or None
        The markers' least-squares fit (None where the markers cannot fix a
        rotation, as two markers cannot; only ``rotation: none`` or a given
        rotation works then).
    choice : {"axis-aligned", "fit", "none", "given"}
        ``auto`` gives "axis-aligned" (the fit lay within the snapping angle of
        an axis-aligned rotation, which is used exactly) or "fit".
    spec : str
        The ``rotation`` setting it was made with.
    """

    similarity: Similarity
    fit: Similarity | None
    choice: str
    spec: str

    @property
    def moved_degrees(self) -> float:
        """How far the rotation used lies from the markers' fit (0 for the fit itself)."""
        if self.fit is None:
            return 0.0
        return rotation_angle(self.similarity.rotation.T @ self.fit.rotation)

    def summary(self) -> str:
        """``scale 1.26, rotation 0.0 deg (axis-aligned; the markers' fit 1.4 deg)``."""
        fit = "" if self.fit is None else f"the markers' fit {self.fit.angle_degrees:.1f} deg"
        why = {
            "axis-aligned": f"axis-aligned; {fit}",
            "fit": "the markers' fit" + ("" if self.spec == "markers" else
                                          "; no axis-aligned rotation near it"),
            "none": "none" + (f"; {fit}" if fit else ""),
            "given": f"given as {self.spec}" + (f"; {fit}" if fit else ""),
        }[self.choice]
        return f"{self.similarity.summary()} ({why})"

    def to_dict(self) -> dict:
        """For a correspondence file's statistics and the pages."""
        return {
            "choice": self.choice,
            "setting": self.spec,
            "fit": None if self.fit is None else self.fit.to_dict(),
            "moved_degrees": self.moved_degrees,
            "summary": self.summary(),
        }


def rest_similarity(
    P_source: np.ndarray, P_target: np.ndarray, *, rotation: str = "auto",
    snap_degrees: float = AXIS_SNAP_DEGREES, where: str = "markers",
) -> RestFit:
    """The rest-pose similarity from source to target markers, its rotation chosen by ``rotation``.

    Parameters
    ----------
    P_source, P_target : (k, 3) float arrays
        The marker vertices of the source and the target.
    rotation : str
        ``"auto"``: the markers' fit (:func:`fit_similarity`), snapped to the
        nearest axis-aligned rotation when within ``snap_degrees`` of it
        (characters modelled in one frame, or Y-up against Z-up, whose fit is off
        only by their difference in proportions), with the scale and translation
        fitted again for it; ``"markers"``: the fit as it is; ``"none"``: no
        rotation; or turns about axes (:func:`axis_rotation`, e.g. ``"x90"``).
    snap_degrees : float
        The snapping angle of ``"auto"``.

    Raises
    ------
    MarkerError
        As :func:`fit_similarity` (``auto``, ``markers``) or :func:`fit_with_rotation`.

    Examples
    --------
    >>> P = np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]])
    >>> tilt = axis_rotation("x90") @ axis_rotation("y4")  # Z-up, 4 deg off
    >>> rest = rest_similarity(P, 2 * P @ tilt.T)
    >>> rest.choice, rest.similarity.summary()
    ('axis-aligned', 'scale 1.997, rotation 90.0 deg about x')
    """
    spec = str(rotation)
    try:
        fit = fit_similarity(P_source, P_target, where=where)
    except MarkerError:
        if spec in ("auto", "markers"):
            raise
        fit = None
    if spec == "markers" or spec == "auto" and fit is not None and (
        nearest_axis_rotation(fit.rotation)[1] > snap_degrees
    ):
        return RestFit(fit, fit, "fit", spec)
    if spec == "auto":
        R, choice = nearest_axis_rotation(fit.rotation)[0], "axis-aligned"
    elif spec == "none":
        R, choice = np.eye(3), "none"
    else:
        R, choice = axis_rotation(spec), "given"
    hint = ("the two characters do not face the same way: use rotation 'auto' or 'markers'"
            if choice == "none" else
            "the two characters do not face the way this rotation says: use rotation 'auto' "
            "or 'markers'")
    return RestFit(fit_with_rotation(P_source, P_target, R, where=where, hint=hint), fit,
                   choice, spec)
