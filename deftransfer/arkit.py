"""ARKit's 52 blendshape names and how the template's shapes make them.

ARKit (Apple's face tracking, also Live Link Face, VRM, Unreal and Unity rigs) names 52
shapes; the ICT FaceKit model that the bundled template comes from (:mod:`deftransfer.io.template`)
names 53, the same set with ``_L``/``_R`` halves where ARKit has ``Left``/``Right``, and two
halves (``browInnerUp``, ``cheekPuff``) where ARKit has one shape: those are summed. Both
name the sides the character's own (ARKit's ``eyeBlinkLeft`` closes the face's own left eye,
as ICT's ``eyeBlink_L`` does). ``tongueOut`` has no ICT shape.

>>> len(ARKIT_NAMES), ARKIT_FROM_ICT["browInnerUp"], ARKIT_FROM_ICT["eyeBlinkLeft"]
(52, ('browInnerUp_L', 'browInnerUp_R'), ('eyeBlink_L',))
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from .similarity import fit_similarity

#: ARKit's 52 blendshape names (ARFaceAnchor.BlendShapeLocation), alphabetical.
ARKIT_NAMES: tuple[str, ...] = (
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "eyeBlinkLeft", "eyeBlinkRight",
    "eyeLookDownLeft", "eyeLookDownRight", "eyeLookInLeft", "eyeLookInRight", "eyeLookOutLeft",
    "eyeLookOutRight", "eyeLookUpLeft", "eyeLookUpRight", "eyeSquintLeft", "eyeSquintRight",
    "eyeWideLeft", "eyeWideRight", "jawForward", "jawLeft", "jawOpen", "jawRight", "mouthClose",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthFrownLeft", "mouthFrownRight", "mouthFunnel",
    "mouthLeft", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthPressLeft", "mouthPressRight",
    "mouthPucker", "mouthRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower",
    "mouthShrugUpper", "mouthSmileLeft", "mouthSmileRight", "mouthStretchLeft",
    "mouthStretchRight", "mouthUpperUpLeft", "mouthUpperUpRight", "noseSneerLeft",
    "noseSneerRight", "tongueOut",
)

#: Shapes that are one in ARKit and two halves in the ICT model (their sum is the shape).
SUMMED = ("browInnerUp", "cheekPuff")


def _ict_names(arkit: str) -> tuple[str, ...]:
    if arkit == "tongueOut":
        return ()
    if arkit in SUMMED:
        return (f"{arkit}_L", f"{arkit}_R")
    for side, suffix in (("Left", "_L"), ("Right", "_R")):
        # jawLeft/mouthLeft are motions to one side, not halves: ICT keeps their names.
        if arkit.endswith(side) and arkit not in ("jawLeft", "jawRight", "mouthLeft",
                                                   "mouthRight"):
            return (arkit[: -len(side)] + suffix,)
    return (arkit,)


#: ARKit name -> the ICT model's shapes whose sum makes it (empty: the model has none).
ARKIT_FROM_ICT: dict[str, tuple[str, ...]] = {name: _ict_names(name) for name in ARKIT_NAMES}


@dataclasses.dataclass(frozen=True)
class NamedShapes:
    """Shapes as offsets from the neutral, named for output, with what is missing and derived.

    Attributes
    ----------
    names : tuple of str
        The output shapes' names, in order.
    offsets : (k, n, 3) float64 array
        Each shape's offsets from the neutral vertices.
    missing : tuple of str
        Names of the set that the template cannot make (its data lacks a part of them).
    derived : dict of str to str
        Output name -> how it was derived (mirrored halves), for the names that are.
    """

    names: tuple[str, ...]
    offsets: np.ndarray
    missing: tuple[str, ...]
    derived: dict[str, str]


def arkit_shapes(offsets: Mapping[str, np.ndarray], *, derived: Mapping[str, str] | None = None,
                 names: str = "arkit") -> NamedShapes:
    """The template's shapes named as ARKit's (``names="arkit"``) or as the ICT model's ("ict").

    Parameters
    ----------
    offsets : mapping of str to (n, 3) float array
        The template's shapes by ICT name, as offsets from the neutral.
    derived : mapping of str to str, optional
        ICT name -> how that shape was derived (it is not the model's own).
    names : {"arkit", "ict"}
        ARKit's 52 names (halves summed; shapes of which a half is missing are missing),
        or the ICT names as they are (missing: the model's ARKit-set shapes not given).

    Returns
    -------
    NamedShapes

    Raises
    ------
    ValueError
        ``names`` neither "arkit" nor "ict".

    Examples
    --------
    >>> z = np.zeros((2, 3))
    >>> s = arkit_shapes({"browInnerUp_L": z + 1, "browInnerUp_R": z + 2, "jawOpen": z})
    >>> s.names, s.offsets[0, 0].tolist(), len(s.missing)
    (('browInnerUp', 'jawOpen'), [3.0, 3.0, 3.0], 50)
    """
    derived = dict(derived or {})
    if names == "ict":
        order = tuple(sorted(offsets))
        wanted = sorted({n for parts in ARKIT_FROM_ICT.values() for n in parts})
        missing = tuple([n for n in wanted if n not in offsets] + ["tongueOut"])
        return NamedShapes(order, _stacked([offsets[n] for n in order], offsets), missing,
                           {n: derived[n] for n in order if n in derived})
    if names != "arkit":
        raise ValueError(f"names must be 'arkit' or 'ict', not {names!r}")
    made: list[str] = []
    stacks: list[np.ndarray] = []
    notes: dict[str, str] = {}
    for arkit, parts in ARKIT_FROM_ICT.items():
        if not parts or any(p not in offsets for p in parts):
            continue
        made.append(arkit)
        stacks.append(np.sum([np.asarray(offsets[p], np.float64) for p in parts], axis=0))
        how = [f"{p} {derived[p]}" for p in parts if p in derived]
        if how:
            notes[arkit] = "; ".join(how)
    missing = tuple(n for n in ARKIT_NAMES if n not in made)
    return NamedShapes(tuple(made), _stacked(stacks, offsets), missing, notes)


def _stacked(arrays: Sequence[np.ndarray], offsets: Mapping[str, np.ndarray]) -> np.ndarray:
    if arrays:
        return np.stack([np.asarray(a, np.float64) for a in arrays])
    n = len(next(iter(offsets.values()))) if offsets else 0
    return np.zeros((0, n, 3))


def marker_shortfall(M: np.ndarray, *, V_template: np.ndarray, landmarks: np.ndarray,
                     landmark_names: Sequence[str], minimum: int) -> str | None:
    """What a marker set lacks to place the template on a head, or None if nothing.

    Parameters
    ----------
    M : (k, 2) int array
        Marker pairs, template vertex first.
    V_template : (n, 3) float array
        The template's vertices (its own left is +x).
    landmarks : (68,) int array
        The template's landmark vertices.
    landmark_names : sequence of str
        Their names, for the message.
    minimum : int
        The fewest pairs accepted.

    Returns
    -------
    str or None
        "12 pairs, at least 20 are needed ..." or "none on the face's left ...", naming
        landmarks not yet given.

    Examples
    --------
    >>> V = np.array([[-1.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> marker_shortfall(np.array([[0, 0], [2, 1]]), V_template=V, landmarks=np.arange(3),
    ...                  landmark_names=["a", "b", "c"], minimum=2)
    "none on the face's left (+x); give some of: b"
    """
    given = set(np.asarray(M, np.int64).reshape(-1, 2)[:, 0].tolist())
    left_out = [name for v, name in zip(landmarks.tolist(), landmark_names, strict=True)
                if v not in given]
    x = V_template[sorted(given), 0] if given else np.zeros(0)
    span = float(np.ptp(V_template[:, 0])) * 1e-3
    for side, on in (("left (+x)", x > span), ("right (-x)", x < -span)):
        if not on.any():
            sided = [name for v, name in zip(landmarks.tolist(), landmark_names, strict=True)
                     if v not in given and (V_template[v, 0] > span) == side.startswith("left")
                     and abs(V_template[v, 0]) > span]
            return f"none on the face's {side}; give some of: {_listed(sided)}"
    if len(given) < minimum:
        return (f"{len(given)} template vertices marked, at least {minimum} are needed "
                f"(the 68 landmarks are best); not given: {_listed(left_out)}")
    return None


def _listed(names: Sequence[str], limit: int = 6) -> str:
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def head_misfit(P_template: np.ndarray, P_target: np.ndarray) -> float:
    """How far the marked target points are from the template's after the best similarity:
    the rms residual over the template points' rms spread (0: the same shape, any frame).

    The pairs that do not fit the others (the marker checks' outliers, which get their
    own warning) are left out: one wrong pair among 68 is a wrong pair, not a target
    that is no head.

    >>> P = np.random.default_rng(0).normal(size=(10, 3))
    >>> round(head_misfit(P, 3 * P + 1), 9)
    0.0
    """
    from .diagnostics.marker_checks import marker_fit

    P, Q = np.asarray(P_template, np.float64), np.asarray(P_target, np.float64)
    pairs = np.repeat(np.arange(len(P))[:, None], 2, axis=1)
    fit = marker_fit(V_source=Q, V_target=P, markers=pairs, size=1.0)
    if fit is not None:
        P, Q = P[fit.inliers], Q[fit.inliers]
    fit = fit_similarity(Q, P)  # the target into the template's frame and size
    moved = fit.apply(Q)
    spread = np.sqrt(((P - P.mean(0)) ** 2).sum(1).mean())
    return float(np.sqrt(((moved - P) ** 2).sum(1).mean()) / spread)


def landmark_order(V_template: np.ndarray, landmarks: np.ndarray) -> list[int]:
    """The order the guided picker asks for the template's landmarks in on a symmetric
    pair of heads: those on the face's right (-x) and middle first, then the left, each
    side in the landmarks' own order, so that after one side the mirror helper places the
    other.

    >>> V = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [2, 0, 0]])
    >>> landmark_order(V, np.array([0, 1, 2, 3]))
    [1, 2, 0, 3]
    """
    x = np.asarray(V_template, np.float64)[np.asarray(landmarks, np.int64), 0]
    middle = float(np.ptp(np.asarray(V_template, np.float64)[:, 0])) * 1e-3
    return np.argsort(x > middle, kind="stable").tolist()
