"""The package's shape (STYLE.md): imports point one way, private names stay home.

Read from the source with :mod:`ast`, so nothing is imported and every import
counts: at module level, inside functions, and under ``if TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
import functools
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "deftransfer"


def module_files(folder: Path, prefix: tuple[str, ...] = ()) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` under ``folder``."""
    found = {}
    for path in sorted(folder.rglob("*.py")):
        parts = prefix + path.relative_to(folder).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        found[".".join(parts)] = path
    return found


def parsed(path: Path) -> ast.Module:
    """The syntax tree of ``path`` (parsed once for all the checks while it is unchanged)."""
    return syntax_tree(path.read_bytes(), str(path))


@functools.cache
def syntax_tree(source: bytes, name: str) -> ast.Module:
    return ast.parse(source, name)


def walked(path: Path) -> tuple[ast.AST, ...]:
    """Every node of :func:`parsed`'s tree, in :func:`ast.walk`'s order (walked once for
    all the checks while the file is unchanged)."""
    return _walked(path.read_bytes(), str(path))


@functools.cache
def _walked(source: bytes, name: str) -> tuple[ast.AST, ...]:
    return tuple(ast.walk(syntax_tree(source, name)))


def imported_from(module: str, path: Path, node: ast.ImportFrom) -> str:
    """The absolute name of the module a ``from ... import`` in ``module`` reads."""
    if not node.level:
        return node.module or ""
    base = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    parent = base[: len(base) - node.level + 1]  # one level up per extra dot
    return ".".join(parent + ([node.module] if node.module else []))


def imports(module: str, path: Path) -> Iterator[tuple[str, list[str], int]]:
    """``(module imported, names taken from it, line)`` for every import in ``path``."""
    for node in walked(path):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, [], node.lineno
        elif isinstance(node, ast.ImportFrom):
            yield (imported_from(module, path, node), [alias.name for alias in node.names],
                   node.lineno)


