"""``deftransfer markers``: the marker picker's page for two meshes."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from .. import diagnostics
from ..arkit import landmark_order
from ..errors import ConfigError, MarkerError, printable
from ..io import Mesh, read_markers, read_mesh
from ..output import Staging
from ..similarity import rest_similarity
from ..validate import checked_markers
from .report import Report, finish_interrupted, warn_findings


def run_markers(
    source_path: str | os.PathLike | Mesh | None,
    target_path: str | os.PathLike | Mesh,
    markers: str | os.PathLike | None = None,
    *,
    out_dir: str | os.PathLike,
    template: str | None = None,
) -> Report:
    """``deftransfer markers``: write ``out_dir/markers.html``, the marker web.

    With ``markers`` (a marker file in any accepted format) the page starts from
    its pairs. The mirror helper is offered when both meshes have a plane of
    mirror symmetry. With ``template`` (``"arkit"``: ``deftransfer markers --template
    arkit TARGET``) the source is that bundled template head (``source_path`` is None)
    and the page guides: it asks for the target's counterpart of each of the template's
    68 landmarks in turn (on symmetric heads one side first, then the mirror helper).
    """
    from .. import web
    from ..symmetry import mirror_symmetry

    out_dir = Path(out_dir)
    report = Report(out_dir=out_dir)
    report.notes += finish_interrupted(out_dir)
    t0 = time.perf_counter()
    head = None
    if template is not None:
        from ..io.template import read_template

        if source_path is not None:
            raise ConfigError(f"--template {template}: the template is the source; give only "
                              f"the target (not {printable(source_path)} too)",
                              parameter="template")
        head = read_template(template)
        source_path = head.mesh.path
    elif source_path is None:
        raise ConfigError("give a source and a target mesh (or --template arkit and a target)")
    source = head.mesh if head is not None else (
        source_path if isinstance(source_path, Mesh) else read_mesh(source_path))
    target = target_path if isinstance(target_path, Mesh) else read_mesh(target_path)
    M = None
    if markers is not None:
        M = checked_markers(read_markers(markers), n_source=len(source.V),
                            n_target=len(target.V), where=f"{markers}: markers")
    report.timings["load"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sym_s, sym_t = mirror_symmetry(source.V), mirror_symmetry(target.V)
    report.timings["symmetry"] = time.perf_counter() - t0
    # A file to fix: say what looks wrong in it, here and on the page.
    findings = [] if M is None else diagnostics.marker_findings(
        V_source=source.V, F_source=source.F, V_target=target.V, F_target=target.F, markers=M,
        where=f"{markers}: markers", symmetries=(sym_s, sym_t))
    report.notes += warn_findings(findings, False, "")
    report.counts.update(markers=0 if M is None else len(M),
                         mirror=bool(sym_s is not None and sym_t is not None))
    dest = Path(os.path.abspath(markers)) if markers is not None else (
        Path(os.path.abspath(out_dir)) / "markers.yml")
    src, tgt = (p.path if isinstance(p, Mesh) else p for p in (source_path, target_path))
    then = (f"deftransfer arkit {tgt} --markers {dest}" if head is not None else
            f"deftransfer correspond {src} {tgt} {dest}")
    hint = (f"Save downloads markers.yml to your browser's downloads folder: move it to "
            f"{dest}{' (replacing the file you loaded, if you mean to)' if markers else ''}, "
            f"then run: {then}")
    guide = None
    if head is not None:
        mirrored = sym_s is not None and sym_t is not None
        guide = web.Guide(head.landmarks.tolist(), head.landmark_names,
                          landmark_order(source.V, head.landmarks) if mirrored else None)
        report.counts["landmarks"] = len(head.landmarks)
    t0 = time.perf_counter()
    html = web.markers_html(
        V_source=source.V, F_source=source.F, V_target=target.V, F_target=target.F,
        markers=M, mirror_source=None if sym_s is None or sym_t is None else sym_s.mirror,
        mirror_target=None if sym_s is None or sym_t is None else sym_t.mirror,
        source_name=f"the {template} template" if head is not None else _name(source_path),
        target_name=_name(target_path), title="Pick the template's landmarks" if head
        is not None else "Pick markers", guide=guide,
        save_hint=hint, warnings=[f.message for f in findings if not f.note],
        frame=_picker_frame(source, target, M), parts_source=source.parts,
        parts_target=target.parts,
    )
    with Staging() as stage:
        stage.add(out_dir / "plotly.min.js", web.plotly_js_bytes(),
                  replaces=web.is_plotly_js, keep_same=True)
        stage.add(out_dir / "markers.html", html.encode())
        report.files = stage.commit()
    report.timings["html"] = time.perf_counter() - t0
    report.index = out_dir / "markers.html"
    return report


def _name(path: str | os.PathLike | Mesh) -> str:
    if isinstance(path, Mesh):
        return Path(path.path).name if path.path else "mesh"
    return Path(path).name


def _picker_frame(source: Mesh, target: Mesh, markers: np.ndarray | None) -> np.ndarray | None:
    """The rotation the marker page draws the target turned back by, as the other pages
    do: the rest-pose similarity's (``rotation: auto``) fitted to the loaded markers. None
    without markers, or with markers that fix no rotation (the page is where they are
    fixed)."""
    if markers is None or len(markers) < 3:
        return None
    try:
        rest = rest_similarity(source.V[markers[:, 0]], target.V[markers[:, 1]])
    except MarkerError:
        return None
    return rest.similarity.rotation
