"""How ``rvm2`` behaves as a command line (issue 23): a help that loads no command, no
PyBullet banner, ``--version``, ``-v``/``-q`` anywhere, one name per idea with the former
names still accepted (README's table), exit codes kept apart, a description and a help
with its default for every option, no raw reST or ``%%`` in any help, ``--json`` output."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tools.cli import COMMANDS, build_parser
from tools.cli import main as rvm2
from tools.cli.common import (EXIT_FAILURE, EXIT_NEGATIVE, EXIT_USAGE, VERBOSITY, HelpFormatter, LazyCommands,
                              shows_default)

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("pybullet", "cv2", "numpy", "matplotlib")


def _run(*code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", "\n".join(code)], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})


def _parsers(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """Every parser of the tree (each subcommand built), with its command words."""
    yield prefix, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*prefix, name))


def _subcommands(parser: argparse.ArgumentParser) -> LazyCommands:
    return next(a for a in parser._actions if isinstance(a, LazyCommands))


# -- start-up ---------------------------------------------------------------------------------
def test_building_the_parser_and_the_top_help_import_no_command_module() -> None:
    done = _run("import sys, contextlib, io",
                "import tools.cli",
                "tools.cli.build_parser()",
                "with contextlib.redirect_stdout(io.StringIO()) as out:",
                "    try:",
                "        tools.cli.main(['--help'])",
                "    except SystemExit as e:",
                "        assert e.code == 0, e.code",
                "assert 'campaign' in out.getvalue(), out.getvalue()",
                f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))",
                "print(sorted(m for m in sys.modules if m.startswith('tools.cli.') and m != 'tools.cli.common'))")
    assert done.returncode == 0, done.stderr
    heavy, modules = done.stdout.splitlines()
    assert heavy == "[]" and modules == "[]", done.stdout


def test_a_command_loads_its_own_module_only() -> None:
    parser = build_parser()
    sub = _subcommands(parser)
    parser.parse_args(["kb", "some.rvm2kb"])
    assert "kb" in sub._name_parser_map and "campaign" not in sub._name_parser_map
    assert "campaign" in sub.choices and "fly" not in sub.choices  # declared names answer `in` unbuilt


def test_every_declared_command_is_registered_by_its_module_and_listed_in_the_top_help() -> None:
    parser = build_parser()
    built = _subcommands(parser).load_all()  # a module that does not add its declared names raises
    assert list(built) == [name for name, _, _ in COMMANDS]
    top = parser.format_help()
    for name, _, text in COMMANDS:
        assert name in top and text.split()[0] in top


def test_the_pybullet_banner_reaches_neither_stdout_nor_stderr() -> None:
    done = _run("import sim_twin.twin", "from sim_twin.twin import Twin",
                "with Twin(None, None, seed=1) as twin: print('rendered', twin.render(0).shape)")
    assert done.returncode == 0, done.stderr
    assert done.stdout == "rendered (512, 512, 3)\n" and "pybullet" not in done.stderr, (done.stdout, done.stderr)


def test_no_twin_module_imports_pybullet_but_through_the_one_helper() -> None:
    for path in (ROOT / "sim_twin").rglob("*.py"):
        if path.name == "bullet.py":
            continue
        text = path.read_text(encoding="utf-8")
        assert not re.search(r"^\s*(import pybullet|from pybullet)", text, re.M), path


def test_version(capsys) -> None:
    with pytest.raises(SystemExit) as info:
        rvm2(["--version"])
    assert info.value.code == 0
    assert re.fullmatch(r"rvm2 (\d+\.\d+\.\d+.*|\(not installed: version unknown\))\n", capsys.readouterr().out)


# -- -v and -q ---------------------------------------------------------------------------------
@pytest.mark.parametrize("argv, level", [
    (["campaign", "--trials", "1"], 0),
    (["campaign", "--trials", "1", "-v"], 1),  # after the subcommand (exit 2 before issue 23)
    (["-v", "campaign", "-v", "--trials", "1"], 2),  # before and after add up
    (["campaign", "-vv"], 2),
    (["-q", "campaign"], -1),
    (["campaign", "--quiet"], -1),
    (["vision", "view", "--camera", "0", "--out", "o", "--verbose"], 1),  # a sub-subcommand too
])
def test_v_and_q_are_accepted_anywhere(argv: list[str], level: int) -> None:
    assert getattr(build_parser().parse_args(argv), VERBOSITY) == level


# -- every help -----------------------------------------------------------------------------
def _helps() -> list[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    return list(_parsers(build_parser()))


def test_every_command_has_a_description_and_every_option_a_help() -> None:
    missing = []
    for words, parser in _helps():
        if words and not parser.description:
            missing.append(f"rvm2 {' '.join(words)}: no description")
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction) or action.help == argparse.SUPPRESS:
                continue
            if not action.help:
                missing.append(f"rvm2 {' '.join(words)} {'/'.join(action.option_strings) or action.dest}: no help")
    assert not missing, missing


def test_every_option_with_a_default_names_it_in_its_help() -> None:
    unnamed = []
    for words, parser in _helps():
        formatter = parser._get_formatter()
        assert isinstance(formatter, HelpFormatter), words  # the one formatter: defaults appended, lines kept
        for action in parser._actions:
            if action.help == argparse.SUPPRESS or not shows_default(action):
                continue
            text = formatter._expand_help(action)
            d = action.default
            value = format(d, "g") if isinstance(d, float) else str(d)
            if value not in text:
                unnamed.append(f"rvm2 {' '.join(words)} {action.option_strings[0]}: default {value!r} not in {text!r}")
    assert not unnamed, unnamed


def test_no_help_shows_raw_rest_or_a_doubled_percent() -> None:
    for words, parser in _helps():
        text = parser.format_help()
        assert "``" not in text and "%%" not in text and ":class:" not in text, (words, text)


def test_every_command_help_runs_and_exits_0(capsys) -> None:
    for words, _ in _helps():
        with pytest.raises(SystemExit) as info:
            rvm2([*words, "--help"])
        assert info.value.code == 0, words
        assert capsys.readouterr().out.startswith(f"usage: rvm2 {' '.join(words)}".rstrip()), words


# -- names --------------------------------------------------------------------------------------
def _readme_renames() -> list[tuple[list[str], str, str]]:
    """The rows of README's "Renamed options" table: commands, former name, name now."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    table = text.split("| command | former name | name now |", 1)[1].split("\n\n", 1)[0]
    rows = []
    for line in table.splitlines()[2:]:
        commands, old, new = (cell.strip() for cell in line.strip("|").split("|"))
        rows.append(([c.strip("` ") for c in commands.split(",")], old.strip("`"), new.strip("`")))
    return rows