def import_graph() -> dict[str, set[str]]:
    """Module -> the package's modules it imports (``from p import m`` imports ``p.m``).

    A submodule's implicit import of its parent package is left out: Python
    initialises the parent first, so it closes no cycle.
    """
    modules = module_files(ROOT / PACKAGE, (PACKAGE,))
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for module, path in modules.items():
        for name, names, _ in imports(module, path):
            targets = [f"{name}.{n}" for n in names if f"{name}.{n}" in modules]
            if len(targets) < len(names) or not names:
                targets.append(name)
            graph[module] |= {t for t in targets if t in modules and t != module}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (as a path that ends where it starts) per back edge of a depth-first search."""
    found, state, stack = [], dict.fromkeys(graph, 0), []  # 0 new, 1 on the stack, 2 done

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state[nxt] == 1:
                found.append(stack[stack.index(nxt):] + [nxt])
            elif state[nxt] == 0:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if state[node] == 0:
            visit(node)
    return found


def test_the_graph_sees_every_kind_of_import():
    graph = import_graph()
    assert "deftransfer.output.filesystem" in graph["deftransfer.output.commit"]  # from . import
    assert "deftransfer.mesh" in graph["deftransfer.io.obj.read"]  # from ...mesh import Mesh
    assert "deftransfer.commands" in graph["deftransfer.cli"]  # inside a function
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]


def test_no_import_cycle_in_the_package():
    found = cycles(import_graph())
    assert not found, "import cycles: " + "; ".join(" -> ".join(c) for c in found)


def test_mesh_and_geometry_import_no_io():
    graph = import_graph()
    for module in ("deftransfer.mesh", "deftransfer.geometry"):
        assert not {m for m in graph[module] if m.startswith("deftransfer.io")}, module


def private_names(module: str, path: Path) -> list[str]:
    """``file:line: from X import _name`` for every private name ``path`` imports from
    another module (``__dunder__`` names such as ``__version__`` are not private)."""
    found = []
    for name, names, line in imports(module, path):
        private = [n for n in names if n.startswith("_") and not n.endswith("__")]
        found += [f"{path.name}:{line}: from {name} import {n}" for n in private]
    return found


def private_attributes(module: str, path: Path) -> list[str]:
    """``file:line: X._name`` for every private attribute ``path`` reads from something it
    imported from the package (``from deftransfer import linalg`` ... ``linalg._solve``)."""
    bound: dict[str, str] = {}  # local name -> what it is in the package
    for node in walked(path):
        if isinstance(node, ast.ImportFrom):
            source = imported_from(module, path, node)
            if source.split(".")[0] == PACKAGE:
                bound |= {a.asname or a.name: f"{source}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            bound |= {a.asname: a.name for a in node.names
                      if a.asname and a.name.split(".")[0] == PACKAGE}
    return [f"{path.name}:{node.lineno}: {bound[node.value.id]}.{node.attr}"
            for node in walked(path)
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
            and node.value.id in bound and node.attr.startswith("_")
            and not node.attr.endswith("__")]


def private_imports() -> list[str]:
    """:func:`private_names` and :func:`private_attributes` of every module of the package
    and of the tests."""
    local = {**module_files(ROOT / PACKAGE, (PACKAGE,)), **module_files(ROOT / "tests")}
    return [f"{path.parent.relative_to(ROOT)}/{entry}" for module, path in local.items()
            for entry in private_names(module, path) + private_attributes(module, path)]


def test_private_imports_are_found(tmp_path):
    path = tmp_path / "user.py"
    path.write_text("from __future__ import annotations\nfrom . import __version__, _a\n"
                    "def f():\n    from .io.glb import _chunks_of, glb_bytes\n")
    assert private_names("deftransfer.user", path) == [
        "user.py:2: from deftransfer import _a",
        "user.py:4: from deftransfer.io.glb import _chunks_of",
    ]
    path.write_text("import numpy as np\nimport deftransfer.io.glb as g\n"
                    "from deftransfer import linalg\n"
                    "def f():\n    return linalg._order(g._chunks, np._core, linalg.__all__)\n")
    assert private_attributes("tests.test_user", path) == [
        "user.py:5: deftransfer.linalg._order",
        "user.py:5: deftransfer.io.glb._chunks",
    ]


def test_no_private_name_is_imported_from_another_module():
    found = private_imports()
    assert not found, "private names imported across modules:\n" + "\n".join(found)


#: Modules that exist on only one family of systems: none may be imported when a module
#: of the package is (Windows has no fcntl, termios, pwd, grp or resource; POSIX no
#: msvcrt or winreg). Import them inside the function that needs them, with a fallback.
ONE_SYSTEM_ONLY = {"fcntl", "termios", "tty", "pty", "pwd", "grp", "resource", "posix",
                   "syslog", "msvcrt", "winreg", "winsound", "_winapi"}


def module_level_imports(path: Path) -> Iterator[tuple[str, int]]:
    """``(module, line)`` of the imports that run when ``path`` is imported: at module
    level, in class bodies and under ``if``/``try`` there, not inside functions."""
    todo = list(parsed(path).body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        if isinstance(node, ast.Import):
            yield from ((alias.name, node.lineno) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level:
            yield node.module or "", node.lineno
        todo += list(ast.iter_child_nodes(node))


def test_module_level_imports_are_found(tmp_path):
    path = tmp_path / "m.py"
    path.write_text("import os, fcntl\ntry:\n    import termios\nexcept ImportError:\n    pass\n"
                    "class A:\n    from resource import getrusage\n"
                    "def f():\n    import msvcrt\n")
    assert sorted(module_level_imports(path)) == [("fcntl", 1), ("os", 1), ("resource", 7),
                                                  ("termios", 3)]


def test_no_module_imports_what_only_one_system_has():
    found = [f"{path.relative_to(ROOT)}:{line}: import {name}"
             for path in module_files(ROOT / PACKAGE).values()
             for name, line in module_level_imports(path)
             if name.split(".")[0] in ONE_SYSTEM_ONLY]
    assert not found, ("modules importing what only one system has (import it inside the "
                       "function that needs it):\n" + "\n".join(found))


#: Modules only Blender's Python has: the add-on's modules (deftransfer.blender) import
#: them, no other module of the package may.
BLENDER_ONLY = {"bpy", "bmesh", "blf", "gpu", "gpu_extras", "mathutils", "bpy_extras",
                "addon_utils"}


def test_only_the_blender_add_on_imports_blender():
    graph = import_graph()
    modules = module_files(ROOT / PACKAGE, (PACKAGE,))
    # (its packaging, which imports nothing of Blender's, is for the blender command)
    addon = {m for m in modules if m.startswith(f"{PACKAGE}.blender")} - {
        f"{PACKAGE}.blender.packaging"}
    found = [f"{module}:{line}: import {name}" for module in sorted(set(modules) - addon)
             for name, _, line in imports(module, modules[module])
             if name.split(".")[0] in BLENDER_ONLY]
    found += [f"{module} imports {', '.join(sorted(graph[module] & addon))}"
              for module in sorted(set(modules) - addon) if graph[module] & addon]
    assert not found, "Blender's modules imported outside deftransfer.blender:\n" + "\n".join(
        found)
    # The add-on's package itself imports none at import time (Blender reads its
    # bl_info, and `deftransfer blender` its files, outside Blender).
    init = modules[f"{PACKAGE}.blender"]
    assert not [name for name, _ in module_level_imports(init)
                if name.split(".")[0] in BLENDER_ONLY]


def numeric_constants(path: Path) -> Iterator[tuple[str, int, bool]]:
    """``(name, line, documented)`` for every module-level UPPER_CASE number of ``path``;
    documented: a comment on the line above (``#:``) or on its own line."""
    lines = path.read_text().splitlines()
    for node in parsed(path).body:
        if not isinstance(node, (ast.Assign, ast.AnnAssign)) or node.value is None:
            continue
        target = node.targets[0] if isinstance(node, ast.Assign) else node.target
        if not isinstance(target, ast.Name) or not target.id.lstrip("_").isupper():
            continue
        try:
            value = eval(compile(ast.Expression(node.value), str(path), "eval"), {})
        except Exception:  # not a literal expression: no number
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        above = lines[node.lineno - 2].lstrip() if node.lineno > 1 else ""
        yield target.id, node.lineno, above.startswith("#") or "#" in lines[node.end_lineno - 1]


def test_every_number_outside_settings_says_what_it_is():
    """Defaults and tolerances live in settings.py; a number elsewhere is an
    implementation detail (a buffer size, a poll interval, a format's version, a page's
    layout) or a tolerance of one module only, and its comment says which."""
    bare = [f"{path.relative_to(ROOT)}:{line} {name}"
            for path in module_files(ROOT / PACKAGE).values() if path.name != "settings.py"
            for name, line, documented in numeric_constants(path) if not documented]
    assert not bare, "undocumented numeric constants: " + ", ".join(bare)


#: The output transaction and what runs the commands: no file format imports them.
ABOVE_THE_FORMATS = ("output", "commands", "batch", "cli", "blender", "web")
#: The calls that put files into a folder: the output transaction's alone.
WRITING_CALLS = {"replace", "rename", "fsync", "link", "mkstemp", "TemporaryFile"}


def test_io_holds_only_formats():
    """``io`` makes and reads bytes: it imports neither the output transaction nor what
    uses it, and renames, syncs or links no file (that is :mod:`deftransfer.output`'s)."""
    graph = import_graph()
    modules = module_files(ROOT / PACKAGE, (PACKAGE,))
    fmt = [m for m in modules if m == f"{PACKAGE}.io" or m.startswith(f"{PACKAGE}.io.")]
    above = tuple(f"{PACKAGE}.{name}" for name in ABOVE_THE_FORMATS)
    found = [f"{module} imports {other}" for module in sorted(fmt)
             for other in sorted(graph[module]) if other.startswith(above)]
    for module in fmt:
        for node in walked(modules[module]):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in WRITING_CALLS
                    and isinstance(node.func.value, ast.Name)
                    and node.func.value.id in ("os", "tempfile", "shutil")):
                found.append(f"{module}:{node.lineno}: {node.func.value.id}.{node.func.attr}")
    assert not found, "io is for formats only:\n" + "\n".join(found)
    assert {f"{PACKAGE}.output.atomic", f"{PACKAGE}.output.commit"} <= set(modules)


