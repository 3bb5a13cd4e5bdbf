"""``deftransfer run``: a config's correspondence and transfer, committed together."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from ..io import read_config, read_mesh
from ..output import Staging
from ..output.commit import refuse_early
from ..poses import read_poses
from ..progress import Progress
from ..settings import Given, Settings, TransferOptions
from .correspond import load_settings, run_correspond
from .report import FAST_HINT, Report, finish_interrupted
from .streaming import Within
from .transfer import renamed_poses, run_transfer, shape_keys_note, source_shape_keys


def run_config(
    config_path: str | os.PathLike,
    *,
    out_dir: str | os.PathLike,
    settings_file: str | os.PathLike | None = None,
    given: Given | None = None,
    quiet: bool = True,
    strict: bool = False,
) -> tuple[Report, Report, dict]:
    """``deftransfer run``: correspond and transfer a config's poses in one go.

    The options are the config's (``settings:``, ``source.pose_scale``,
    ``constraints:``, ``output:``), then a ``settings_file``'s settings, then the
    ``given`` ones (:class:`~deftransfer.settings.Given`: a command line's flags).
    """
    given = given or Given()
    finished = finish_interrupted(Path(out_dir))
    config = read_config(config_path)
    source_poses = config.source_poses or source_shape_keys(
        config.source_reference, f"{config.path}: source.poses is empty")
    output = given.over(config.output)
    if not config.source_poses:  # the source's own morph targets are shape keys
        output = dataclasses.replace(output, shapes=True)
    base = Settings.from_mapping(config.settings, f"{config.path}: settings")
    settings = given.over(load_settings(settings_file, base=base))
    options = given.over(TransferOptions(pose_scale=config.pose_scale))
    # Check the poses before the expensive step; commit nothing until all is done.
    source = read_mesh(config.source_reference, config.source_object)
    target = (config.target_reference if config.target_object is None
              else read_mesh(config.target_reference, config.target_object))
    poses = read_poses(source_poses, source, Progress(quiet))
    if output.rename is not None:  # before the expensive step, and only once
        poses = renamed_poses(poses, output.rename)
        output = dataclasses.replace(output, rename=None)
    inputs = [("config", config.path), ("source mesh", config.source_reference),
              ("target mesh", config.target_reference), ("marker file", config.markers_path),
              ("settings file", settings_file),
              *(("pose", p) for p in source_poses),
              *(("target pose", p) for p in config.target_poses)]
    with Staging(inputs) as stage:
        # A result that would replace an input (--out in the poses' folder) is refused
        # before the correspondence, not after it (whether other files there may be
        # replaced is checked once the inputs are known to be good).
        refuse_early(stage, [(Path(out_dir) / f"{name}.obj", lambda path: True)
                             for name in poses.names])
        rep_c, stored = run_correspond(
            source, target, config.markers,
            out_dir=out_dir, settings=settings, html=output.html, quiet=quiet,
            markers_name=f"{config.path}: markers", strict=strict, within=Within(stage=stage),
        )
        rep_t, _ = run_transfer(
            source_poses, out_dir=out_dir, correspondence=stored, options=options,
            constraints=given.constraints_over(config.constraints), output=output,
            quiet=quiet, within=Within(stage=stage, poses=poses, keep_results=False,
                                       compare_with=config.target_poses),
        )
        files = stage.commit()
    if not config.source_poses:
        rep_t.notes.insert(0, shape_keys_note(source_poses[0]))
    rep_c.notes[:0] = finished
    if any(FAST_HINT in note for note in rep_c.notes):  # one hint for both steps
        rep_t.notes = [note for note in rep_t.notes if FAST_HINT not in note]
    rep_c.files = [f for f in files if f.name.startswith("correspondence")]
    rep_t.files = [f for f in files if f not in rep_c.files]
    return rep_c, rep_t, rep_t.comparison
