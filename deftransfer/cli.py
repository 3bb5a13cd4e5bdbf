"""The ``deftransfer`` command line: argparse -> options -> :mod:`deftransfer.commands`.

Results go to stdout (one summary line per command), progress and warnings to
stderr. A user error prints one line ``deftransfer: error: ...`` and exits 2;
``--debug`` shows the traceback too. SIGINT and SIGTERM stop the run cleanly
(temporary files removed, results committed whole or not at all) with one line
on stderr and exit status 130 and 143. Every name printed has its control
characters escaped (:func:`deftransfer.errors.printable`).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import sys
import time
import traceback
import warnings
from collections.abc import Iterator, Sequence

from . import __version__
from .errors import DeftransferError, DeftransferWarning, printable
from .flags import argparse_type, given, option_flags
from .options import count
from .settings import (
    Constraints,
    Given,
    OutputOptions,
    Settings,
    TemplateOptions,
    TransferOptions,
)
from .signals import Stopped, stop_in_chain, stop_on_signals, stop_status

DEFAULT_OUT = "deftransfer-out"


_count = argparse_type(count)


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors in our one-line format (exit 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        self.exit(2, f"deftransfer: error: {printable(message)}\n")


@functools.cache
def build_parser() -> argparse.ArgumentParser:
    """The ``deftransfer`` parser: a subcommand per command, each with its flag groups
    (the options' flags made from their declarations, :mod:`deftransfer.flags`).

    Made once a process (8 ms): :func:`main` called again (a script, the tests) parses
    with the same parser, which parsing leaves as it was."""
    parser = _Parser(
        prog="deftransfer",
        description="Deformation transfer for triangle meshes (Sumner & Popovic 2004).",
    )
    parser.add_argument("--version", action="version", version=f"deftransfer {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    common, out, meshes, strict = _common_flags(), _out_flag(), _meshes_args(), _strict_flag()
    solve, constrain = _solve_flags(), _constraint_flags()

    def output(command: str) -> argparse.ArgumentParser:
        return option_flags(OutputOptions, command=command)

    groups = {
        "correspond": [common, out, output("correspond"), meshes, solve, strict],
        "transfer": [common, out, output("transfer"),
                     option_flags(TransferOptions, command="transfer"), constrain],
        "run": [common, out, output("run"), solve, option_flags(TransferOptions, command="run"),
                constrain, strict],
        "markers": [common, _meshes_args(source_optional=True)],
        # (no --no-constraints: arkit reads no config whose constraints it could ignore)
        "arkit": [common, out, output("arkit"), solve, option_flags(Constraints),
                  option_flags(TemplateOptions)],
        "demo": [common, output("demo")],
        "batch": [common, out],
    }
    for name in SUBCOMMANDS:
        _add_subcommand(sub, name, groups.get(name, [common]))
    return parser


# Flag groups (parents of the subcommands' parsers)


def _common_flags() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    common.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    return common


def _out_flag() -> argparse.ArgumentParser:
    out = argparse.ArgumentParser(add_help=False)
    names, keywords = _out(DEFAULT_OUT, f"./{DEFAULT_OUT}")
    out.add_argument(*names, **keywords)
    return out


def _meshes_args(*, source_optional: bool = False) -> argparse.ArgumentParser:
    meshes = argparse.ArgumentParser(add_help=False)
    meshes.add_argument("source", help="source reference mesh (OBJ, glb, gltf, USD or FBX)"
                        + ("; left out with --template" if source_optional else ""),
                        **({"nargs": "?"} if source_optional else {}))
    meshes.add_argument("target", help="target reference mesh (OBJ, glb, gltf, USD or FBX)")
    meshes.add_argument("--object", metavar="NAME",
                        help="read only the mesh (or node) NAME of a glTF scene of several "
                        "meshes (of each reference that has one), not the whole scene as parts")
    return meshes


def _strict_flag() -> argparse.ArgumentParser:
    strict = argparse.ArgumentParser(add_help=False)
    strict.add_argument("--strict", action="store_true",
                        help="make the marker warnings errors (nothing is written)")
    return strict


def _solve_flags() -> argparse.ArgumentParser:
    """The correspondence's settings (they override a --settings file's)."""
    solve = option_flags(Settings)
    solve.add_argument("--settings", metavar="FILE", help="YAML file of solver settings")
    return solve


def _constraint_flags() -> argparse.ArgumentParser:
    """Vertex constraints of the transfer (they replace the config's fields they set)."""
    constrain = option_flags(Constraints)
    # Not a constraint: how the flags' constraints combine with the config's.
    constrain.add_argument("--no-constraints", action="store_true",
                           help="ignore the config's constraints: (flags given still apply)")
    return constrain


# Subcommands

#: A subcommand's own argument: its names and ``add_argument``'s keywords.
Argument = tuple[tuple[str, ...], dict]


def _arg(*names: str, **keywords) -> Argument:
    return names, keywords


def _out(default: str, shown: str) -> Argument:
    return _arg("--out", default=default, metavar="DIR", help=f"output folder (default: {shown})")


#: The subcommands, in the order ``deftransfer --help`` lists them: the line it gives
#: each, the subcommand's description (its own --help) and its own arguments (what it
#: shares with others comes from the flag groups, :func:`build_parser`).
SUBCOMMANDS: dict[str, tuple[str, str, tuple[Argument, ...]]] = {
    "correspond": (
        "triangle correspondence between a source and a target mesh",
        "Compute the triangle correspondence; writes DIR/correspondence.npz (and "
        "DIR/correspondence.html).",
        (_arg("markers", help="marker file: YAML, .txt or .cons (0-based source:target)"),)),
    "transfer": (
        "transfer source poses to the target",
        "Write DIR/<pose>.obj (and HTML previews) for every pose.",
        (_arg("--poses", nargs="+", metavar="POSE",
              help="source pose files (the source reference re-posed): OBJ, or glb morph "
              "targets, pc2, mdd or npz holding several poses (default: a glb source "
              "reference's own morph targets, as --shapes)"),
         _arg("--correspondence", metavar="FILE",
              help="correspondence file (default: DIR/correspondence.npz)"))),
    "run": (
        "correspond and transfer a config's poses in one go",
        "Run a config (source/target/markers/poses, paths relative to it).",
        (_arg("config", help="YAML config"),)),
    "markers": (
        "pick marker pairs in the browser (writes DIR/markers.html)",
        "Write DIR/markers.html: the two rest meshes side by side; click a vertex on each "
        "to add a marker pair, then Save downloads markers.yml. Works offline "
        "(plotly.min.js is written beside it).",
        (_arg("--markers", metavar="FILE",
              help="start from this marker file (YAML, .txt or .cons) to fix or extend it"),
         _arg("--template", metavar="NAME",
              help="the bundled template head as the source (arkit): give only TARGET; the "
              "page asks for the target's counterpart of each of its 68 landmarks in turn, "
              "for deftransfer arkit"),
         _out(DEFAULT_OUT, f"./{DEFAULT_OUT}"),
         _arg("--open", action="store_true", help="open the page in the default browser"))),
    "arkit": (
        "the bundled template head's shapes on a head, as ARKit blendshapes",
        "Correspond the bundled template head (the ICT FaceKit's, MIT) with TARGET from the "
        "marker file's pairs (template vertex first: its 68 landmarks), then write TARGET "
        "with every template shape as an ARKit-named blendshape (glb morph targets by "
        "default) and the blendshapes page.",
        (_arg("target", help="target head mesh (OBJ or glb)"),
         _arg("--markers", metavar="FILE", required=True,
              help="marker file: template vertex, then target vertex (0-based)"),
         _arg("--correspondence", metavar="FILE",
              help="reuse the correspondence.npz of an earlier run on this target with these "
              "markers: only the shapes are transferred (the correspondence is the slow "
              "step), with its own settings (no correspondence settings with it)"))),
    "demo": (
        "run the bundled demo (two generated creatures, a walk cycle)",
        "Transfer the bundled demo's 16-pose walk from a long, low creature to a tall, "
        "long-necked one (models shipped with deftransfer) and write the results with "
        "their pages; prints DIR/index.html.",
        (_out("deftransfer-demo", "./deftransfer-demo"),)),
    "view": (
        "print (and open) DIR/index.html",
        "Print the path of a results folder's DIR/index.html (the page linking the "
        "reference pair, the correspondence, the animation and every pose); --open opens "
        "it in the default browser.",
        (_arg("dir", nargs="?", default=DEFAULT_OUT, help=f"output folder ({DEFAULT_OUT})"),
         _arg("--open", action="store_true", help="open it in the default browser"))),
    "inspect": (
        "say what deftransfer reads of mesh files",
        "One paragraph per file: the mesh deftransfer will read (vertices, triangles, "
        "parts with their counts, materials), morph targets, animations, skins, up axis "
        "and units, extensions, and every warning; a file that would be refused says why "
        "(exit status 1).",
        (_arg("files", nargs="+", metavar="FILE", help="mesh files (OBJ, glb, gltf)"),
         _arg("--object", metavar="NAME", help="describe only the mesh or node NAME"))),
    "blender": (
        "write the Blender add-on's zip",
        "Write DIR/deftransfer_blender.zip, the add-on for Blender 4.2 to 5.x: install it "
        "with Edit > Preferences > Add-ons > Install from Disk (docs/blender.md).",
        (_out(".", "the current folder"),)),
    "batch": (
        "every clip of a manifest onto every target, on Dask",
        "Run a batch manifest (a source, its clips, the targets; paths relative to it) on "
        "a Dask cluster: DIR/<target>/correspondence.npz once per target, then "
        "DIR/<target>/<clip>.<suffix> (OBJs in DIR/<target>/<clip>/) per clip. Up-to-date "
        "results are skipped. Needs pip install \"deftransfer[batch]\"; docs/batch.md "
        "describes the manifest.",
        (_arg("manifest", help="YAML batch manifest"),
         _arg("--workers", type=_count, metavar="N",
              help="worker processes of the local cluster (default: one per core)"),
         _arg("--scheduler", metavar="ADDRESS",
              help="use the running Dask cluster at ADDRESS (tcp://host:8786) instead of a "
              "local one; its workers need deftransfer and the same paths"),
         _arg("--force", action="store_true", help="redo the results that are up to date"))),
}


def _add_subcommand(sub, name: str, parents: list[argparse.ArgumentParser]) -> None:
    help_, description, arguments = SUBCOMMANDS[name]
    parser = sub.add_parser(name, parents=parents, help=help_, description=description)
    for names, keywords in arguments:
        parser.add_argument(*names, **keywords)


@contextlib.contextmanager
def _warnings_to_stderr() -> Iterator[None]:
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"deftransfer: warning: {printable(message)}", file=sys.stderr)

    with warnings.catch_warnings():
        warnings.simplefilter("always", DeftransferWarning)
        warnings.showwarning = show
        yield