def test_tests_take_their_builders_from_helpers_not_conftest():
    """Shared builders live in tests/helpers.py, a plain module; conftest.py holds only
    fixtures, which pytest hands out: importing it by name makes a second copy of it."""
    found = [f"{path.name}:{node.lineno}" for path in sorted((ROOT / "tests").glob("*.py"))
             for node in walked(path)
             if isinstance(node, ast.ImportFrom) and node.module == "conftest"
             or isinstance(node, ast.Import) and any(a.name == "conftest" for a in node.names)]
    assert not found, "import from helpers instead: " + ", ".join(found)


#: What the commands share, below them: none of these imports a command's module.
BELOW_THE_COMMANDS = ("report", "streaming", "pages", "references")


def test_what_the_commands_share_imports_no_command():
    graph = import_graph()
    commands = f"{PACKAGE}.commands"
    shared = {f"{commands}.{name}" for name in BELOW_THE_COMMANDS}
    assert shared <= set(graph), "a shared module of the commands is gone: update the list"
    found = [f"{module} imports {other}" for module in sorted(shared)
             for other in sorted(graph[module])
             if other.startswith(f"{commands}.") and other not in shared]
    assert not found, "a command imports what it shares, not the other way:\n" + "\n".join(found)



#: What drives the commands (front ends and the batch): no command imports them.
ABOVE_THE_COMMANDS = ("cli", "batch", "blender")


