"""Options declared once (deftransfer.options, deftransfer.flags): each option group's
fields make the CLI's flags, the config's keys and the API's keywords."""

import dataclasses

import pytest

from deftransfer.cli import build_parser
from deftransfer.errors import ConfigError
from deftransfer.flags import flags_of, given, option_flags
from deftransfer.options import Flag, declared, from_mapping, option, option_fields, positive
from deftransfer.settings import (
    Constraints,
    OutputOptions,
    Settings,
    TemplateOptions,
    TransferOptions,
)

GROUPS = (Settings, TransferOptions, OutputOptions, Constraints)


@dataclasses.dataclass(frozen=True)
class Example:
    """An option group as a new feature would add one."""

    size: float = option(2.0, "how big", unit="metres",
                         flags=(Flag("--size", parse=positive, metavar="M"),))
    loud: bool = option(False, "say more", flags=(Flag("--loud", const=True),
                                                  Flag("--quiet-please", const=False)))


def test_a_new_group_is_a_flag_a_config_key_and_a_keyword_at_once():
    parser = option_flags(Example)
    assert given(parser.parse_args([]), Example) == {}
    args = parser.parse_args(["--size", "3.5", "--loud"])
    assert Example(**given(args, Example)) == Example(size=3.5, loud=True)
    assert from_mapping(Example, {"size": 4}, "job.yml: example") == Example(size=4)
    with pytest.raises(ConfigError, match=r"job.yml: example: unknown setting 'siz' "
                                          r"\(known: loud, size\)"):
        from_mapping(Example, {"siz": 4}, "job.yml: example")
    assert "how big, in metres (default 2)" in parser.format_help().replace("\n ", "")
    with pytest.raises(ConfigError, match="--quiet-please and --loud contradict"):
        given(parser.parse_args(["--loud", "--quiet-please"]), Example)


@pytest.mark.parametrize("group", GROUPS)
def test_every_option_has_help_and_a_flag_named_after_it(group):
    for field in option_fields(group):
        d = declared(field)
        assert d.help and d.flags, field.name
        # the first flag spells the option (--format: one format per flag, repeated)
        assert d.flags[0].name.lstrip("-").replace("-", "_").removeprefix("no_") in (
            field.name, field.name.rstrip("s")), field.name


def _flags(command: str) -> set[str]:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return {s for a in sub.choices[command]._actions for s in a.option_strings}


@pytest.mark.parametrize(("command", "groups"), [
    ("correspond", (Settings, OutputOptions)),
    ("transfer", (TransferOptions, Constraints, OutputOptions)),
    ("run", (Settings, TransferOptions, Constraints, OutputOptions)),
    ("demo", (OutputOptions,)),
    ("arkit", (Settings, Constraints, TemplateOptions, OutputOptions)),
])
def test_each_command_offers_the_flags_its_groups_declare_for_it(command, groups):
    """An option's ``commands`` say which command lines have its flags: those have them
    all, the others none (but a flag another of their groups declares)."""
    offered = {f.name for g in groups for field in option_fields(g)
               if declared(field).for_command(command) for f in declared(field).flags}
    others = {f.name for g in groups for field in option_fields(g)
              if not declared(field).for_command(command) for f in declared(field).flags}
    assert offered <= _flags(command)
    assert not (others - offered) & _flags(command)


def test_an_option_s_commands_choose_its_command_lines():
    assert "--format" not in _flags("correspond") and "--no-html" in _flags("correspond")
    assert "--shapes" not in _flags("arkit") and "--rename" in _flags("arkit")
    assert "--pair-weight" in _flags("transfer") and "--pose-scale" in _flags("run")


def _help(command: str, flag: str) -> str:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return next(a.help for a in sub.choices[command]._actions if flag in a.option_strings)


def test_a_default_is_shown_as_each_command_has_it():
    """arkit writes glb unless told (morph targets), the others obj; and arkit, which
    reads no config, offers no --no-constraints."""
    assert _help("arkit", "--format").endswith("(default glb)")
    assert _help("transfer", "--format").endswith("(default obj)")
    assert "--no-constraints" not in _flags("arkit") and "--no-constraints" in _flags("run")