def _constraints(args: argparse.Namespace) -> Constraints | None:
    """The constraints the flags give (None: no flag)."""
    set_ = given(args, Constraints)
    return Constraints(**set_) if set_ else None


def _given(args: argparse.Namespace) -> Given:
    """What the flags set over a config's options."""
    return Given(settings=given(args, Settings), transfer=given(args, TransferOptions),
                 output=given(args, OutputOptions), constraints=_constraints(args),
                 replace_constraints=getattr(args, "no_constraints", False))


def _print_notes(report) -> None:
    for note in report.notes:
        print(f"deftransfer: note: {printable(note)}", file=sys.stderr)


def _files_summary(report) -> str:
    n = len(report.files)
    return f"{n} file{'' if n == 1 else 's'} in {printable(report.out_dir)}"


def _cmd_correspond(args: argparse.Namespace) -> int:
    from .commands import load_settings, picked_references, run_correspond

    settings = load_settings(args.settings, **given(args, Settings))
    output = OutputOptions(**given(args, OutputOptions))
    source, target = picked_references(args.source, args.target, args.object)
    report, _ = run_correspond(source, target, args.markers, out_dir=args.out,
                               settings=settings, html=output.html, quiet=args.quiet,
                               strict=args.strict)
    _print_notes(report)
    c, t = report.counts, report.timings
    print(f"correspondence: {c['pairs']} triangle pairs, {c['target_unmatched']} of "
          f"{c['target_triangles']} target triangles unmatched, {c['markers']} markers, "
          f"target = source x {c['similarity']}; {t['correspondence']:.2f} s; "
          f"{printable(report.out_dir / 'correspondence.npz')}")
    _print_part_map(c)
    return 0