def test_no_command_imports_what_drives_it():
    graph = import_graph()
    above = tuple(f"{PACKAGE}.{name}" for name in ABOVE_THE_COMMANDS)
    found = [f"{module} imports {other}" for module in sorted(graph)
             if module.startswith(f"{PACKAGE}.commands")
             for other in sorted(graph[module]) if other.startswith(above)]
    assert not found, "an import that runs back up:\n" + "\n".join(found)

#: The most lines a module may have, a function's body (its docstring aside) and the
#: parameters a function may take (``self`` and ``cls`` aside): units a newcomer can
#: hold in their head (issue 28). Static web files are not Python, so not counted.
MODULE_LINES, FUNCTION_LINES, PARAMETERS = 600, 60, 8
#: The units allowed to be larger, each with why (``module`` or ``module:function``,
#: ``module:Class.method``). An entry that is no longer needed fails the test, so the
#: list stays true.
LARGER_UNITS = {
    "settings": "the one place every default and option is declared, each with its "
                "reason (its docstring says so)",
    "correspondence:correspond": "the public API: the meshes, markers and every weight "
                                 "as keywords; its body the steps in order (pieces, "
                                 "deformation, fitted pieces, matching, stats)",
    "deformation:deformed_source": "the paper's Sec. 5 solve as the public API's "
                                   "keywords",
    "correspondence:_fitted_pieces": "the correspondence's state at that step, each a "
                                     "keyword (both meshes, their pieces, the markers)",
    "correspondence:_piece_triangle_pairs": "the matching's inputs for each piece pair, "
                                            "each a keyword",
    "deformation:_closest_point_term": "one closest-point step's inputs: the deformed "
                                       "source, the target's surface and the weights",
    "transfer:Transfer.__init__": "the public API: the target, the correspondence and "
                                  "every solver option as keywords",
    "transfer:Transfer._checked": "checks the constructor's inputs, one per keyword",
    "rigid:RigidPieces._overrides": "the per-piece rules, one keyword each",
    "pieces:place_costs": "both sides' pieces, arrays and shapes, passed by keyword",
    "io.correspondence_file:stored_correspondence": "one keyword per array of the file",
    "web.figures:mesh_trace": "plotly's mesh3d attributes, each an optional keyword",
    "web.correspondence_page:correspondence_html": "the public API: the arrays of a "
                                                   "correspondence, each a keyword",
    "web.correspondence_page:_correspondence_traces": "the page's arrays, already checked",
    "web.pages:animation_html": "the public API: both frame stacks and their faces",
    "web.picker:markers_html": "the public API: both meshes, the markers and the "
                               "picker's options, each a keyword",
    "blender.ui:DEFTRANSFER_UL_markers.draw_item": "Blender's UIList.draw_item signature",
    "commands.correspond:run_correspond": "the command's files and option groups as "
                                          "keywords (the public API)",
    "commands.arkit:run_arkit": "the command's files (a correspondence to reuse among "
                                "them) and option groups as keywords (the public API)",
    "commands.transfer:_scaled_and_factorised": "the solver's inputs, read by the "
                                                "command, passed on by keyword",
    "commands.pages:stage_pose_pages": "the pages' inputs, each a keyword",
    "commands.pages:_index_page": "what the index links and shows, each a keyword",
    # Grown by issue 33 (the guided picking and the add-on's button) as this list was
    # made: to split with that work (the marker operators apart from the transfer ones).
    "blender.operators": "issue 33's add-on button landed in it; to split with that work",
    "commands.markers:run_markers": "issue 33's guided picking landed in it; to split with "
                                    "that work",
}


