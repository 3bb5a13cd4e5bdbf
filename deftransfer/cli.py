"""The ``deftransfer`` command line: argparse -> pipeline.

Results go to stdout (one summary line per command), progress and warnings to
stderr. A user error prints one line ``deftransfer: error: ...`` and exits 2;
``--debug`` shows the traceback too. SIGINT and SIGTERM stop the run cleanly
(temporary files removed, results committed whole or not at all) with one line
on stderr and exit status 130 and 143. Every name printed has its control
characters escaped (:func:`deftransfer.errors.printable`).
"""

from __future__ import annotations

import _thread
import argparse
import contextlib
import signal
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import FrameType

from . import __version__
from .errors import ConfigError, DeftransferError, DeftransferWarning, printable
from .settings import PAIR_WEIGHTS, SOLVERS
from .similarity import AXIS_SNAP_DEGREES

DEFAULT_OUT = "deftransfer-out"


def _pose_scale(value: str) -> float | str:
    if value == "auto":
        return value
    try:
        scale = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a positive number or 'auto', got {value!r}"
        ) from None
    if not scale > 0 or scale == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number or 'auto', got {value!r}")
    return scale


def _checked(convert, ok, expected: str):
    """An argparse type: ``convert(value)`` that ``ok`` accepts, else "expected ..."."""
    def parse(value: str):
        try:
            x = convert(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {value!r}") from None
        if not ok(x):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {value!r}")
        return x
    return parse


_count = _checked(int, lambda n: n >= 1, "a whole number >= 1")
_positive = _checked(float, lambda x: x > 0, "a positive number")


def _vertex(value: str) -> int:
    try:
        out = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a vertex index") from None
    if out < 0:
        raise argparse.ArgumentTypeError(f"{value!r}: vertex indices are 0-based, not negative")
    return out


def _list(item):
    """An argparse type: a comma-separated list of ``item``."""

    def parse(value: str) -> list:
        return [item(v.strip()) for v in value.split(",") if v.strip()]

    return parse


def _vertex_pair(value: str) -> tuple[int, int]:
    parts = value.split(":")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"{value!r}: expected SOURCE:TARGET vertex indices")
    return _vertex(parts[0]), _vertex(parts[1])


def _tolerance(value: str) -> float:
    try:
        out = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if not 0 <= out < float("inf"):
        raise argparse.ArgumentTypeError(f"{value!r}: expected a tolerance >= 0")
    return out


