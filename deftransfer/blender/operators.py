"""The add-on's operators (``bpy.ops.deftransfer.*``): edit the marker pairs, load and
save them in the CLI's format, and transfer shape keys or animation.

The transfers show Blender's progress indicator (the numbers at the mouse cursor) and
compute in a thread, Blender staying responsive; in background mode
(``bpy.app.background``) every operator runs synchronously, so scripts call them as they
are.

Problems a user can fix are reported in the info area (``self.report``), the message
naming the fix, and the operator is cancelled.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import bpy
import numpy as np
from bpy.props import IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from deftransfer.errors import DeftransferError
from deftransfer.io import (
    CORRESPONDENCE_NAME,
    PoseSet,
    markers_yaml,
    output_format,
    read_markers,
)
from deftransfer.mesh import Mesh
from deftransfer.output import Staging, write_text_atomic
from deftransfer.output.replace_rules import format_result_for
from deftransfer.settings import Constraints, Settings
from deftransfer.validate import checked_markers, unique_markers

from . import engine, install, meshdata, option_properties, props

#: The custom property of the target that names the correspondence it was given last.
CACHE_PROPERTY = "deftransfer_correspondence"
#: The name of the Mesh Cache modifier Transfer Animation adds to the target.
MODIFIER_NAME = "deftransfer"


def _settings(context):
    return context.scene.deftransfer


def _report_lines(op, messages: engine.Messages) -> None:
    for level, text in messages.lines:
        op.report({level}, text)


class _Reported:
    """``execute`` runs ``run``; a :class:`DeftransferError` is reported, not raised."""

    def execute(self, context):
        try:
            return self.run(context)
        except DeftransferError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}


def _active_vertex(obj) -> int:
    """The active selected vertex of ``obj`` (edit mode), else its only selected one."""
    import bmesh

    if obj is None or obj.mode != "EDIT":
        raise DeftransferError(f"{getattr(obj, 'name', 'no object')}: not in edit mode; select "
                               "the source and the target, Tab into edit mode and click a "
                               "vertex on each (or give the vertex indices)")
    bm = bmesh.from_edit_mesh(obj.data)
    active = bm.select_history.active
    if isinstance(active, bmesh.types.BMVert) and active.select:
        return active.index
    chosen = props.selected_vertices(obj)
    if len(chosen) != 1:
        raise DeftransferError(f"{obj.name}: {len(chosen)} vertices are selected and none is "
                               "active; click the one vertex of the pair")
    return int(chosen[0])


class DEFTRANSFER_OT_add_pair(_Reported, bpy.types.Operator):
    """Add a marker pair: the active vertex of the source and of the target (multi-object
    edit mode), or the vertex indices given"""

    bl_idname = "deftransfer.add_pair"
    bl_label = "Add Pair"
    bl_options = {"REGISTER", "UNDO"}

    source_vertex: IntProperty(name="Source vertex", default=-1, min=-1,
                               description="-1: the source's active selected vertex")
    target_vertex: IntProperty(name="Target vertex", default=-1, min=-1,
                               description="-1: the target's active selected vertex")

    def run(self, context):
        settings = _settings(context)
        pair = []
        for obj, index, role in ((settings.source, self.source_vertex, "source"),
                                 (settings.target, self.target_vertex, "target")):
            if obj is None:
                raise DeftransferError(f"no {role} object; choose it in the deftransfer panel")
            index = _active_vertex(obj) if index < 0 else index
            if index >= len(obj.data.vertices):
                raise DeftransferError(f"{obj.name}: has no vertex {index} (it has "
                                       f"{len(obj.data.vertices)}, 0-based)")
            pair.append(index)
        M = props.marker_array(settings)
        if (M == pair).all(axis=1).any():
            self.report({"INFO"}, f"pair {pair[0]}:{pair[1]} is in the list already")
            return {"CANCELLED"}
        unique_markers(np.vstack([M, [pair]]), engine.MARKERS_NAME)
        new = settings.markers.add()
        new.source_vertex, new.target_vertex = pair
        settings.active_marker = len(settings.markers) - 1
        return {"FINISHED"}


class DEFTRANSFER_OT_remove_pair(_Reported, bpy.types.Operator):
    """Remove the selected marker pair"""

    bl_idname = "deftransfer.remove_pair"
    bl_label = "Remove Pair"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Pair", default=-1, min=-1, description="-1: the selected pair")

    def run(self, context):
        settings = _settings(context)
        k = settings.active_marker if self.index < 0 else self.index
        if not 0 <= k < len(settings.markers):
            raise DeftransferError("no marker pair selected; select one in the list")
        settings.markers.remove(k)
        settings.active_marker = max(0, min(k, len(settings.markers) - 1))
        return {"FINISHED"}


def _checked(M: np.ndarray, settings, where: str) -> np.ndarray:
    """``M`` checked against the vertex counts of the panel's source and target."""
    if settings.source is None or settings.target is None:
        return M
    return checked_markers(M, n_source=len(settings.source.data.vertices),
                           n_target=len(settings.target.data.vertices), where=where)