def _print_part_map(counts: dict) -> None:
    """The part map of meshes of several pieces, a ``parts:`` line per source part."""
    if counts.get("part_map"):
        print("\n".join(f"parts: {line}" for line in counts["part_map"].splitlines()))


def _cmd_markers(args: argparse.Namespace) -> int:
    from .commands import picked_references, run_markers

    if args.template is not None:
        source, target = args.source, args.target
        if args.object is not None:
            from .io import read_mesh

            target = read_mesh(target, args.object)
    else:
        source, target = picked_references(args.source, args.target, args.object)
    report = run_markers(source, target, args.markers, out_dir=args.out,
                         template=args.template)
    _print_notes(report)
    c = report.counts
    mirror = "mirror helper on" if c["mirror"] else "no plane of symmetry on both meshes"
    pairs = f"{c['markers']} pair{'' if c['markers'] == 1 else 's'}"
    guided = f", {c['landmarks']} template landmarks to place" if "landmarks" in c else ""
    print(f"markers: {pairs} loaded, {mirror}{guided}; open {report.index.resolve()}")
    if args.open:
        import webbrowser

        webbrowser.open(report.index.resolve().as_uri())
    return 0


def _cmd_arkit(args: argparse.Namespace) -> int:
    from .commands import load_settings, run_arkit

    t0 = time.perf_counter()
    asked = given(args, Settings)  # none: the defaults, or a reused file's own
    settings = load_settings(args.settings, **asked) if args.settings or asked else None
    rep_c, rep_t = run_arkit(args.target, args.markers, out_dir=args.out,
                             correspondence=args.correspondence,
                             template=TemplateOptions(**given(args, TemplateOptions)),
                             settings=settings, constraints=_constraints(args),
                             output=OutputOptions(**given(args, OutputOptions)),
                             quiet=args.quiet)
    return _print_run(rep_c, rep_t, {}, seconds=time.perf_counter() - t0)