def _schedule(value: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in value.replace(" ", "").split(",") if v)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated weights like 0,10,50,250, got {value!r}"
        ) from None


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors in our one-line format (exit 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        self.exit(2, f"deftransfer: error: {printable(message)}\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``deftransfer`` parser: a subcommand per command, each with its flag groups."""
    parser = _Parser(
        prog="deftransfer",
        description="Deformation transfer for triangle meshes (Sumner & Popovic 2004).",
    )
    parser.add_argument("--version", action="version", version=f"deftransfer {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    common, out, html = _common_flags(), _out_flag(), _html_flag()
    solve, scale = _solve_flags(), _pose_scale_flag()
    constrain, fmt = _constraint_flags(), _format_flags()
    _add_correspond(sub.add_parser, [common, out, html, solve])
    _add_transfer(sub.add_parser, [common, out, html, scale, constrain, fmt])
    _add_run(sub.add_parser, [common, out, html, solve, scale, constrain, fmt])
    _add_markers(sub.add_parser, [common])
    _add_demo(sub.add_parser, [common, html, fmt])
    _add_view(sub.add_parser, [common])
    _add_blender(sub.add_parser, [common])
    _add_batch(sub.add_parser, [common, out])
    return parser


# Flag groups (parents of the subcommands' parsers)


def _common_flags() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    common.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    return common


def _out_flag() -> argparse.ArgumentParser:
    out = argparse.ArgumentParser(add_help=False)
    out.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                     help=f"output folder (default: ./{DEFAULT_OUT})")
    return out


def _html_flag() -> argparse.ArgumentParser:
    html = argparse.ArgumentParser(add_help=False)
    html.add_argument("--no-html", action="store_true", help="do not write the HTML previews")
    return html


def _solve_flags() -> argparse.ArgumentParser:
    """The correspondence's settings (they override a --settings file's)."""
    solve = argparse.ArgumentParser(add_help=False)
    solve.add_argument("--settings", metavar="FILE", help="YAML file of solver settings")
    solve.add_argument("--closest-point", choices=("surface", "vertex"),
                       help="closest points on the target surface (default) or its vertices")
    solve.add_argument("--solver", choices=SOLVERS,
                       help="sparse factorisation (default auto: CHOLMOD if installed, else "
                       "SuperLU, on a METIS ordering for large meshes)")
    solve.add_argument("--pair-weight", choices=PAIR_WEIGHTS,
                       help="the transfer weighs each target triangle by its number of pairs "
                       "(count, the paper's; default) or by its area; recorded in the "
                       "correspondence")
    solve.add_argument("--w-closest", type=_schedule, metavar="W0,W1,...",
                       help="closest-point weight schedule "
                       "(default 0,10,50,250,1000,2000,3000,5000)")
    solve.add_argument("--match-max-distance", type=_positive, metavar="FRACTION",
                       help="matching cut-off, fraction of the target's bbox diagonal (0.05)")
    solve.add_argument("--rotation", metavar="auto|markers|none|x90,...",
                       help="rotation from source to target frame: auto (default) takes the "
                       "markers' fit, snapped to the nearest axis-aligned rotation within "
                       f"{AXIS_SNAP_DEGREES:g} deg; markers: the fit as it is (a target in "
                       "any orientation); none; or turns about axes such as x90 or x90,y180")
    return solve


def _constraint_flags() -> argparse.ArgumentParser:
    """Vertex constraints of the transfer (they replace the config's fields they set)."""
    constrain = argparse.ArgumentParser(add_help=False)
    # Comma-separated lists, repeatable: a flag that took several words would swallow
    # `run`'s CONFIG.
    constrain.add_argument("--follow", action="extend", type=_list(_vertex_pair),
                           metavar="S:T[,S:T...]",
                           help="target vertex T moves as source vertex S (e.g. a foot)")
    constrain.add_argument("--fixed", action="extend", type=_list(_vertex), metavar="T[,T...]",
                           help="target vertices kept at rest in every pose")
    constrain.add_argument("--still", action="store_true",
                           help="keep target vertices at rest where the matched source does "
                           "not move")
    constrain.add_argument("--no-still", action="store_true",
                           help="no still vertices, even for --shapes (which turns --still on)")
    constrain.add_argument("--still-tolerance", type=_tolerance, metavar="TOL",
                           help="--still, with source vertices moving less than TOL of its "
                           "size taken as still (default 1e-6)")
    constrain.add_argument("--no-constraints", action="store_true",
                           help="ignore the config's constraints: (flags given still apply)")
    return constrain


def _format_flags() -> argparse.ArgumentParser:
    """What the results are written as."""
    fmt = argparse.ArgumentParser(add_help=False)
    fmt.add_argument("--format", action="append", metavar="FMT[,FMT]", dest="formats",
                     help="result formats, repeatable or comma-separated: obj (default), glb, "
                     "pc2, mdd, npz, usd, usdc, usda, usdz")
    fmt.add_argument("--fps", type=_positive, metavar="N",
                     help="frame rate of the glb animation, the USD time codes and the MDD times "
                     "(default 30), "
                     "and the animation page's speed")
    fmt.add_argument("--link-materials", action="store_true",
                     help="OBJ results name the target's .mtl files where they are (a path "
                     "relative to the results) instead of copying them and their textures "
                     "into the results folder")
    fmt.add_argument("--shapes", action="store_true", default=None,
                     help="the poses are independent shapes (blendshapes), not frames: no "
                     "animation, a page with a weight slider per shape, and --still on")
    return fmt


def _pose_scale_flag() -> argparse.ArgumentParser:
    scale = argparse.ArgumentParser(add_help=False)
    scale.add_argument("--pose-scale", type=_pose_scale, metavar="S|auto",
                       help="multiply the poses by S before transferring ('auto' estimates it)")
    return scale


# Subcommands

#: ``add_parser`` of the subcommands (name and options -> the subcommand's parser).
AddParser = Callable[..., argparse.ArgumentParser]
Parents = list[argparse.ArgumentParser]


def _add_correspond(add: AddParser, parents: Parents) -> None:
    p = add("correspond", parents=parents,
            help="triangle correspondence between a source and a target mesh",
            description="Compute the triangle correspondence; writes "
            "DIR/correspondence.npz (and DIR/correspondence.html).")
    p.add_argument("source", help="source reference mesh (OBJ, glb, USD or FBX)")
    p.add_argument("target", help="target reference mesh (OBJ, glb, USD or FBX)")
    p.add_argument("markers", help="marker file: YAML, .txt or .cons (0-based source:target)")
    p.add_argument("--strict", action="store_true",
                   help="make the marker warnings errors (nothing is written)")


def _add_transfer(add: AddParser, parents: Parents) -> None:
    p = add("transfer", parents=parents,
            help="transfer source poses to the target",
            description="Write DIR/<pose>.obj (and HTML previews) for every pose.")
    p.add_argument("--poses", nargs="+", metavar="POSE",
                   help="source pose files (the source reference re-posed): OBJ, or glb "
                   "morph targets, pc2, mdd or npz holding several poses (default: a glb "
                   "source reference's own morph targets, as --shapes)")
    p.add_argument("--correspondence", metavar="FILE",
                   help="correspondence file (default: DIR/correspondence.npz)")
    p.add_argument("--solver", choices=SOLVERS,
                   help="sparse factorisation (default: as recorded in the correspondence)")
    p.add_argument("--pair-weight", choices=PAIR_WEIGHTS,
                   help="weigh each target triangle by its pairs' count or by its area "
                   "(default: as recorded in the correspondence)")


def _add_run(add: AddParser, parents: Parents) -> None:
    p = add("run", parents=parents,
            help="correspond and transfer a config's poses in one go",
            description="Run a config (source/target/markers/poses, paths relative "
            "to it).")
    p.add_argument("config", help="YAML config")
    p.add_argument("--strict", action="store_true",
                   help="make the marker warnings errors (nothing is written)")


def _add_markers(add: AddParser, parents: Parents) -> None:
    p = add("markers", parents=parents,
            help="pick marker pairs in the browser (writes DIR/markers.html)",
            description="Write DIR/markers.html: the two rest meshes side by side; "
            "click a vertex on each to add a marker pair, then Save downloads "
            "markers.yml. Works offline (plotly.min.js is written beside it).")
    p.add_argument("source", help="source reference mesh (OBJ, glb, USD or FBX)")
    p.add_argument("target", help="target reference mesh (OBJ, glb, USD or FBX)")
    p.add_argument("--markers", metavar="FILE",
                   help="start from this marker file (YAML, .txt or .cons) to fix or extend it")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder (default: ./{DEFAULT_OUT})")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")


def _add_demo(add: AddParser, parents: Parents) -> None:
    p = add("demo", parents=parents,
            help="run the bundled demo (two generated creatures, a walk cycle)",
            description="Transfer the bundled demo's 16-pose walk from a long, low "
            "creature to a tall, long-necked one (models shipped with deftransfer) "
            "and write the results with their pages; prints DIR/index.html.")
    p.add_argument("--out", default="deftransfer-demo", metavar="DIR",
                   help="output folder (default: ./deftransfer-demo)")


def _add_view(add: AddParser, parents: Parents) -> None:
    p = add("view", parents=parents, help="print (and open) DIR/index.html",
            description="Print the path of a results folder's DIR/index.html (the "
            "page linking the reference pair, the correspondence, the animation "
            "and every pose); --open opens it in the default browser.")
    p.add_argument("dir", nargs="?", default=DEFAULT_OUT, help=f"output folder ({DEFAULT_OUT})")
    p.add_argument("--open", action="store_true", help="open it in the default browser")


def _add_blender(add: AddParser, parents: Parents) -> None:
    p = add("blender", parents=parents, help="write the Blender add-on's zip",
            description="Write DIR/deftransfer_blender.zip, the add-on for Blender 4.2 to 5.x: "
            "install it with Edit > Preferences > Add-ons > Install from Disk (docs/blender.md).")
    p.add_argument("--out", default=".", metavar="DIR",
                   help="output folder (default: the current folder)")
def _add_batch(add: AddParser, parents: Parents) -> None:
    p = add("batch", parents=parents,
            help="every clip of a manifest onto every target, on Dask",
            description="Run a batch manifest (a source, its clips, the targets; paths "
            "relative to it) on a Dask cluster: DIR/<target>/correspondence.npz once per "
            "target, then DIR/<target>/<clip>.<suffix> (OBJs in DIR/<target>/<clip>/) per "
            "clip. Up-to-date results are skipped. Needs pip install \"deftransfer[batch]\"; "
            "docs/batch.md describes the manifest.")
    p.add_argument("manifest", help="YAML batch manifest")
    p.add_argument("--workers", type=_count, metavar="N",
                   help="worker processes of the local cluster (default: one per core)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="use the running Dask cluster at ADDRESS (tcp://host:8786) instead of "
                   "a local one; its workers need deftransfer and the same paths")
    p.add_argument("--force", action="store_true", help="redo the results that are up to date")


@contextlib.contextmanager
def _warnings_to_stderr() -> Iterator[None]:
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"deftransfer: warning: {printable(message)}", file=sys.stderr)

    with warnings.catch_warnings():
        warnings.simplefilter("always", DeftransferWarning)
        warnings.showwarning = show
        yield


def _overrides(args: argparse.Namespace) -> dict:
    return {
        "closest_point": args.closest_point,
        "solver": args.solver,
        "pair_weight": args.pair_weight,
        "w_closest": args.w_closest,
        "match_max_distance": args.match_max_distance,
        "rotation": args.rotation,
    }


def _constraints(args: argparse.Namespace):
    """The constraints the flags give (None: no flag)."""
    from .settings import Constraints

    still = args.still_tolerance if args.still_tolerance is not None else (args.still or None)
    if args.no_still:
        if still is not None:
            raise ConfigError("--no-still and --still (or --still-tolerance) contradict each "
                              "other; give one")
        still = False
    if not (args.follow or args.fixed or still is not None or args.no_constraints):
        return None
    return Constraints(follow=args.follow or [], fixed=args.fixed or [], still=still)


def _print_notes(report) -> None:
    for note in report.notes:
        print(f"deftransfer: note: {printable(note)}", file=sys.stderr)


def _files_summary(report) -> str:
    n = len(report.files)
    return f"{n} file{'' if n == 1 else 's'} in {printable(report.out_dir)}"


def _cmd_correspond(args: argparse.Namespace) -> int:
    from .pipeline import load_settings, run_correspond

    settings = load_settings(args.settings, **_overrides(args))
    report, _ = run_correspond(args.source, args.target, args.markers, out_dir=args.out,
                               settings=settings, html=not args.no_html, quiet=args.quiet,
                               strict=args.strict)
    _print_notes(report)
    c, t = report.counts, report.timings
    print(f"correspondence: {c['pairs']} triangle pairs, {c['target_unmatched']} of "
          f"{c['target_triangles']} target triangles unmatched, {c['markers']} markers, "
          f"target = source x {c['similarity']}; {t['correspondence']:.2f} s; "
          f"{printable(report.out_dir / 'correspondence.npz')}")
    return 0


def _cmd_markers(args: argparse.Namespace) -> int:
    from .pipeline import run_markers

    report = run_markers(args.source, args.target, args.markers, out_dir=args.out)
    _print_notes(report)
    c = report.counts
    mirror = "mirror helper on" if c["mirror"] else "no plane of symmetry on both meshes"
    pairs = f"{c['markers']} pair{'' if c['markers'] == 1 else 's'}"
    print(f"markers: {pairs} loaded, {mirror}; open {report.index.resolve()}")
    if args.open:
        import webbrowser

        webbrowser.open(report.index.resolve().as_uri())
    return 0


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
    from .pipeline import run_transfer

    report, _ = run_transfer(args.poses, out_dir=args.out, correspondence=args.correspondence,
                             pose_scale=args.pose_scale, solver=args.solver,
                             html=not args.no_html, quiet=args.quiet,
                             constraints=_constraints(args), formats=args.formats,
                             fps=args.fps, shapes=bool(args.shapes),
                             pair_weight=args.pair_weight, keep_results=False,
                             link_materials=args.link_materials)
    _print_notes(report)
    _print_transfer(report)
    return 0


def _cmd_run(args: argparse.Namespace, config: str | Path | None = None) -> int:
    from .pipeline import run_config

    t0 = time.perf_counter()
    rep_c, rep_t, comparison = run_config(
        config or args.config, out_dir=args.out, settings_file=getattr(args, "settings", None),
        overrides=_overrides(args) if hasattr(args, "closest_point") else {},
        pose_scale=getattr(args, "pose_scale", None), html=not args.no_html, quiet=args.quiet,
        constraints=_constraints(args) if hasattr(args, "follow") else None,
        replace_constraints=getattr(args, "no_constraints", False),
        formats=getattr(args, "formats", None), fps=getattr(args, "fps", None),
        shapes=getattr(args, "shapes", None),
        strict=getattr(args, "strict", False),
        link_materials=getattr(args, "link_materials", False),
    )
    _print_notes(rep_c)
    c = rep_c.counts
    print(f"correspondence: {c['pairs']} triangle pairs, {c['target_unmatched']} of "
          f"{c['target_triangles']} target triangles unmatched, target = source x "
          f"{c['similarity']}; {rep_c.timings['correspondence']:.2f} s")
    if comparison:
        print(f"compared with the config's target poses: mean RMS "
              f"{comparison['mean_rms_percent']:.2f} %, mean max "
              f"{comparison['mean_max_percent']:.2f} %, max {comparison['max_percent']:.2f} % "
              "of the target's bbox diagonal")
    _print_notes(rep_t)
    _print_transfer(rep_t)
    print(f"done in {time.perf_counter() - t0:.2f} s")
    return 0


#: The bundled demo (models, walk and config), shipped inside the package.
DEMO_CONFIG = Path(__file__).resolve().parent / "demo" / "demo.yaml"


def _cmd_demo(args: argparse.Namespace) -> int:
    if not DEMO_CONFIG.is_file():
        raise ConfigError(
            f"{DEMO_CONFIG}: the demo files are missing from this installation of deftransfer; "
            "reinstall it (pip install --force-reinstall deftransfer)"
        )
    return _cmd_run(args, config=DEMO_CONFIG)


def _cmd_blender(args: argparse.Namespace) -> int:
    from .pipeline import run_blender_addon

    report = run_blender_addon(args.out)
    _print_notes(report)
    print(f"Blender add-on: {printable(report.files[0].resolve())}; install it in Blender "
          "with Edit > Preferences > Add-ons > Install from Disk")
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from .pipeline import run_view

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
    "demo": _cmd_demo,
    "view": _cmd_view,
    "blender": _cmd_blender,
    "batch": _cmd_batch,
}