class DEFTRANSFER_OT_load_markers(_Reported, bpy.types.Operator, ImportHelper):
    """Load marker pairs from a marker file of the CLI (YAML, .txt or .cons), replacing
    the list"""

    bl_idname = "deftransfer.load_markers"
    bl_label = "Load Markers"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default="*.yml;*.yaml;*.txt;*.cons", options={"HIDDEN"})

    def run(self, context):
        M = read_markers(self.filepath)  # YAML too without PyYAML (io/yaml_subset.py)
        M = _checked(M, _settings(context), f"{self.filepath}: markers")
        props.set_markers(_settings(context), M)
        self.report({"INFO"}, f"{len(M)} marker pairs loaded from {self.filepath}")
        return {"FINISHED"}


class DEFTRANSFER_OT_save_markers(_Reported, bpy.types.Operator, ExportHelper):
    """Save the marker pairs as a YAML marker file for the CLI (deftransfer correspond)"""

    bl_idname = "deftransfer.save_markers"
    bl_label = "Save Markers"

    filename_ext = ".yml"
    filter_glob: StringProperty(default="*.yml;*.yaml", options={"HIDDEN"})

    def run(self, context):
        settings = _settings(context)
        M = props.marker_array(settings)
        if not len(M):
            raise DeftransferError("no marker pairs to save; add some first")
        names = [getattr(settings.source, "name", "?"), getattr(settings.target, "name", "?")]
        write_text_atomic(self.filepath, markers_yaml(
            M, f"deftransfer markers (Blender add-on): source {names[0]} : target "
               f"{names[1]} vertex pairs, 0-based"))
        self.report({"INFO"}, f"{len(M)} marker pairs saved to {self.filepath}")
        return {"FINISHED"}


def _source_target(settings) -> tuple[Mesh, Mesh]:
    if settings.source is None or settings.target is None:
        raise DeftransferError("choose the source and the target mesh in the deftransfer panel")
    if settings.source == settings.target:
        raise DeftransferError(f"{settings.source.name}: is both source and target; choose "
                               "another target")
    return meshdata.mesh_of(settings.source), meshdata.mesh_of(settings.target)


class DEFTRANSFER_OT_mirror_pairs(_Reported, bpy.types.Operator):
    """Add the mirror image of every pair (both meshes need a plane of mirror symmetry), as
    the marker picker's mirror does"""

    bl_idname = "deftransfer.mirror_pairs"
    bl_label = "Mirror Pairs"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        if not engine.library_available():
            raise DeftransferError("mirroring needs the deftransfer library in Blender's Python "
                                   "(SciPy); press Install in the deftransfer panel")
        from deftransfer.diagnostics import marker_symmetries
        from deftransfer.symmetry import mirrored_pairs

        settings = _settings(context)
        source, target = _source_target(settings)
        M = _checked(props.marker_array(settings), settings, engine.MARKERS_NAME)
        planes = marker_symmetries(source.V, target.V)
        if planes[0] is None or planes[1] is None:
            raise DeftransferError("no plane of mirror symmetry was found on both meshes; add "
                                   "the pairs of the other side by hand")
        new = mirrored_pairs(M, *planes)
        if not len(new):
            self.report({"INFO"}, "every pair has its mirror image already")
            return {"CANCELLED"}
        props.set_markers(settings, np.vstack([M, new]))
        settings.active_marker = len(M)
        self.report({"INFO"}, f"{len(new)} mirrored pairs added ({len(M)}-"
                              f"{len(M) + len(new) - 1}): check them")
        return {"FINISHED"}


