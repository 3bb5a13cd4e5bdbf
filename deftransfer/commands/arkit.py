"""``deftransfer arkit``: the bundled template head's shapes on any head, as ARKit blendshapes.

The template (:mod:`deftransfer.io.template`, the ICT FaceKit's whole head) is the source:
its correspondence with the target from the marker file's pairs (template vertex first;
the template's 68 landmarks are the ones to give), then its shapes, named as ARKit's
(:mod:`deftransfer.arkit`), transferred as ``transfer --shapes`` does (one factorisation,
still vertices kept still), written as glb morph targets by default, with the blendshapes page.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from pathlib import Path

from ..arkit import arkit_shapes, head_misfit, marker_shortfall
from ..errors import DeftransferWarning, MarkerError
from ..io import read_mesh
from ..io.frames import ArrayFrames
from ..io.markers import read_markers
from ..io.template import read_template
from ..output import Staging
from ..poses import SourcePoses
from ..settings import (
    TEMPLATE_HEAD_MISFIT,
    TEMPLATE_MIN_MARKERS,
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
    Both steps are committed together: a failure leaves nothing behind.

    Raises
    ------
    MarkerError
        Too few markers, or none on one side of the face (one line, naming what is missing).
    """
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
    inputs = [("target mesh", target.path), ("marker file", markers)]
    with Staging(inputs) as stage:
        rep_c, stored = run_correspond(
            head.mesh, target, markers, out_dir=out_dir, settings=settings, html=output.html,
            quiet=quiet, within=Within(stage=stage, review=REVIEW))
        rep_t, _ = run_transfer(
            [head.mesh.path], out_dir=out_dir, correspondence=stored,
            options=TransferOptions(), constraints=constraints, output=output, quiet=quiet,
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