def _print_transfer(report) -> None:
    c, t = report.counts, report.timings
    per_pose = 1e3 * t["transfer"] / max(c["poses"], 1)
    scale = f", poses scaled by {c['pose_scale']:.4g}" if c.get("pose_scale", 1.0) != 1.0 else ""
    where = report.index if report.index else report.out_dir
    extra = (f" (+{c['factorisations'] - 1} for poses' still vertices)"
             if c.get("factorisations", 1) > 1 else "")
    weight = ", pairs weighted by area" if c.get("pair_weight") == "area" else ""
    print(f"transfer: {c['poses']} poses, factorisation {t['factorisation']:.2f} s "
          f"({c['backend']}){extra}, {per_pose:.1f} ms per pose{scale}{weight}; "
          f"{_files_summary(report)}; {printable(where)}")


def _cmd_transfer(args: argparse.Namespace) -> int:
    from .commands import Within, run_transfer

    report, _ = run_transfer(args.poses, out_dir=args.out, correspondence=args.correspondence,
                             options=TransferOptions(**given(args, TransferOptions)),
                             constraints=_constraints(args),
                             output=OutputOptions(**given(args, OutputOptions)),
                             quiet=args.quiet, within=Within(keep_results=False))
    _print_notes(report)
    _print_transfer(report)
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from .commands import run_config

    t0 = time.perf_counter()
    reports = run_config(args.config, out_dir=args.out, settings_file=args.settings,
                         given=_given(args), quiet=args.quiet, strict=args.strict)
    return _print_run(*reports, seconds=time.perf_counter() - t0)


def _cmd_demo(args: argparse.Namespace) -> int:
    from .commands import run_demo

    t0 = time.perf_counter()
    reports = run_demo(out_dir=args.out, given=_given(args), quiet=args.quiet)
    return _print_run(*reports, seconds=time.perf_counter() - t0)


def _print_run(rep_c, rep_t, comparison: dict, *, seconds: float) -> int:
    """What ``run`` and ``demo`` print: the correspondence, the comparison with the
    config's target poses, the transfer."""
    _print_notes(rep_c)
    c = rep_c.counts
    if "reused" in c:  # (arkit --correspondence)
        print(f"correspondence: reused {printable(c['reused'])}")
    else:
        print(f"correspondence: {c['pairs']} triangle pairs, {c['target_unmatched']} of "
              f"{c['target_triangles']} target triangles unmatched, target = source x "
              f"{c['similarity']}; {rep_c.timings['correspondence']:.2f} s")
        _print_part_map(c)
    if comparison:
        print(f"compared with the config's target poses: mean RMS "
              f"{comparison['mean_rms_percent']:.2f} %, mean max "
              f"{comparison['mean_max_percent']:.2f} %, max {comparison['max_percent']:.2f} % "
              "of the target's bbox diagonal")
    _print_notes(rep_t)
    _print_transfer(rep_t)
    print(f"done in {seconds:.2f} s")
    return 0


def _cmd_blender(args: argparse.Namespace) -> int:
    from .blender.packaging import run_blender_addon

    report = run_blender_addon(args.out)
    _print_notes(report)
    print(f"Blender add-on: {printable(report.files[0].resolve())}; install it in Blender "
          "with Edit > Preferences > Add-ons > Install from Disk")
    return 0


def _cmd_inspect(args: argparse.Namespace) -> int:
    from .commands import describe
    from .errors import MeshError

    refused = 0
    for k, path in enumerate(args.files):
        try:
            text = describe(path, args.object)
        except MeshError as err:
            refused += 1
            text = f"refused: {err}"
        print(("\n" if k else "") + text)
    return 1 if refused else 0


