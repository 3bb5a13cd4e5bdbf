"""The pages of a command's results: which are made and where (:mod:`deftransfer.web`
turns the arrays into pages); they are staged with the results."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .. import diagnostics
from ..io import StoredCorrespondence
from ..output import Staging
from ..progress import Progress
from .streaming import KeptPoses


def stage_correspondence_page(stage: Staging, out_dir: Path, stored: StoredCorrespondence,
                               fit: diagnostics.FitReport | None = None,
                               marker_fit: diagnostics.MarkerFit | None = None):
    from .. import web

    stage.add(out_dir / "plotly.min.js", web.plotly_js_bytes(), replaces=web.is_plotly_js,
              keep_same=True)
    worst = None
    if marker_fit is not None:
        ks = marker_fit.worst(3)
        worst = [(int(k), *map(int, stored.markers[k]), float(marker_fit.residuals[k]))
                 for k in ks]
    html = web.correspondence_html(
        V_source_deformed=stored.V_source_deformed, F_source=stored.F_source,
        V_target=stored.V_target, F_target=stored.F_target, pairs=stored.pairs,
        markers=stored.markers,
        similarity=stored.meta["stats"].get("rotation", {}).get("summary")
        or stored.similarity.summary(),
        target_distance=None if fit is None else fit.target_distance, worst_markers=worst,
        frame=stored.similarity.rotation,
        part_map=stored.pieces.by_name() if stored.pieces is not None else (),
    )
    stage.add(out_dir / "correspondence.html", html.encode())


def stage_pose_pages(
    stage: Staging,
    out_dir: Path,
    stored: StoredCorrespondence,
    names: list[str],
    kept: KeptPoses,
    progress: Progress,
    downloads: Sequence[tuple[str, str]] = (),
    shapes: bool = False,
    fps: float | None = None,
) -> Path:
    """Stage the reference pair's page, the animation (not for independent shapes) and a
    page per pose; the index, linking them, is built at commit time. Returns its path.

    A clip of more than :data:`~deftransfer.settings.PAGE_FRAMES` poses gets an
    animation of that many, evenly spaced (``kept.sample``; it says so and plays at the
    clip's speed), and no page per pose (the index says so)."""
    from .. import web

    stage.add(out_dir / "plotly.min.js", web.plotly_js_bytes(), replaces=web.is_plotly_js,
              keep_same=True)
    frame = stored.similarity.rotation
    links = [("Reference pair", "reference.html")]
    stage.add(out_dir / "reference.html", web.pose_html(
        V_source=stored.V_source, F_source=stored.F_source, V_target=stored.V_target,
        F_target=stored.F_target, title="Reference pair", markers=stored.markers,
        frame=frame).encode())
    with_correspondence = stage.has(out_dir / "correspondence.html")
    shown = [names[k] for k in kept.sample]
    every = len(shown) == len(names)
    with progress.bar(len(shown) * every + (not shapes), "writing HTML") as bar:
        if not shapes:  # independent shapes are no sequence to play
            title, speed = "Animation", fps
            if not every:
                title = f"Animation (showing {len(shown)} of {len(names)} frames, evenly spaced)"
                speed = None if fps is None else fps * len(shown) / len(names)
            links.append(("Animation of all poses" if every else
                          f"Animation of {len(shown)} of the {len(names)} poses", "animation.html"))
            stage.add(out_dir / "animation.html", web.animation_html(
                F_source=stored.F_source, F_target=stored.F_target, source_frames=kept.source,
                target_frames=kept.target, names=shown, fps=speed, frame=frame,
                title=title).encode())
            bar.update()
        for name, Vs, Vt in zip(shown, kept.source, kept.target, strict=True):
            if not every:
                break
            page = web.page_name(name)
            stage.add(out_dir / page, web.pose_html(
                V_source=Vs, F_source=stored.F_source, V_target=Vt, F_target=stored.F_target,
                title=name, frame=frame).encode())
            links.append((name, page))
            bar.update()

    stage.add(out_dir / "index.html", None, last=lambda: _index_page(
        out_dir, stored, names, links, with_correspondence=with_correspondence,
        downloads=downloads, shapes=shapes, results=kept.target, shown=shown, limit=kept.limit))
    return out_dir / "index.html"


def _index_page(
    out_dir: Path, stored: StoredCorrespondence, names: list[str],
    links: list[tuple[str, str]], *, with_correspondence: bool,
    downloads: Sequence[tuple[str, str]], shapes: bool, results: np.ndarray,
    shown: list[str], limit: int,
) -> bytes:
    """The index, built at commit time, under the folder lock: it links this run's pages
    (``links``, the reference pair's first) and what is in the folder, including what
    other runs wrote meanwhile; for independent shapes, it shows them (``results``, the
    poses ``shown``)."""
    from .. import web

    frame = stored.similarity.rotation
    have = links[:1]
    if with_correspondence or (out_dir / "correspondence.html").is_file():
        have.append(("Correspondence", "correspondence.html"))
    have += links[1:]
    earlier = []  # poses that earlier (or concurrent) transfers wrote into this folder
    for obj in sorted(out_dir.glob("*.obj")):
        page = web.page_name(obj.stem)
        if obj.stem not in names and (out_dir / page).is_file():
            earlier.append((f"{obj.stem} (earlier transfer)", page))
    kind = "shapes" if shapes else "poses"
    summary = (f"{len(names)} {kind} transferred; target {len(stored.V_target)} vertices, "
               f"{len(stored.F_target)} triangles")
    if earlier:
        summary += f"; {len(earlier)} poses from earlier transfers into this folder"
    if len(shown) < len(names):
        summary += (f"; no page per pose for more than {limit} {kind} (the "
                    f"{'page shows' if shapes else 'animation shows'} {len(shown)} of them, "
                    "evenly spaced)")
    every = have + earlier + list(downloads)
    if shapes:  # independent shapes: the index mixes them, a weight slider per shape
        page = web.blendshapes_html(
            V_target=stored.V_target, F_target=stored.F_target, shapes=results,
            names=shown, title="deftransfer blendshapes", links=every, summary=summary,
            frame=frame)
    else:
        page = web.index_html(title="deftransfer results", links=every, summary=summary)
    return page.encode()