#: A command line each command parses, without the renamed option.
_BASE = {"replay": ["LOG", "--against", "rvm2sim://"], "fit-timing": ["LOG"], "grasp": ["rvm2sim://"],
         "vision view": ["--out", "o"], "vision record": ["--out", "o"], "vision config": [], "vision tune": ["i.png"],
         "vision learn": ["--twin"]}


def test_readme_lists_the_renames_and_each_former_name_still_means_the_new_one() -> None:
    rows = _readme_renames()
    assert len(rows) >= 6
    parser = build_parser()
    for commands, old, new in rows:
        for command in commands:
            sub = dict(_parsers(parser))[tuple(command.split())]
            action = next(a for a in sub._actions if new in a.option_strings)
            value = [] if action.nargs == 0 else ["x.toml"]
            with_new = parser.parse_args([*command.split(), *_BASE[command], new, *value])
            with_old = parser.parse_args([*command.split(), *_BASE[command], old, *value])
            assert vars(with_old) == vars(with_new), (command, old, new)
            assert old not in sub.format_help().replace(new, ""), (command, old)  # not listed any more


def test_the_campaign_lists_the_real_strategies() -> None:
    from tools.campaign.run import STRATEGIES
    from tools.cli.campaign import STRATEGY_NAMES

    assert STRATEGY_NAMES == STRATEGIES


# -- exit codes ------------------------------------------------------------------------------
def test_exit_codes_are_kept_apart(tmp_path: Path, capsys) -> None:
    assert (EXIT_NEGATIVE, EXIT_USAGE, EXIT_FAILURE) == (1, 2, 3)
    with pytest.raises(SystemExit) as info:
        rvm2(["campaign", "--no-such-option"])
    assert info.value.code == EXIT_USAGE  # argparse's own
    assert rvm2(["fit-timing", "--out-file", str(tmp_path / "x.toml")]) == EXIT_USAGE  # neither LOG nor --probe
    assert "give either a session LOG or --probe PORT" in capsys.readouterr().err
    bad = tmp_path / "bad.rvm2kb"
    bad.write_bytes(b"not a knowledge base")
    assert rvm2(["kb", str(bad)]) == EXIT_FAILURE
    assert "bad.rvm2kb" in capsys.readouterr().err
    help_text = build_parser().format_help()
    assert "exit status" in help_text and "3 a failure" in help_text


# -- --json ------------------------------------------------------------------------------------
def test_ports_and_cameras_print_json(capsys) -> None:
    assert rvm2(["ports", "--all", "--json"]) == 0
    ports = json.loads(capsys.readouterr().out)
    assert isinstance(ports, list) and all({"device", "usb", "description", "serial_number"} <= set(p) for p in ports)
    assert rvm2(["cameras", "--max-index", "1", "--json"]) == 0
    cameras = json.loads(capsys.readouterr().out)
    assert isinstance(cameras, list) and all({"index", "path", "resolution", "backend"} <= set(c) for c in cameras)


def test_kb_prints_its_statistics_as_json(tmp_path: Path, capsys) -> None:
    from kb.knowledge_base import KnowledgeBase

    path = tmp_path / "kb.rvm2kb"
    kb = KnowledgeBase()
    for k in range(3):
        kb.learn((100 + 40 * k, 100, 120, 100), (1.0 + k, 2.0, 3.0))
    kb.save(path)
    assert rvm2(["kb", str(path), "--json", "--top", "2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["strategy"] == "paper" and doc["support_points"] == kb.grid.size
    assert doc["stats"]["grasps_learned"] == 3 and doc["stats"]["filled"] == kb.stats()["filled"]
    assert len(doc["top"]) == 2 and all(p["updates"] >= 1 for p in doc["top"])


def test_a_campaign_prints_its_summary_as_json_and_the_table_on_stderr(tmp_path: Path, capsys) -> None:
    argv = ["campaign", "--trials", "2", "--strategies", "trial-and-error", "--backend", "inprocess", "--workers", "1",
            "--no-plots", "--out", str(tmp_path / "run")]
    assert rvm2([*argv, "--json"]) == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert "records" not in doc and doc["config"]["trials"] == 2
    assert doc["summary"]["strategies"]["trial-and-error"]["all"]["success_rate"] == 1.0
    assert "strategy" in captured.err and "wrote" in captured.err
    # The former --json FILE still writes the whole campaign JSON there.
    out = tmp_path / "c.json"
    assert rvm2([*argv, "--fresh", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert text.startswith("strategy") and "wrote" in text  # the table, not JSON, on stdout
    assert out.is_file() and len(json.loads(out.read_text())["trials"]) == 2