def _engine(context) -> engine.LibraryEngine | engine.ExecutableEngine:
    prefs = props.preferences(context)
    return engine.engine_for(prefs.engine if prefs else "AUTO",
                             prefs.executable if prefs else "")


@dataclasses.dataclass
class _Job:
    """A transfer split at what may run outside Blender's main thread: ``compute(step)``
    touches no Blender data (it calls ``step(k)`` as it goes, up to ``steps``), and
    ``finish(context, result)`` writes its ``result`` into Blender's data."""

    steps: int
    compute: Callable[[Callable[[int], None]], Any]
    finish: Callable[[Any, Any], None]
    messages: engine.Messages
    done: int = 0


class _InThread:
    """An operator whose work runs in a thread while a modal timer keeps Blender
    responsive and shows the progress (:meth:`progress_step`, :meth:`tick`); when the
    thread ends, :meth:`thread_done` reports its outcome."""

    _thread: threading.Thread | None = None

    def start_thread(self, context, work: Callable[[], None], *, interval: float):
        """Run ``work`` in a thread, a timer looking at it every ``interval`` seconds."""
        self._thread = threading.Thread(target=work, daemon=True)
        self._thread.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(interval, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def progress_step(self) -> int:
        raise NotImplementedError

    def tick(self, context) -> None:
        """What the timer does besides the progress (nothing)."""

    def thread_done(self, context):
        raise NotImplementedError

    def modal(self, context, event):
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        wm = context.window_manager
        wm.progress_update(self.progress_step())
        self.tick(context)
        if self._thread.is_alive():
            return {"RUNNING_MODAL"}
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        return self.thread_done(context)


class _Transfer(_InThread, _Reported):
    """A long operator: :meth:`job` reads Blender's data; the computing then runs in a
    thread while a modal timer keeps Blender responsive and shows the progress, and the
    result is written when it ends. In background mode (scripts, tests) it all runs
    synchronously, in ``execute``."""

    def run(self, context):
        job = self.job(context)
        wm = context.window_manager
        wm.progress_begin(0, job.steps)
        if bpy.app.background or context.window is None:
            try:
                result = job.compute(wm.progress_update)
                job.finish(context, result)
            finally:
                wm.progress_end()
            _report_lines(self, job.messages)
            return {"FINISHED"}
        self._job, self._outcome = job, {}

        def work() -> None:
            try:
                self._outcome["result"] = job.compute(lambda k: setattr(job, "done", k))
            except Exception as err:  # reported in the main thread
                self._outcome["error"] = err

        return self.start_thread(context, work, interval=0.2)

    def progress_step(self) -> int:
        return self._job.done

    def thread_done(self, context):
        error = self._outcome.get("error")
        try:
            if error is not None:
                raise error
            self._job.finish(context, self._outcome["result"])
        except DeftransferError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        _report_lines(self, self._job.messages)
        return {"FINISHED"}


@dataclasses.dataclass
class _Planned:
    """The correspondence a transfer needs: its folder, and whether it must be made
    (with the panel's ``settings``); the panel's ``constraints`` for the transfer."""

    folder: Path
    source: Mesh
    target: Mesh
    markers: np.ndarray
    key: str
    cached: bool
    target_name: str
    settings: Settings
    constraints: Constraints

    def make(self, compute, messages: engine.Messages) -> None:
        """Make it unless cached (touches no Blender data)."""
        if self.cached:
            messages.info("correspondence: the target's, unchanged meshes and markers")
        else:
            compute.correspond(self.source, self.target, self.markers, self.folder, messages,
                               settings=self.settings)

    def remember(self) -> bpy.types.Object:
        """The target object, told which correspondence it has now."""
        obj = bpy.data.objects.get(self.target_name)
        if obj is None:
            raise DeftransferError(f"{self.target_name}: the target was deleted meanwhile")
        obj[CACHE_PROPERTY] = self.key
        return obj


def _cache_folder(key: str) -> Path:
    """Where the correspondence named ``key`` (:func:`engine.cache_key`) is kept: in
    Blender's temporary folder (this session's), else the user's scripts folder."""
    return Path(bpy.app.tempdir or bpy.utils.user_resource("SCRIPTS")) / "deftransfer" / key


def template_folder(target: Mesh, markers: Path) -> Path:
    """Where the ARKit button keeps the template's correspondence with ``target`` and the
    marker file ``markers`` (the template's default settings: the button has no others)."""
    key = engine.cache_key(engine.TEMPLATE_SOURCE, target, read_markers(markers), Settings())
    return _cache_folder(key)


def _planned(context) -> _Planned:
    """The correspondence of the panel's meshes, markers and options: the target's cached
    one while they are unchanged, else a new one to make."""
    settings = _settings(context)
    options, constraints = props.options_of(settings)
    source, target = _source_target(settings)
    M = props.marker_array(settings)
    if not len(M):
        raise DeftransferError("no marker pairs; add some (or Load Markers) in the deftransfer "
                               "panel")
    M = _checked(M, settings, engine.MARKERS_NAME)
    key = engine.cache_key(source, target, M, options)
    folder = _cache_folder(key)
    cached = settings.target.get(CACHE_PROPERTY) == key and (
        folder / CORRESPONDENCE_NAME).is_file()
    return _Planned(folder=folder, source=source, target=target, markers=M, key=key,
                    cached=cached, target_name=settings.target.name, settings=options,
                    constraints=constraints)


class DEFTRANSFER_OT_transfer_shape_keys(_Transfer, bpy.types.Operator):
    """Transfer every shape key of the source but its basis onto the target, as shape keys
    of the same names (blendshapes: the vertices a shape does not move stay still)"""

    bl_idname = "deftransfer.transfer_shape_keys"
    bl_label = "Transfer Shape Keys"
    bl_options = {"REGISTER", "UNDO"}

    def job(self, context) -> _Job:
        settings = _settings(context)
        if settings.source is None:
            raise DeftransferError("choose the source mesh in the deftransfer panel")
        names, V_poses = meshdata.shape_keys(settings.source)
        source_name = settings.source.name
        plan, compute, messages = _planned(context), _engine(context), engine.Messages()

        def work(step):
            plan.make(compute, messages)
            step(1)
            return compute.transfer(plan.folder, V_poses, shapes=True, messages=messages,
                                    constraints=plan.constraints)

        def finish(context, results):
            target = plan.remember()
            meshdata.set_shape_keys(target, names, results)
            messages.info(f"{len(names)} shape keys transferred from {source_name} onto "
                          f"{target.name} ({compute.name})")

        return _Job(steps=2, compute=work, finish=finish, messages=messages)


class DEFTRANSFER_OT_transfer_animation(_Transfer, bpy.types.Operator):
    """Animate the target with the source's evaluated mesh of every frame (armature, shape
    keys, modifiers): a PC2 point cache played by a Mesh Cache modifier on the target"""

    bl_idname = "deftransfer.transfer_animation"
    bl_label = "Transfer Animation"
    bl_options = {"REGISTER", "UNDO"}

    frame_start: IntProperty(name="Start", default=-1,
                             description="First frame (-1: the scene's start)")
    frame_end: IntProperty(name="End", default=-1,
                           description="Last frame (-1: the scene's end)")
    folder: StringProperty(name="Folder", subtype="DIR_PATH", default="",
                           description="Where the PC2 goes (empty: the panel's point cache "
                           "folder, else beside the .blend file)")

    def job(self, context) -> _Job:
        scene, settings = context.scene, _settings(context)
        start = scene.frame_start if self.frame_start < 0 else self.frame_start
        end = scene.frame_end if self.frame_end < 0 else self.frame_end
        if end < start:
            raise DeftransferError(f"frames {start} to {end}: the end is before the start")
        out = self._folder(settings)
        plan, compute, messages = _planned(context), _engine(context), engine.Messages()
        frames = range(start, end + 1)
        wm = context.window_manager
        wm.progress_begin(0, len(frames))
        try:
            V_frames = meshdata.evaluated_frames(context, settings.source, frames,
                                                 len(plan.source.V), step=wm.progress_update)
        finally:
            wm.progress_end()
        source_name, pc2_name = settings.source.name, bpy.path.clean_name(settings.target.name)

        def work(step):
            plan.make(compute, messages)
            step(1)
            results = compute.transfer(plan.folder, V_frames, shapes=False, messages=messages,
                                       constraints=plan.constraints)
            step(2)
            return _write_pc2(out / f"{pc2_name}.pc2", plan.target, results)

        def finish(context, path):
            target = plan.remember()
            _play(target, path, start)
            messages.info(f"{len(frames)} frames ({start}-{end}) of {source_name} transferred "
                          f"onto {target.name}: {path} ({compute.name})")

        return _Job(steps=3, compute=work, finish=finish, messages=messages)

    def _folder(self, settings) -> Path:
        chosen = self.folder or settings.cache_folder
        if chosen:
            return Path(bpy.path.abspath(chosen))
        if not bpy.data.filepath:
            raise DeftransferError("the .blend file is not saved: save it (the PC2 goes beside "
                                   "it) or choose a point cache folder")
        return Path(bpy.path.abspath("//"))


class DEFTRANSFER_OT_arkit_shapes(_Transfer, bpy.types.Operator, ImportHelper):
    """Make the bundled template head's shapes on the active mesh, as shape keys named as
    ARKit's blendshapes (deftransfer arkit), from a marker file of the template's landmarks
    on it (deftransfer markers --template arkit); shape keys of those names are updated"""

    bl_idname = "deftransfer.arkit_shapes"
    bl_label = "ARKit Shapes from Template"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default="*.yml;*.yaml;*.txt;*.cons", options={"HIDDEN"})
    # A property per option of deftransfer arkit's TemplateOptions (names), made from its
    # declaration as the panel's options are (option_properties.template_properties).
    __annotations__.update({p.name: props.blender_property(p)
                            for p in option_properties.template_properties()})

    def job(self, context) -> _Job:
        obj = context.active_object
        target = meshdata.mesh_of(obj)  # (not a mesh: says so)
        markers = Path(bpy.path.abspath(self.filepath)) if self.filepath else None
        if markers is None or not markers.is_file():
            raise DeftransferError(f"{self.filepath or 'no file'}: not a marker file; choose "
                                   "the one deftransfer markers --template arkit saved "
                                   "(template vertex first)")
        template = option_properties.template_from(
            {p.name: getattr(self, p.name) for p in option_properties.template_properties()})
        names, target_name = template.names, obj.name
        compute, messages = _engine(context), engine.Messages()
        # The template's correspondence with this mesh and markers, made once (the slow
        # step): a second click, or the other names, transfers only.
        folder = template_folder(target, markers)

        def work(step):
            return compute.arkit(target, markers, folder, names=names, messages=messages)

        def finish(context, made):
            shapes, results = made
            obj = bpy.data.objects.get(target_name)
            if obj is None:
                raise DeftransferError(f"{target_name}: the target was deleted meanwhile")
            keys = obj.data.shape_keys
            had = [n for n in shapes if keys is not None and n in keys.key_blocks]
            meshdata.set_shape_keys(obj, shapes, results)
            messages.info(f"{len(shapes)} shapes from the template ("
                          f"{'ARKit' if names == 'arkit' else 'ICT'} names) onto {obj.name} "
                          f"({compute.name})")
            if had:
                messages.warning(f"{obj.name}: {len(had)} shape keys of those names were "
                                 f"there and are updated in place: {', '.join(had)}")

        return _Job(steps=1, compute=work, finish=finish, messages=messages)