def _cmd_view(args: argparse.Namespace) -> int:
    from .commands import run_view

    report = run_view(args.dir)
    _print_notes(report)
    print(printable(report.index))
    if args.open:
        import webbrowser

        webbrowser.open(report.index.as_uri())
    return 0


def _cmd_batch(args: argparse.Namespace) -> int:
    from .batch import run_batch

    report = run_batch(args.manifest, out_dir=args.out, workers=args.workers,
                       scheduler=args.scheduler, force=args.force, quiet=args.quiet)
    _print_notes(report)
    for row in report.failed:
        if args.debug and row.traceback:
            print(row.traceback, end="", file=sys.stderr)
        print(f"deftransfer: error: {printable(row.target)}/{printable(row.clip)}: "
              f"{printable(row.error)}", file=sys.stderr)
    rows = [(row.target, row.clip, row.status, str(row.frames) if row.frames else "",
             f"{row.seconds:.2f}" if row.seconds else "") for row in report.rows]
    head = ("target", "clip", "status", "frames", "seconds")
    widths = [max(len(printable(r[i])) for r in [head, *rows]) for i in range(len(head))]
    for r in [head, *rows]:
        print("  ".join(printable(c).ljust(w) if i < 3 else printable(c).rjust(w)
                        for i, (c, w) in enumerate(zip(r, widths, strict=True))).rstrip())
    done = sum(row.status == "done" for row in report.rows)
    where = f"{report.workers} workers" if report.workers else "nothing to do"
    print(f"batch: {done} done, {len(report.rows) - done - len(report.failed)} up to date, "
          f"{len(report.failed)} failed ({where}); {report.seconds:.2f} s; "
          f"{printable(report.out_dir)}")
    return 2 if report.failed else 0


#: What the CLI adds to a library error about a parameter: the flag that sets it.
_FLAG_HINTS = {
    "out_dir": " with --out",
    "correspondence": " (or pass --correspondence FILE)",
    "poses": " with --poses FILE [FILE ...]",
    "formats": " (--format)",
    "fps": " (--fps)",
    "scheduler": " (--scheduler)",
    "workers": " (--workers, --scheduler)",
}


def _message(err: DeftransferError) -> str:
    """The library's message, with the flag that fixes it where the CLI has one."""
    return f"{err}{_FLAG_HINTS.get(getattr(err, 'parameter', None) or '', '')}"


_COMMANDS = {
    "correspond": _cmd_correspond,
    "transfer": _cmd_transfer,
    "run": _cmd_run,
    "markers": _cmd_markers,
    "arkit": _cmd_arkit,
    "demo": _cmd_demo,
    "view": _cmd_view,
    "inspect": _cmd_inspect,
    "blender": _cmd_blender,
    "batch": _cmd_batch,
}













@contextlib.contextmanager
def _tolerant_streams() -> Iterator[None]:
    """Characters stdout or stderr cannot encode (``→`` or a name's ``é`` on a console
    without UTF-8, such as Windows' cp1252 or a POSIX locale) are written as escapes
    (``\\u2192``) instead of failing the command; the error handlers come back after."""
    changed = []
    for stream in (sys.stdout, sys.stderr):
        if getattr(stream, "errors", None) == "strict" and hasattr(stream, "reconfigure"):
            try:
                stream.reconfigure(errors="backslashreplace")
            except (ValueError, OSError):  # a closed or detached stream: leave it
                continue
            changed.append(stream)
    try:
        yield
    finally:
        for stream in changed:
            with contextlib.suppress(ValueError, OSError):
                stream.reconfigure(errors="strict")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 success, 2 user error, 130/143 on SIGINT/SIGTERM)."""
    with _tolerant_streams():
        return _main(argv)


def _main(argv: Sequence[str] | None) -> int:
    args = None
    try:
        with stop_on_signals():
            args = build_parser().parse_args(argv)
            with _warnings_to_stderr():
                return _COMMANDS[args.command](args)
    except DeftransferError as err:
        if args is not None and args.debug:
            traceback.print_exc()
        print(f"deftransfer: error: {_message(err)}", file=sys.stderr)
        return 2
    except Exception as err:
        # A signal that lands inside library code may come out wrapped: a class body
        # being set up when it arrives turns it into a RuntimeError (narwhals, imported
        # by plotly while a page is made, does this). A stop is a stop all the same.
        stop = stop_in_chain(err)
        if stop is None:
            raise
        return _stopped(stop)
    except (Stopped, KeyboardInterrupt) as err:
        return _stopped(err)






def _stopped(err: BaseException) -> int:
    code, line = stop_status(err)
    print(line, file=sys.stderr)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