class _Stopped(BaseException):
    """Raised in the main thread by SIGTERM or SIGINT, so that every ``finally`` and
    ``with`` on the way out runs (staged temporary files are removed)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


#: Exit status and message per signal (128 + the signal number, as shells report it);
#: SIGTERM only where the system has it. Ctrl-C is SIGINT everywhere (exit 130).
_STOPS = {getattr(signal, name): stop for name, stop in
          (("SIGINT", (130, "interrupted")), ("SIGTERM", (143, "terminated")))
          if hasattr(signal, name)}


#: How soon a stop that came inside an import is tried again (seconds).
_RETRY_STOP = 0.02

#: importlib's own modules (frozen ones are named so until ``importlib`` is imported).
_IMPORT_SYSTEM = ("importlib._bootstrap", "importlib._bootstrap_external",
                  "_frozen_importlib", "_frozen_importlib_external")


def _importing(frame: FrameType | None) -> bool:
    """True if ``frame`` runs inside an import (importlib's code is among its callers)."""
    while frame is not None:
        if frame.f_globals.get("__name__") in _IMPORT_SYSTEM:
            return True
        frame = frame.f_back
    return False


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`_Stopped` (once: a repeat while cleaning up is
    ignored, so the clean-up finishes); the previous handlers come back afterwards.

    A signal that comes while a module is being imported is raised once the import is
    over (tried again every :data:`_RETRY_STOP` seconds, and at the latest when the
    block ends): an exception raised inside an import can crash the process. orjson's
    module initialisation (plotly's JSON engine, imported as the first page is written)
    does not check the imports it makes itself, and a stop raised inside its import of
    zoneinfo made it read a null pointer (SIGSEGV, exit -11, no message) or, going on
    importing with the exception set, wait forever for importlib's module lock.
    """
    if threading.current_thread() is not threading.main_thread():
        yield  # signals go to the main thread; a CLI run from another one keeps the defaults
        return
    stopped: list[int] = []
    waiting: list[int] = []  # the signal that came inside an import, not raised yet
    timers: list[threading.Timer] = []
    scheduled = threading.Event()  # a retry is on its way
    closing = False

    def retry() -> None:
        scheduled.clear()
        _thread.interrupt_main(waiting[0])  # runs the handler again, in the main thread

    def handler(signum: int, frame: FrameType | None) -> None:
        if stopped or closing:
            return
        if _importing(frame):
            if not waiting:
                waiting.append(signum)
            if not scheduled.is_set():
                scheduled.set()
                timers.append(threading.Timer(_RETRY_STOP, retry))
                timers[-1].daemon = True
                timers[-1].start()
            return
        stopped.append(signum)
        raise _Stopped(waiting[0] if waiting else signum)

    previous = {s: signal.signal(s, handler) for s in _STOPS}
    ok = False
    try:
        yield
        ok = True
    finally:
        try:
            closing = True
            for timer in timers:
                timer.cancel()
                timer.join()  # a retry that fired runs the handler here, which ignores it
            if ok and waiting and not stopped:
                raise _Stopped(waiting[0])
        finally:
            for s, h in previous.items():
                signal.signal(s, h)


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
        with _stop_on_signals():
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
        stop = _stop_in_chain(err)
        if stop is None:
            raise
        return _stopped(stop)
    except (_Stopped, KeyboardInterrupt) as err:
        return _stopped(err)


def _stop_in_chain(err: BaseException) -> BaseException | None:
    """The :class:`_Stopped` or KeyboardInterrupt that caused ``err``, if one did."""
    seen: set[int] = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, (_Stopped, KeyboardInterrupt)):
            return err
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return None


def _stopped(err: BaseException) -> int:
    """One line on stderr and the exit status of a stop by SIGINT or SIGTERM."""
    signum = err.signum if isinstance(err, _Stopped) else signal.SIGINT
    code, what = _STOPS[signum]
    print(f"deftransfer: {what} ({signal.Signals(signum).name})", file=sys.stderr)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