def _write_pc2(path: Path, target: Mesh, results: np.ndarray) -> Path:
    """Write the frames to ``path`` through the staged commit (it replaces only a point
    cache of this target's vertex count)."""
    fmt = output_format("pc2")
    poses = PoseSet(mesh=target, V_poses=results, name=path.stem,
                    names=tuple(f"{path.stem}-{k + 1:04d}" for k in range(len(results))))
    with Staging() as stage:
        for _, data in fmt.write(poses):
            stage.add(path, data, replaces=format_result_for(fmt, target, None))
        (written,) = stage.commit()
    return written


def _play(obj, path: Path, start: int) -> None:
    """A Mesh Cache modifier (first in the stack) playing ``path`` so that the target at
    frame ``start + k`` is the source's: the modifier plays sample k at frame Frame
    Start + k."""
    mod = obj.modifiers.get(MODIFIER_NAME) or obj.modifiers.new(MODIFIER_NAME, "MESH_CACHE")
    mod.cache_format = "PC2"
    mod.filepath = bpy.path.relpath(str(path)) if bpy.data.filepath else str(path)
    mod.time_mode, mod.play_mode = "FRAME", "SCENE"
    mod.frame_scale = 1.0
    mod.frame_start = start
    mod.interpolation = "NONE"
    index = list(obj.modifiers).index(mod)
    if index:
        obj.modifiers.move(index, 0)


