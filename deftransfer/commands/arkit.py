"""``deftransfer arkit``: the bundled template head's shapes on any head, as ARKit blendshapes.

The template (:mod:`deftransfer.io.template`, the ICT FaceKit's whole head) is the source:
its correspondence with the target from the marker file's pairs (template vertex first;
the template's 68 landmarks are the ones to give), then its shapes, named as ARKit's
(:mod:`deftransfer.arkit`), transferred as ``transfer --shapes`` does (one factorisation,
still vertices kept still), written as glb morph targets by default, with the blendshapes page.
A correspondence it made before for the same target and markers (``--correspondence``) is
reused: only the shapes are transferred (the correspondence is the slow step, the
template's 26.7k vertices).
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from pathlib import Path

import numpy as np

from ..arkit import arkit_shapes, head_misfit, marker_shortfall
from ..errors import ConfigError, CorrespondenceError, DeftransferWarning, MarkerError
from ..flags import flags_of
from ..geometry import bbox_diagonal
from ..io import StoredCorrespondence, load_correspondence, obj_polygon_arrays, read_mesh
from ..io.frames import ArrayFrames
from ..io.markers import read_markers
from ..io.template import Template, read_template
from ..mesh import Mesh
from ..output import Staging
from ..poses import SourcePoses
from ..settings import (
    TEMPLATE_HEAD_MISFIT,
    TEMPLATE_MIN_MARKERS,
    TEMPLATE_REUSE_TOLERANCE,
    Constraints,
    OutputOptions,
    Settings,
    TemplateOptions,
    TransferOptions,
)
from .correspond import run_correspond
from .report import Report, finish_interrupted
from .streaming import Within
from .transfer import run_transfer

#: The command that shows a marker file on the template and the target (the marker
#: checks' messages suggest it).
REVIEW = "deftransfer markers --template arkit TARGET --markers FILE"


def run_arkit(
    target_path: str | os.PathLike,
    markers: str | os.PathLike,
    *,
    out_dir: str | os.PathLike,
    correspondence: str | os.PathLike | None = None,
    template: TemplateOptions | None = None,
    settings: Settings | None = None,
    constraints: Constraints | None = None,
    output: OutputOptions | None = None,
    quiet: bool = True,
) -> tuple[Report, Report]:
    """``deftransfer arkit``: write the target with every template shape as a blendshape.

    ``markers`` pair template vertices (first) with target vertices; at least
    :data:`~deftransfer.settings.TEMPLATE_MIN_MARKERS` of them, on both sides of the
    face. ``output.formats`` defaults to glb (morph targets named after the shapes);
    ``template.names`` picks ARKit's names or the template's own. The shapes the
    template lacks are listed in the transfer report's notes (and ``counts["missing"]``).
    Both steps are committed together: a failure leaves nothing behind. ``correspondence``:
    the file of an earlier run on this target with these markers, reused (the report of
    the correspondence then has ``counts["reused"]``, its path, and no timings).

    Raises
    ------
    MarkerError
        Too few markers, or none on one side of the face (one line, naming what is missing).
    CorrespondenceError
        ``correspondence`` is not the template's with this target and these markers.
    ConfigError
        ``settings`` given with ``correspondence`` (the file's are used: they would be
        ignored).
    """
    if correspondence is not None and settings is not None:
        # (they would be ignored: the file's correspondence is reused as it was made)
        asked = " ".join(flags_of(settings))
        raise ConfigError(f"{correspondence}: a correspondence to reuse is used as it was "
                          f"made, so it takes no correspondence settings"
                          f"{f' ({asked})' if asked else ''}: leave them out, or run deftransfer "
                          f"arkit without --correspondence to make a new one with them")
    template = template or TemplateOptions()
    output = dataclasses.replace(output or OutputOptions(), shapes=True)
    if output.formats is None:
        output = dataclasses.replace(output, formats=("glb",))
    finished = finish_interrupted(Path(out_dir))
    head = read_template()
    target = read_mesh(target_path)
    M = read_markers(markers)
    where = f"{markers}: markers"
    short = marker_shortfall(M, V_template=head.mesh.V, landmarks=head.landmarks,
                             landmark_names=head.landmark_names, minimum=TEMPLATE_MIN_MARKERS)
    if short:
        raise MarkerError(f"{where}: too few for the arkit template: {short} "
                          f"(pick them with: deftransfer markers --template arkit TARGET)")
    notes = list(finished)
    in_range = (M[:, 0] < len(head.mesh.V)) & (M[:, 1] < len(target.V))
    if in_range.sum() >= 3:
        misfit = head_misfit(head.mesh.V[M[in_range, 0]], target.V[M[in_range, 1]])
        if misfit > TEMPLATE_HEAD_MISFIT:
            message = (f"{target_path}: does not look like a head: its marked points are "
                       f"{100 * misfit:.0f} % of the template landmarks' spread from the "
                       f"template's after the best similarity (a head is under "
                       f"{100 * TEMPLATE_HEAD_MISFIT:.0f} %); check the markers")
            warnings.warn(message, DeftransferWarning, stacklevel=2)
    shapes = arkit_shapes(head.offsets, derived=head.derived, names=template.names)
    poses = SourcePoses(V=ArrayFrames(head.mesh.V[None] + shapes.offsets), names=shapes.names,
                        labels=tuple(f"template {n}" for n in shapes.names))
    inputs = [("target mesh", target.path), ("marker file", markers),
              ("correspondence file", correspondence)]
    with Staging(inputs) as stage:
        if correspondence is None:
            rep_c, stored = run_correspond(
                head.mesh, target, markers, out_dir=out_dir, settings=settings,
                html=output.html, quiet=quiet, within=Within(stage=stage, review=REVIEW))
        else:
            stored = reused_correspondence(correspondence, head, target, M)
            rep_c = Report(out_dir=Path(out_dir), counts={"reused": str(correspondence)})
        # (the template's own shapes are at its size: no pose scale to measure, 0.4 CPU-s
        # on its 80k edges and 52 shapes)
        rep_t, _ = run_transfer(
            [head.mesh.path], out_dir=out_dir, correspondence=stored,
            options=TransferOptions(pose_scale=1.0), constraints=constraints, output=output,
            quiet=quiet,
            within=Within(stage=stage, poses=poses, keep_results=False))
        files = stage.commit()
    rep_c.notes[:0] = notes
    rep_t.notes.append(f"template: {head.credit}")
    if shapes.missing:
        rep_t.notes.append(f"the template lacks {len(shapes.missing)} of the set: "
                           f"{', '.join(shapes.missing)}")
    if shapes.derived:
        rep_t.notes.append("derived by mirroring (not the model's own): "
                           + "; ".join(f"{k} ({v})" for k, v in shapes.derived.items()))
    rep_t.counts.update(missing=list(shapes.missing), derived=dict(shapes.derived),
                        shapes=list(shapes.names))
    rep_c.files = [f for f in files if f.name.startswith("correspondence")]
    rep_t.files = [f for f in files if f not in rep_c.files]
    return rep_c, rep_t


def reused_correspondence(path: str | os.PathLike, head: Template, target: Mesh,
                          markers: np.ndarray) -> StoredCorrespondence:
    """The correspondence file ``path``, checked to be the template's with ``target`` (its
    faces, and its vertices to :data:`~deftransfer.settings.TEMPLATE_REUSE_TOLERANCE` of its
    size) and ``markers``; it then holds ``target`` as given (its file, positions, layout).

    Raises
    ------
    CorrespondenceError
        Another source, target or markers: one line, saying to run without it.
    """
    stored = load_correspondence(path)
    again = "; run deftransfer arkit without --correspondence to make this one's"
    if not (stored.V_source.shape == head.mesh.V.shape
            and np.array_equal(stored.F_source, head.mesh.F)):
        raise CorrespondenceError(f"{path}: not the arkit template's correspondence (its source "
                                  f"has {len(stored.V_source)} vertices, the template "
                                  f"{len(head.mesh.V)}){again}", parameter="correspondence")
    same_target = (stored.V_target.shape == target.V.shape
                   and np.array_equal(stored.F_target, target.F)
                   and np.abs(stored.V_target - target.V).max()
                   <= TEMPLATE_REUSE_TOLERANCE * bbox_diagonal(target.V))
    if not same_target:
        raise CorrespondenceError(f"{path}: made for another target than {target.path} (or "
                                  f"before it changed){again}", parameter="correspondence")
    if not np.array_equal(stored.markers, markers):
        raise CorrespondenceError(f"{path}: made with other markers than these{again}",
                                  parameter="correspondence")
    meta = {**stored.meta, "target_path": os.path.abspath(target.path) if target.path else "",
            "target_sha256": target.sha256}
    return dataclasses.replace(stored, meta=meta, V_target=target.V,
                               layout=obj_polygon_arrays(target))
