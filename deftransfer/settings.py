"""Every default weight, tolerance and solver choice, in one place.

A :class:`Settings` is recorded in each correspondence file, so a result can be
reproduced. Override it from a YAML ``settings:`` mapping (a config's or a
``--settings`` file's) or from command-line flags.

(Over 600 lines, on purpose: it is the one place every default, tolerance and option is
declared, each with the measurement or reason behind it, and nearly all of it is those
declarations and their documentation; split, a reader would look in several files for
a default. tests/test_architecture.py lists it among the sizes it allows.)
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from .errors import ConfigError, quoted
from .options import (
    Flag,
    axis_turns,
    count,
    from_mapping,
    listed,
    option,
    positive,
    replaced,
    scale_or_auto,
    schedule,
    tolerance,
    vertex,
    vertex_pair,
    words,
)

if TYPE_CHECKING:  # NumPy is imported where it is used: --help and --version need none
    import numpy as np

#: A triangle with ``2 * area < DEGENERATE_AREA * longest_edge**2`` has no usable
#: frame and is left out of every energy (relative, so it does not depend on units).
#: A frame's condition number is about the inverse of this ratio and a solve's grows
#: faster still, so any round-off in such a triangle's shape, down to the rounding of
#: a change of units, moves the result: with the low-poly dog's two slivers (3.8e-6)
#: in the transfer, scaling every input by 1000 moved its poses by 5e-6 of its size
#: (by 0.001: 4e-5; 1e-5 and 5e-5 with SuperLU), and a source sliver of 1e-5 moved the
#: deformed source by 4e-8 to 2e-7. Just above this bound it is at most 3e-10 (the dog
#: with a sliver added on either side). Real meshes stay above it: the paper's have
#: at least 3.6e-3 (an equilateral triangle 0.87); of the reference data only the
#: dog's two slivers are below.
DEGENERATE_AREA = 1e-3

#: A source triangle flatter than this (but not degenerate) has a deformation
#: gradient dominated by the non-affine part of the pose (its error grows like
#: 1 / height): in the transfer it takes the mean gradient of its regular neighbours.
SLIVER_AREA = 1e-2

#: ``rotation: auto`` uses the axis-aligned rotation nearest the markers' fit when
#: the fit lies within this angle of it. Characters modelled in one frame give fits
#: that are off by their difference in proportions only: 1.4 deg (cat -> lion), 8.4
#: (horse -> camel), 12.3 (low-poly cat -> dog), 18.5 (the demo); the face case,
#: truly turned 30 deg off an axis, fits 30.05 deg from the nearest one. 25 sits
#: between, with a margin on both sides (docs/reference: every pair's figure).
AXIS_SNAP_DEGREES = 25.0

#: Triangle matching asks this many nearest centroids first, and more only for
#: the triangles none of them fits (the result does not depend on it).
MATCH_CANDIDATES = 4

#: ``still: true`` means source vertices that move less than this fraction of the
#: source's size (:func:`deftransfer.geometry.surface_size`) stand still: it takes in
#: the round-off of exported blendshapes (ICT FaceKit: 1e-18 to 1e-12 units on a
#: 42-unit face) and nothing a viewer could see.
STILL_TOLERANCE = 1e-6

#: A piece of the source (a connected part: a tooth, an eyeball) moves rigidly in a pose
#: when its best rigid motion leaves an RMS residual of at most this fraction of the
#: piece's RMS radius (and of at most RIGID_SHARE of its RMS displacement); its target
#: counterpart then moves rigidly too (:mod:`deftransfer.rigid`). The ICT head's lower
#: teeth deviate 0.4 to 0.9 % of their radius in jawOpen (a linear blendshape of a
#: turn), a turned eyeball 0; lash strips riding on a closing lid 8 %, a lid 10 % or more.
RIGID_TOLERANCE = 0.02

#: ... and the residual is at most this fraction of the piece's RMS displacement: a piece
#: that barely moves, unevenly (the ICT lash strips in mouthSmile_R: residual 40 % of
#: their motion), deforms rather than moves. The teeth in jawOpen: 0.3 %.
RIGID_SHARE = 0.1

#: Contacts (:mod:`deftransfer.contacts`): two source vertices of one piece are in
#: contact in a pose when it brings them within this fraction of the source's size of
#: each other (the ICT head's lids in a blink: 0.18 % median, 0.3 % at most) ...
CONTACT_DISTANCE = 0.003

#: ... having been at least this fraction of its size apart at rest (the ICT eye opens
#: 0.5 to 2.2 %; less would take vertices a seam duplicates, or neighbours) ...
CONTACT_MIN_WIDTH = 0.005

#: ... and their gap has shrunk to at most this fraction of its rest width.
CONTACT_GAP_RATIO = 0.2

#: Contacts closer together than this fraction of the source's size are constrained one
#: for all (the closest first): the surface between them follows, and each costs a
#: back-substitution (the ICT lid margin: 75 pairs, 12 at this spacing).
CONTACT_SPACING = 0.004

#: The sparse factorisations ``solver`` and ``--solver`` accept (see :mod:`deftransfer.linalg`).
SOLVERS = (
    "auto", "cvxopt", "splu", "splu-metis", "qdldl", "cholespy", "pardiso",
    "cholmod", "cholmod-supernodal", "cholmod-simplicial",
)

#: Warm-started PCG stops when every column's residual ``|b - A x|`` is at most this
#: times ``|b|`` (the true residual, recomputed at the end). 1e-10 keeps the
#: correspondence's matched pairs; 1e-6 changed them (docs/benchmarks.md).
PCG_RTOL = 1e-10

#: PCG iterations (one back-substitution each) before it gives up and factorises anew.
PCG_MAX_ITERATIONS = 20

#: The backends (:mod:`deftransfer.linalg`) for which a back-substitution is cheap enough
#: next to a numeric refactorisation that warm-started PCG can pay (SuperLU: measured in
#: docs/benchmarks.md; CHOLMOD refactorises in about six of its solves, so PCG cannot
#: pay there).
WARM_START_BACKENDS = ("splu", "splu-metis")

#: A closest-point step is solved by warm-started PCG (where the backend is in
#: :data:`WARM_START_BACKENDS`) when its weight ``w_C`` is at most this times the weight
#: of the last factorised matrix: the preconditioned system's condition number is then
#: at most about this ratio (see :func:`deftransfer.linalg.preconditioned_cg`).
WARM_START_RATIO = 5.0

#: ... and when that factorised weight is at least this: the deformed source then lies on
#: the target, and a step only refines it. Earlier steps move it far, so a difference of
#: a solve at PCG_RTOL can change a later step's closest points: with PCG from the
#: w_C = 50 step on, the 269k-triangle horse's correspondence lost 1 of its 282,449 pairs
#: (deformed source 5e-5 apart); from this weight on, its pairs stay identical.
WARM_START_MIN_WEIGHT = 1000.0

#: ... and, by default, for systems of at least this many unknowns: below it a
#: factorisation costs too little (the demo's 6.1k unknowns: 9 % more CPU with PCG; the
#: cat's 21.6k: 7 % less, the horse's 25k: 9 % less, the 269k horse's 404k: 11 % less).
WARM_START_MIN_SIZE = 20_000

#: How the transfer weighs its correspondence pairs (``pair_weight``; see :class:`Settings`).
PAIR_WEIGHTS = ("count", "area")

#: The frame rate of a sequence of poses when nothing says it (the glb animation's, the
#: MDD times', the animation page's), frames per second.
DEFAULT_FPS = 30.0

#: A factorisation with SciPy's SuperLU slower than this (seconds) while cvxopt is not
#: installed gets one note saying that ``pip install "deftransfer[fast]"`` (cvxopt's
#: CHOLMOD, 4-5x faster on scan-sized meshes; GPL-3) would speed it up.
SLOW_FACTORISATION_SECONDS = 5.0

#: Poses transferred per batch (one sparse solve with 3 x this many right-hand sides);
#: a transfer reads, solves and writes its results a batch at a time, so its memory does
#: not grow with the number of poses.
POSE_BATCH = 16

#: The most frames the animation page of a transfer shows (evenly spaced, the page says
#: so), and the most poses that get a page each (a longer clip gets none, and its index
#: says so): a Plotly page of thousands of frames of a 20k-vertex mesh does not load. The
#: animation of 200 horse and camel frames is a 200 MB page that takes about 1 GB to
#: build (most of a transfer's peak memory), so a longer clip's page is no larger.
PAGE_FRAMES = 200

# Meshes of many pieces (deftransfer.pieces): a whole head's eyeballs, teeth, lashes.

#: An unmarked source piece is carried by the similarity that best maps the marked
#: surface near it: the surface's vertices within this many piece diameters (beyond
#: the nearest one) of the piece's centroid. 1 takes in a tooth's gums and lips, an
#: eyeball's socket and lids (the ICT head: 40 to 400 vertices a piece).
PIECE_CARRY_RADIUS = 1.0
#: Pieces paired by size and place (no name pairs them) are no counterparts when their
#: cost ``|c_s - c_t| / sqrt(r_s r_t) + |log(r_s / r_t)|`` (centroids c, RMS sizes r,
#: after the carry) is above this: 1.5 is a centroid 1.5 sizes away, or one piece 4.5
#: times the other's size. The ICT head's remeshed teeth pair at 0.02 to 0.3.
PIECE_MATCH_MAX_COST = 1.5
#: A source piece that could swap its target piece with another's (or take an unpaired
#: one) for at most this fraction more cost matches both "equally well": a warning names
#: both and the one chosen. (The ICT head's lash strips lie stacked, 3 to 5 % apart.)
PIECE_TIE = 0.05
#: A target piece left without counterpart joins a marked source surface's counterpart
#: when the median distance of its vertices to that surface (aligned by the markers) is
#: at most this fraction of its RMS size: a target cut in two where the source is one
#: surface. A hat 0.5 sizes off the head, or a prop, is not taken in.
PIECE_COVER = 0.5
#: A piece fitted to its counterpart without markers is also pulled to where its fit
#: started with this weight (in the units of ``w_closest``, so 1e-3 of the first step's
#: 10 and 2e-6 of the last's 5000): nothing else pins a piece none of whose vertices
#: finds a closest point.
PIECE_HOLD = 1e-2

# Marker checks (deftransfer.diagnostics). Distances are fractions of the target's
# size (geometry.surface_size); the figures they were set from are in the README.

#: Warn when more than this fraction of the target's triangles has no source partner.
UNMATCHED_WARN = 0.01
#: Warn when the deformed source's mean (or 95th percentile) closest-point distance
#: to the target is above these.
FAR_MEAN_WARN = 0.005
FAR_P95_WARN = 0.015
#: A marker pair of k is an outlier when its rest-pose residual is above both the
#: others' median + OUTLIER_MAD robust deviations and OUTLIER_RATIO + OUTLIER_RATIO_SPREAD / k
#: times their median. Set from scripts/outlier_rates.py: random subsets of 6 to 40 pairs
#: of every good marker file need up to 5.6 (40 pairs), 7.1 (20) and 8.9 (10, the demo's
#: creatures of unlike proportions) times the median to pass 1000 of 1000 draws, while a
#: target moved to a random vertex in the whole files is 6.8 (cat -> dog's 41 pairs) to 15
#: times it (with 3 for any k, 1 to 3 % of such draws of good files warned).
OUTLIER_MAD = 7.0
OUTLIER_RATIO = 5.3
OUTLIER_RATIO_SPREAD = 44.0
#: Indices shifted by one, or the columns swapped, are named as the mistake when
#: the markers read that way fit max(ALTERNATIVE_FIT_RATIO, 1 + ALTERNATIVE_FIT_SPREAD / k)
#: times better (RMS rest-pose residual of k pairs): the ratio of two fits of few pairs
#: scatters widely (correct files of 10 to 15 pairs read wrongly fit up to 1.5 times
#: better), so a small file needs a wider margin.
ALTERNATIVE_FIT_RATIO = 1.25
ALTERNATIVE_FIT_SPREAD = 8.0
#: Files of fewer pairs are not compared with their 1-based or swapped reading (correct
#: ones of 3 to 9 pairs fit those up to 50 times better); a note says so instead.
MIN_CHECKED_PAIRS = 10
#: Left and right mixed up, when both meshes have a mirror plane (deftransfer.symmetry;
#: the source's mapped by the markers' rotation, within MIRROR_PLANE_ANGLE degrees of
#: the target's, orients it): a pair whose ends lie on opposite sides, each farther than
#: MIRROR_SIDE of its mesh's size from the plane, while more than MIRROR_AGREE of the
#: pairs that far on both meshes lie on one side, and whose target's mirror vertex fits
#: (better, and within the outlier bound). Good pairs cross the planes by at most 0.6 %
#: (the demo's; the reference files' 0.1 %); a half-width is 6 to 8 %.
MIRROR_SIDE = 0.015
MIRROR_AGREE = 0.5
MIRROR_PLANE_ANGLE = 20.0
#: Fewer markers than this on a source part leave its size or orientation loose.
MIN_PART_MARKERS = 3
#: A source part has too few markers when more than COVERAGE_WARN of its vertices are
#: farther than COVERAGE_DISTANCE (a fraction of the part's size) from all its markers.
COVERAGE_DISTANCE = 0.15
COVERAGE_WARN = 0.10

# The marker picker (deftransfer.web.picker).

#: A connected piece of a mesh starts unpickable in the picker (shown, but clicks go
#: to the surface around it) when its centroid lies inside the convex hull of the largest
#: piece and its RMS radius is under this fraction of that one's: the ICT head's eyes,
#: teeth and lashes are 0.07 to 0.17 of its skin's, the gums and tongue 0.37.
INNER_PART_SIZE = 0.4


@dataclasses.dataclass(frozen=True)
class Settings:
    """Solver settings. The defaults are the paper's and the original implementation's.

    Attributes
    ----------
    w_smooth : float
        w_S, weight of the smoothness energy E_S (paper Eq. 11; 1.0).
    w_identity : float
        w_I, weight of the identity energy E_I (paper Eq. 12; 0.001).
    w_closest : tuple of float
        The w_C schedule of the progressive closest-point iterations (paper Sec. 5:
        0 first, then increasing). The original's 8 steps are the default.
        Distances in E_C are measured in units of the target's bounding-box
        diagonal, so the weights do not depend on the meshes' units.
    closest_point : {"surface", "vertex"}
        "surface": the closest valid point on the target surface (target normal
        within ``max_normal_angle`` of the deformed source vertex normal);
        "vertex": the closest valid target vertex (the original implementation).
    closest_point_neighbours : int
        How many candidates the closest-point search tests: the target triangles
        with the nearest centroids ("surface"), or the nearest vertices ("vertex").
    match_max_distance : float
        Triangle matching cut-off, as a fraction of the target's bounding-box diagonal.
    max_normal_angle : float
        Degrees; closest points and matched triangles need normals closer than this.
    pair_weight : {"count", "area"}
        How the transfer (paper Sec. 4) weighs each target triangle's term:
        "count", once per correspondence pair (the paper's sum over pairs); "area",
        by the triangle's area over the mean area, shared among its pairs, so the
        energy is an integral over the target's surface and does not depend on
        how finely each region is meshed. Only the transfer matrix changes: a
        transfer may override it (see :func:`deftransfer.transfer.triangle_weights`).
    solver : str
        Sparse factorisation, one of :data:`SOLVERS` (see :mod:`deftransfer.linalg`).
        "auto" takes CHOLMOD when scikit-sparse is importable, else SuperLU on a
        METIS ordering for large systems when pymetis is, else SciPy's SuperLU.
    rotation : str
        The rotation of the rest-pose similarity (source -> target frame), see
        :func:`deftransfer.similarity.rest_similarity`. "auto": the markers'
        least-squares fit, snapped to the nearest axis-aligned rotation (same
        frame, Y-up against Z-up, facing another axis) when within
        ``AXIS_SNAP_DEGREES`` of it: a fit between characters of other
        proportions is off by some degrees (8.4 for the paper's horse and camel),
        which would tilt every result. "markers": the fit as it is, for a target
        in an arbitrary orientation (a scan). "none": no rotation. Or turns about
        axes, such as "x90" or "x90,y180", for a pair whose fit misleads. Scale
        and placement come from the markers in every case.
    """

    w_smooth: float = option(
        1.0, "w_S, the weight of the smoothness energy E_S (paper Eq. 11)",
        flags=(Flag("--w-smooth", parse=positive, metavar="W"),))
    w_identity: float = option(
        0.001, "w_I, the weight of the identity energy E_I (paper Eq. 12)",
        flags=(Flag("--w-identity", parse=positive, metavar="W"),))
    w_closest: tuple[float, ...] = option(
        (0.0, 10.0, 50.0, 250.0, 1000.0, 2000.0, 3000.0, 5000.0),
        "closest-point weight schedule (w_C of each iteration, paper Sec. 5)",
        flags=(Flag("--w-closest", parse=schedule, metavar="W0,W1,..."),))
    closest_point: str = option(
        "surface", "closest points on the target surface or its vertices",
        flags=(Flag("--closest-point", parse=str, choices=("surface", "vertex")),))
    closest_point_neighbours: int = option(
        16, "candidates the closest-point search tests (nearest centroids or vertices)",
        flags=(Flag("--closest-point-neighbours", parse=count, metavar="N"),))
    match_max_distance: float = option(
        0.05, "matching cut-off", unit="fractions of the target's bbox diagonal",
        flags=(Flag("--match-max-distance", parse=positive, metavar="FRACTION"),))
    max_normal_angle: float = option(
        90.0, "closest points and matched triangles need normals closer than this",
        unit="degrees", flags=(Flag("--max-normal-angle", parse=positive, metavar="DEG"),))
    pair_weight: str = option(
        "count", "the transfer weighs each target triangle by its number of pairs (count, "
        "the paper's) or by its area; recorded in the correspondence",
        flags=(Flag("--pair-weight", parse=str, choices=PAIR_WEIGHTS),))
    solver: str = option(
        "auto", "sparse factorisation",
        shown="auto: CHOLMOD if installed, else SuperLU, on a METIS ordering for large "
        "meshes", flags=(Flag("--solver", parse=str, choices=SOLVERS),))
    rotation: str = option(
        "auto", "rotation from source to target frame: auto takes the markers' fit, "
        f"snapped to the nearest axis-aligned rotation within {AXIS_SNAP_DEGREES:g} deg; "
        "markers: the fit as it is (a target in any orientation); none; or turns about "
        "axes such as x90 or x90,y180",
        flags=(Flag("--rotation", parse=str, metavar="auto|markers|none|x90,..."),))

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> ConfigError:
            return ConfigError(
                f"setting {name}: expected {expected}, found {quoted(getattr(self, name))}"
            )

        for name in ("w_smooth", "w_identity", "match_max_distance"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise bad(name, "a positive number")
            object.__setattr__(self, name, float(value))
        schedule = self.w_closest
        if isinstance(schedule, (int, float)) and not isinstance(schedule, bool):
            schedule = (schedule,)
        try:
            schedule = tuple(float(w) for w in schedule)
        except (TypeError, ValueError):
            raise bad("w_closest", "a list of non-negative numbers") from None
        if not schedule or any(not (w >= 0) or w == float("inf") for w in schedule):
            raise bad("w_closest", "a non-empty list of non-negative numbers")
        object.__setattr__(self, "w_closest", schedule)
        if self.closest_point not in ("surface", "vertex"):
            raise bad("closest_point", "'surface' or 'vertex'")
        if not isinstance(self.rotation, str):
            raise bad("rotation", "'auto', 'markers', 'none' or turns such as 'x90'")
        if self.rotation not in ("auto", "markers", "none"):
            try:
                axis_turns(self.rotation)
            except ConfigError:
                raise bad("rotation", "'auto', 'markers', 'none' or turns such as 'x90' or "
                          "'x90,y180'") from None
        if self.solver not in SOLVERS:
            raise bad("solver", "one of " + ", ".join(SOLVERS))
        k = self.closest_point_neighbours
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= 64:
            raise bad("closest_point_neighbours", "a whole number from 1 to 64")
        a = self.max_normal_angle
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not 0 < a <= 180:
            raise bad("max_normal_angle", "degrees, more than 0 and at most 180")
        object.__setattr__(self, "max_normal_angle", float(a))
        if self.pair_weight not in PAIR_WEIGHTS:
            raise bad("pair_weight", "'count' or 'area'")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], where: str = "settings") -> Settings:
        """Settings from a mapping (e.g. parsed YAML); unknown keys are an error."""
        return from_mapping(cls, values, where)

    def replace(self, **changes: Any) -> Settings:
        """A copy with some fields changed (``None`` values are ignored)."""
        return replaced(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["w_closest"] = list(self.w_closest)
        return d


def _no_vertices(shape: int | tuple[int, int]) -> np.ndarray:
    """An empty array of vertex indices (NumPy imported here, see the imports)."""
    import numpy as np

    return np.zeros(shape, np.int64)


@dataclasses.dataclass(frozen=True, eq=False)
class Constraints:
    """Vertex constraints of a transfer (paper Sec. 6), solved exactly.

    Attributes
    ----------
    follow : (k, 2) int array
        ``(source vertex, target vertex)``: the target vertex moves as the source
        vertex does, mapped by the rest-pose similarity (a foot that stands still
        in the source stands still in the target: no foot sliding).
    fixed : (j,) int array
        Target vertices kept at rest in every pose.
    still : float, False or None
        A tolerance: in each pose the target vertices whose matched source
        triangles all stay still (no vertex moving more than this fraction of the
        source's size) stay exactly at rest, so a blendshape that closes one eye
        moves nothing else (``True`` gives :data:`STILL_TOLERANCE`). ``False``:
        off. ``None``: not set, so off, except for blendshapes
        (:meth:`for_shapes`).
    rigid, not_rigid : tuple of str
        Names of parts (``Mesh.parts`` of either mesh) whose pieces move rigidly in
        every pose that moves them, or never do, whatever the detection says
        (:mod:`deftransfer.rigid`, :data:`RIGID_TOLERANCE`).
    contacts : bool or None
        Where a source pose brings two places of a piece together (lids, lips), their
        target counterparts meet too (:mod:`deftransfer.contacts`). ``None``: not set, so
        off, except for blendshapes (:meth:`for_shapes`): in a body's animation, places
        that come close (a hoof near a leg) need not touch on another character.
    """

    # Comma-separated lists, repeatable: a flag that took several words would swallow
    # `run`'s CONFIG.
    follow: np.ndarray = option(
        help="target vertex T moves as source vertex S (e.g. a foot)",
        factory=lambda: _no_vertices((0, 2)),
        flags=(Flag("--follow", parse=listed(vertex_pair), metavar="S:T[,S:T...]",
                    repeat=True),))
    fixed: np.ndarray = option(
        help="target vertices kept at rest in every pose",
        factory=lambda: _no_vertices(0),
        flags=(Flag("--fixed", parse=listed(vertex), metavar="T[,T...]", repeat=True),))
    still: float | None = option(
        None, "keep target vertices at rest where the matched source does not move",
        flags=(Flag("--still", const=True),
               Flag("--no-still", const=False,
                    help="no still vertices, even for --shapes (which turns --still on)"),
               Flag("--still-tolerance", parse=tolerance, metavar="TOL",
                    help="--still, with source vertices moving less than TOL of its size "
                    f"taken as still (default {STILL_TOLERANCE:g})")))
    rigid: tuple[str, ...] = option(
        (), "these parts (material, group or object names) move rigidly in every pose "
        "that moves them", shown="detected",
        flags=(Flag("--rigid", parse=words, metavar="PART[,PART...]", repeat=True),))
    not_rigid: tuple[str, ...] = option(
        (), "these parts never move rigidly", shown="",
        flags=(Flag("--not-rigid", parse=words, metavar="PART[,PART...]", repeat=True),))
    contacts: bool | None = option(
        None, "where a pose brings two places together (lids, lips), the target's meet "
        "too", shown="on for --shapes",
        flags=(Flag("--contacts", const=True),
               Flag("--no-contacts", const=False, help="no contacts, even for --shapes")))

    def __post_init__(self) -> None:
        for name in ("rigid", "not_rigid"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                raise ConfigError(f"constraints {name}: expected a list of part names, "
                                  f"found {quoted(value)}")
            object.__setattr__(self, name, tuple(value))
        if self.contacts is not None and not isinstance(self.contacts, bool):
            raise ConfigError(f"constraints contacts: expected true or false, found "
                              f"{quoted(self.contacts)}")
        import numpy as np

        for name, shape in (("follow", (-1, 2)), ("fixed", (-1,))):
            value = np.asarray(getattr(self, name))
            if value.size and not np.issubdtype(value.dtype, np.integer):
                raise ConfigError(f"constraints {name}: vertex indices must be whole numbers")
            object.__setattr__(self, name, value.astype(np.int64).reshape(shape))
        still = self.still
        if still is True:
            still = STILL_TOLERANCE
        if still is not None and still is not False and (
            isinstance(still, bool) or not isinstance(still, (int, float)) or not still >= 0
        ):
            raise ConfigError(
                "constraints still: expected true, false or a tolerance >= 0, "
                f"found {quoted(still)}"
            )
        object.__setattr__(self, "still", still if still is None or still is False
                           else float(still))

    @property
    def still_tolerance(self) -> float | None:
        """The ``still`` tolerance when on, else None."""
        return None if self.still is None or self.still is False else self.still

    def for_shapes(self) -> Constraints:
        """These constraints for blendshapes: ``still`` and ``contacts`` on unless set (a
        shape that moves one eye moves nothing else; a blink closes the eye)."""
        return dataclasses.replace(
            self, still=STILL_TOLERANCE if self.still is None else self.still,
            contacts=True if self.contacts is None else self.contacts)

    def __bool__(self) -> bool:
        return bool(len(self.follow) or len(self.fixed) or self.still_tolerance is not None
                    or self.rigid or self.not_rigid or self.contacts is not None)

    def to_dict(self) -> dict[str, Any]:
        return {"follow": self.follow.tolist(), "fixed": self.fixed.tolist(),
                "still": self.still_tolerance, "rigid": list(self.rigid),
                "not_rigid": list(self.not_rigid), "contacts": self.contacts}


#: The commands that write results, and those of them that write poses (an option's
#: ``commands``: which command lines have its flags).
RESULTS = ("transfer", "run", "demo", "arkit")
POSES = ("transfer", "run", "demo")


@dataclasses.dataclass(frozen=True)
class TransferOptions:
    """How a transfer solves, over what its correspondence records.

    A config sets ``pose_scale`` as ``source.pose_scale`` (a manifest also per clip);
    ``solver`` and ``pair_weight`` override the correspondence's :class:`Settings`
    (neither changes the pairs: the one the factorisation, the other the transfer's
    matrix), which a config's ``settings:`` sets: on the command line, ``transfer``
    alone has them as its own flags (the commands that correspond take
    :class:`Settings`' flags of the same names).
    """

    pose_scale: float | str | None = option(
        None, "multiply the poses by S before transferring ('auto' estimates it)",
        flags=(Flag("--pose-scale", parse=scale_or_auto, metavar="S|auto"),))
    solver: str | None = option(
        None, "sparse factorisation", shown="as recorded in the correspondence",
        flags=(Flag("--solver", parse=str, choices=SOLVERS),), commands=("transfer",))
    pair_weight: str | None = option(
        None, "weigh each target triangle by its pairs' count or by its area",
        shown="as recorded in the correspondence",
        flags=(Flag("--pair-weight", parse=str, choices=PAIR_WEIGHTS),), commands=("transfer",))

    def __post_init__(self) -> None:
        scale = self.pose_scale
        if scale is not None and scale != "auto" and (
                isinstance(scale, bool) or not isinstance(scale, (int, float))
                or not 0 < scale < float("inf")):
            raise ConfigError(f"pose_scale: expected a positive number or 'auto', found "
                              f"{quoted(scale)}")
        if self.solver is not None and self.solver not in SOLVERS:
            raise ConfigError(f"solver: expected one of {', '.join(SOLVERS)}, found "
                              f"{quoted(self.solver)}")
        if self.pair_weight is not None and self.pair_weight not in PAIR_WEIGHTS:
            raise ConfigError(f"pair_weight: expected 'count' or 'area', found "
                              f"{quoted(self.pair_weight)}")


@dataclasses.dataclass(frozen=True)
class OutputOptions:
    """What the results are written as: a config's ``output:`` section.

    ``formats`` are checked by the format registry (:func:`deftransfer.io.output_formats`)
    where they are used: a format may be registered after these options are made.
    """

    formats: tuple[str, ...] | None = option(
        None, "result formats, repeatable or comma-separated: obj, glb, pc2, mdd, npz, usd, "
        "usdc, usda, usdz",
        shown={None: "obj", "arkit": "glb"},
        flags=(Flag("--format", parse=words, metavar="FMT[,FMT]", repeat=True),),
        commands=RESULTS)
    fps: float | None = option(
        None, "frame rate of the glb animation, the USD time codes and the MDD times, and "
        "the animation page's speed", unit="frames per second", shown=f"{DEFAULT_FPS:g}",
        flags=(Flag("--fps", parse=positive, metavar="N"),), commands=POSES)
    shapes: bool = option(
        False, "the poses are independent shapes (blendshapes), not frames: no animation, "
        "a page with a weight slider per shape, and --still on", shown="",
        flags=(Flag("--shapes", const=True),), commands=POSES)
    html: bool = option(
        True, "write the HTML previews",
        flags=(Flag("--no-html", const=False, help="do not write the HTML previews"),))
    rename: str | None = option(
        None, "rename the shapes in every output: arkit (eyeBlink_L -> eyeBlinkLeft), ict "
        "(the other way), or a YAML file of old: new names", shown="",
        flags=(Flag("--rename", parse=str, metavar="arkit|ict|FILE"),), commands=RESULTS)
    link_materials: bool = option(
        False, "OBJ results name the target's .mtl files where they are (a path relative to "
        "the results) instead of copying them and their textures into the results folder",
        shown="", flags=(Flag("--link-materials", const=True),), commands=RESULTS)

    def __post_init__(self) -> None:
        formats = self.formats
        if isinstance(formats, str):
            formats = (formats,)
        if formats is not None:
            if not isinstance(formats, (list, tuple)) or not all(
                    isinstance(f, str) for f in formats):
                raise ConfigError(f"formats: expected a list of format names, found "
                                  f"{quoted(self.formats)}")
            object.__setattr__(self, "formats", tuple(formats))
        fps = self.fps
        if fps is not None:
            if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps < 1e6:
                raise ConfigError(f"fps: expected a positive number of frames per second, "
                                  f"found {quoted(fps)}")
            object.__setattr__(self, "fps", float(fps))
        if self.rename is not None and not isinstance(self.rename, (str, os.PathLike)):
            raise ConfigError(f"rename: expected arkit, ict or a rename file, found "
                              f"{quoted(self.rename)}")
        for name in ("shapes", "html", "link_materials"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name}: expected true or false, found "
                                  f"{quoted(getattr(self, name))}")


#: ``deftransfer arkit``: the fewest marker pairs on the template, and the landmarks' misfit
#: after a similarity (rms, as a share of the template landmarks' rms spread) above which
#: the target is warned not to look like a head.
TEMPLATE_MIN_MARKERS = 20
TEMPLATE_HEAD_MISFIT = 0.25
#: ``deftransfer arkit --correspondence``: the target is the one corresponded when its faces
#: are and its vertices are within this fraction of its bbox diagonal (a mesh written to
#: an OBJ file and read back, or held as float32 as Blender does, moves by 1e-8 of it).
TEMPLATE_REUSE_TOLERANCE = 1e-6
#: The shape name sets of ``deftransfer arkit --names``.
TEMPLATE_NAMES = ("arkit", "ict")


@dataclasses.dataclass(frozen=True)
class TemplateOptions:
    """What ``deftransfer arkit`` makes of the bundled template's shapes."""

    names: str = option(
        "arkit", "shape names: arkit (ARKit's 52; the template's two halves of browInnerUp "
        "and cheekPuff summed) or ict (the template's own, _L/_R)",
        flags=(Flag("--names", parse=str, choices=TEMPLATE_NAMES, metavar="SET"),))

    def __post_init__(self) -> None:
        if self.names not in TEMPLATE_NAMES:
            raise ConfigError(f"names: expected one of {', '.join(TEMPLATE_NAMES)}, found "
                              f"{quoted(self.names)}")


@dataclasses.dataclass(frozen=True)
class Given:
    """Options given over a config's own (a command line's flags): per group, only the
    options set, by name; :meth:`over` lays them over a group.

    ``constraints`` replace the config's constraint fields they set (follow, fixed,
    still), or all of them with ``replace_constraints``.
    """

    settings: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    transfer: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    output: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    constraints: Constraints | None = None
    replace_constraints: bool = False

    def over(self, options: Any) -> Any:
        """``options`` (a Settings, TransferOptions or OutputOptions) with the given ones."""
        group = {Settings: self.settings, TransferOptions: self.transfer,
                 OutputOptions: self.output}[type(options)]
        return replaced(options, **group)

    def constraints_over(self, base: Constraints) -> Constraints:
        """The config's constraints ``base`` with the given ones (see the class)."""
        if self.replace_constraints:
            base = Constraints()
        override = self.constraints
        if override is None:
            return base
        return Constraints(
            follow=override.follow if len(override.follow) else base.follow,
            fixed=override.fixed if len(override.fixed) else base.fixed,
            still=override.still if override.still is not None else base.still,
            rigid=override.rigid or base.rigid, not_rigid=override.not_rigid or base.not_rigid,
            contacts=override.contacts if override.contacts is not None else base.contacts,
        )