def _redraw(context) -> None:
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type in ("PREFERENCES", "VIEW_3D"):
                area.tag_redraw()


class DEFTRANSFER_OT_install_solver(_InThread, bpy.types.Operator):
    """Install SciPy and the rest of what the deftransfer library needs into Blender's own
    Python, for this user and this Blender version (from the package index: about a
    minute, 150 MB), so that the add-on computes without anything else"""

    bl_idname = "deftransfer.install_solver"
    bl_label = "Install SciPy"

    def execute(self, context):
        progress = install.progress
        if progress.running:
            self.report({"INFO"}, f"an install is running already: {progress.line}")
            return {"CANCELLED"}
        folder = install.blender_site_folder()
        progress.running, progress.line, progress.steps = True, "starting pip", 0
        progress.result, progress.failed = "", False
        outcome: dict = {}

        def work() -> None:
            try:
                outcome["line"] = install.install(folder, on_line=progress.saw)
            except install.InstallError as err:
                outcome["error"] = str(err)
            except Exception as err:  # a bug: said in the panel and the info area
                outcome["error"] = f"the install failed: {type(err).__name__}: {err}"

        self._outcome, self._folder = outcome, folder
        if bpy.app.background or context.window is None:
            work()
            return self._finish(context)
        context.window_manager.progress_begin(0, 40)
        return self.start_thread(context, work, interval=0.25)

    def progress_step(self) -> int:
        return min(install.progress.steps, 40)

    def tick(self, context) -> None:
        _redraw(context)

    def thread_done(self, context):
        return self._finish(context)

    def _finish(self, context):
        progress = install.progress
        progress.running = False
        engine.forget_status()
        if context.window is not None:
            _redraw(context)
        if "error" in self._outcome:
            progress.result, progress.failed = self._outcome["error"], True
            self.report({"ERROR"}, progress.result)
            return {"CANCELLED"}
        install.use_site(self._folder)
        progress.result = self._outcome["line"]
        self.report({"INFO"}, progress.result)
        return {"FINISHED"}


class DEFTRANSFER_OT_uninstall_solver(_Reported, bpy.types.Operator):
    """Remove what Install put into Blender's Python (SciPy and the rest)"""

    bl_idname = "deftransfer.uninstall_solver"
    bl_label = "Uninstall"

    def run(self, context):
        try:
            line = install.uninstall(install.blender_site_folder())
        except install.InstallError as err:
            raise DeftransferError(str(err)) from err
        install.progress.result, install.progress.failed = line, False
        engine.forget_status()
        self.report({"INFO"}, line)
        return {"FINISHED"}


CLASSES = (DEFTRANSFER_OT_install_solver, DEFTRANSFER_OT_uninstall_solver,
           DEFTRANSFER_OT_add_pair, DEFTRANSFER_OT_remove_pair, DEFTRANSFER_OT_load_markers,
           DEFTRANSFER_OT_save_markers, DEFTRANSFER_OT_mirror_pairs,
           DEFTRANSFER_OT_transfer_shape_keys, DEFTRANSFER_OT_transfer_animation,
           DEFTRANSFER_OT_arkit_shapes)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