def test_the_config_takes_every_option_of_its_sections(tmp_path):
    from deftransfer.io import read_config
    from deftransfer.options import option_names

    assert "w_closest" in option_names(Settings, config=True)
    (tmp_path / "m.yml").write_text("markers: ['0:0', '1:1', '2:2']\n")
    (tmp_path / "c.yml").write_text(
        "source: {reference: s.obj}\ntarget: {reference: t.obj}\nmarkers: m.yml\n"
        "output: {formats: [glb], fps: 12, shapes: true, html: false}\n"
        "constraints: {fixed: [1], still: 0.001}\n")
    config = read_config(tmp_path / "c.yml")
    assert config.output == OutputOptions(formats=("glb",), fps=12.0, shapes=True, html=False)
    assert config.constraints.still == 0.001 and config.constraints.fixed.tolist() == [1]


def test_still_takes_a_tolerance_over_the_switch():
    from deftransfer.settings import STILL_TOLERANCE

    parser = option_flags(Constraints)
    assert given(parser.parse_args(["--still"]), Constraints) == {"still": True}
    assert Constraints(**given(parser.parse_args(["--still"]), Constraints)).still \
        == STILL_TOLERANCE
    assert given(parser.parse_args(["--still", "--still-tolerance", "1e-4"]),
                 Constraints) == {"still": 1e-4}


@pytest.mark.parametrize(("group", "values", "message"), [
    (TransferOptions, {"pose_scale": -1}, r"pose_scale: expected a positive number or 'auto'"),
    (TransferOptions, {"solver": "fast"}, r"solver: expected one of auto, "),
    (OutputOptions, {"fps": 0}, r"fps: expected a positive number of frames per second"),
    (OutputOptions, {"shapes": "yes"}, r"shapes: expected true or false, found 'yes'"),
])
def test_the_groups_check_their_values(group, values, message):
    with pytest.raises(ConfigError, match=message):
        group(**values)


def test_the_blender_engine_passes_only_declared_flags():
    """The add-on's executable engine runs ``deftransfer correspond`` and ``transfer``
    with flags: each must be one the command offers (made from the declarations)."""
    import ast

    from helpers import ROOT

    tree = ast.parse((ROOT / "deftransfer" / "blender" / "engine.py").read_text())
    used = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.List) and node.elts and isinstance(node.elts[0], ast.Constant) \
                and node.elts[0].value in ("correspond", "transfer"):
            flags = {n.value for n in ast.walk(node)
                     if isinstance(n, ast.Constant) and isinstance(n.value, str)
                     and n.value.startswith("--")}
            used.setdefault(node.elts[0].value, set()).update(flags)
    assert used.keys() == {"correspond", "transfer"}
    assert "--shapes" in used["transfer"] and "--no-html" in used["correspond"]
    for command, flags in used.items():
        assert flags <= _flags(command), (command, flags - _flags(command))


@pytest.mark.parametrize("options", [
    Settings(w_identity=0.0123456789, w_closest=(0.0, 10.0, 77.5), closest_point="vertex",
             closest_point_neighbours=9, solver="splu", rotation="x90,y180"),
    Constraints(follow=[[1, 2], [3, 4]], fixed=[5, 6], still=False, rigid=("teeth", "eyes"),
                contacts=True),
    Constraints(still=2.5e-5, contacts=False),
    OutputOptions(formats=("glb", "pc2"), fps=24.0, shapes=True, html=False),
], ids=["settings", "constraints", "still-tolerance", "output"])
def test_flags_of_is_the_command_line_that_gives_the_options_back(options):
    """flags_of (the add-on's executable engine's command line) parses back exactly, and
    says only the options off their defaults."""
    group = type(options)
    flags = flags_of(options)
    back = group(**given(option_flags(group).parse_args(flags), group))
    as_dict = getattr(options, "to_dict", lambda: dataclasses.asdict(options))
    assert repr(getattr(back, "to_dict", lambda: dataclasses.asdict(back))()) == repr(as_dict())
    assert flags_of(group()) == []
    assert "--shapes" not in flags_of(OutputOptions(shapes=True), command="arkit")