def unit_sizes() -> Iterator[tuple[str, int, int, str]]:
    """``(unit, lines, parameters, where)`` of every module and function of the package."""
    for module, path in module_files(ROOT / PACKAGE).items():
        tree = parsed(path)
        yield (module, len(path.read_text(encoding="utf-8").splitlines()), 0,
               str(path.relative_to(ROOT)))
        scopes = [(node, "") for node in tree.body]
        while scopes:
            node, prefix = scopes.pop()
            if isinstance(node, ast.ClassDef):
                scopes += [(child, f"{prefix}{node.name}.") for child in node.body]
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            body = node.body
            if (isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                    and isinstance(body[0].value.value, str)):
                body = body[1:] or body
            lines = node.end_lineno - body[0].lineno + 1
            a = node.args
            named = [*a.posonlyargs, *a.args, *a.kwonlyargs]
            count = len(named) + (a.vararg is not None) + (a.kwarg is not None)
            count -= bool(named) and named[0].arg in ("self", "cls")
            yield (f"{module}:{prefix}{node.name}", lines, count,
                   f"{path.relative_to(ROOT)}:{node.lineno}")


def test_no_unit_is_larger_than_a_newcomer_can_hold_unless_it_says_why():
    larger, allowed = [], []
    for unit, lines, params, where in unit_sizes():
        big = lines > (FUNCTION_LINES if ":" in unit else MODULE_LINES) or params > PARAMETERS
        if big and unit in LARGER_UNITS:
            allowed.append(unit)
        elif big:
            larger.append(f"{where} {unit}: {lines} lines, {params} parameters")
    assert not larger, ("split these, or add them to LARGER_UNITS with why:\n"
                        + "\n".join(larger))
    stale = sorted(set(LARGER_UNITS) - set(allowed))
    assert not stale, "no longer larger: take them off LARGER_UNITS: " + ", ".join(stale)


def test_no_package_exports_a_name_that_is_also_one_of_its_modules():
    """Once anything imports a package's module, Python sets the package's attribute of
    that name to the module, over a name the package exports (lazily, deftransfer.lazy):
    ``deftransfer.web.correspondence_colors`` was the function or its module, depending
    on which ran first."""
    import importlib

    modules = module_files(ROOT / PACKAGE, (PACKAGE,))
    packages = [m for m, path in modules.items() if path.name == "__init__.py"]
    clashes = []
    for package in packages:
        exported = set(getattr(importlib.import_module(package), "__all__", ()))
        inside = {m.rpartition(".")[2] for m in modules if m.rpartition(".")[0] == package}
        clashes += [f"{package}.{name}" for name in sorted(exported & inside)]
    assert len(packages) >= 8 and not clashes, clashes
