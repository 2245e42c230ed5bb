"""Every numeric option of every ``rvm2`` command is checked finite and in range by the
one helper (``tools.cli.options.number``): nan, inf, -1, 0 and a huge value give a
usage error naming the option (exit 2) or a value in range, never a traceback; and the
cases issue 24 named, end to end."""

from __future__ import annotations

import argparse
import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from tools.cli import build_parser
from tools.cli import main as rvm2

VALUES = ("nan", "inf", "-inf", "-1", "0", "1e308", str(10**22))


def _commands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    seen: set[int] = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                if id(sub) not in seen:
                    seen.add(id(sub))
                    yield from _commands(sub, (*prefix, name))
    yield prefix, parser


def _required(parser: argparse.ArgumentParser) -> list[str]:
    """Stand-ins for a command's required arguments (parsing only: nothing runs)."""
    argv: list[str] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            continue
        if not action.option_strings and action.nargs not in ("?", "*"):
            argv.append("x")
        elif action.option_strings and action.required:
            argv += [action.option_strings[0], "x"]
    return argv


def _numeric(action: argparse.Action) -> bool:
    return action.type in (int, float) or hasattr(action.type, "bounds")


OPTIONS = [(cmd, action) for cmd, parser in _commands(build_parser()) for action in parser._actions
           if action.option_strings and _numeric(action)]


def test_the_commands_have_numeric_options_and_every_one_goes_through_the_helper() -> None:
    assert len(OPTIONS) >= 30
    unchecked = [f"rvm2 {' '.join(cmd)} {a.option_strings[0]}" for cmd, a in OPTIONS
                 if not hasattr(a.type, "bounds") and a.choices is None]
    assert not unchecked, f"numeric options without the range check: {unchecked}"


@pytest.mark.parametrize("cmd, action", OPTIONS, ids=[f"{' '.join(c)} {a.option_strings[0]}" for c, a in OPTIONS])
def test_nan_inf_negative_zero_and_huge_are_refused_or_in_range(cmd: tuple[str, ...], action: argparse.Action, capsys) -> None:
    parser = build_parser()
    sub = dict(_commands(parser))[cmd]
    option = action.option_strings[0]
    for value in VALUES:
        argv = [*cmd, f"{option}={value}", *_required(sub)]
        try:
            ns = parser.parse_args(argv)
        except SystemExit as exc:
            err = capsys.readouterr().err
            assert exc.code == 2, (argv, err)
            assert f"argument {'/'.join(action.option_strings)}" in err and "Traceback" not in err, (argv, err)
            continue
        got = getattr(ns, action.dest)
        assert isinstance(got, int | float) and math.isfinite(got), (argv, got)
        bounds = getattr(action.type, "bounds", None)
        if bounds is not None:
            assert bounds["ge"] is None or got >= bounds["ge"], (argv, got)
            assert bounds["gt"] is None or got > bounds["gt"], (argv, got)
            assert bounds["le"] is None or got <= bounds["le"], (argv, got)
            assert bounds["lt"] is None or got < bounds["lt"], (argv, got)
        else:
            assert got in action.choices, (argv, got)


# -- the cases issue 24 named, end to end ---------------------------------------------------
@pytest.mark.parametrize("argv, option", [
    (["replay", "arm.jsonl", "--against", "rvm2sim://", "--tolerance", "nan"], "--tolerance"),
    (["fit-timing", "--out", "t.toml", "--max-deg", "nan"], "--max-deg"),
    (["fit-timing", "--out", "t.toml", "--max-deg", "-5"], "--max-deg"),
    (["fit-timing", "--out", "t.toml", "--repeat", "100000000"], "--repeat"),
    *[(["vision", verb, "--source", "a", "--source", "b", "--out", "o", "--timeout", v], "--timeout")
      for verb in ("view", "record") for v in ("nan", "inf", "-1", "0")],
])
def test_the_named_options_are_usage_errors(argv: list[str], option: str, tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as info:
        rvm2(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2 and f"argument {option}" in err and "Traceback" not in err, err
    assert not any(tmp_path.iterdir())  # nothing written


@pytest.mark.parametrize("argv, words", [
    (["arm", "rvm2sim://?delay=inf", "home"], "delay= must be a finite number"),
    (["arm", "rvm2sim://?scale=nan", "home"], "scale= must be a finite number"),
    (["arm", "rvm2sim://", "home", "jog", "waist", "1e308"], "jog waist: '1e308' is not a finite number of degrees"),
    (["arm", "rvm2sim://", "home", "jog", "waist", "nan"], "jog waist: 'nan' is not a finite number"),
])
def test_port_options_and_jog_degrees_are_clean_errors(argv: list[str], words: str, capsys) -> None:
    assert rvm2(argv) == 3
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err, err


def test_a_model_with_a_link_of_1e300_mm_is_refused_naming_file_and_key(tmp_path: Path, capsys) -> None:
    model = tmp_path / "big.toml"
    model.write_text('base = "RV-M2"\nupper_arm_mm = 1e300\n', encoding="utf-8")
    assert rvm2(["arm", "rvm2sim://", "--model", str(model), "home", "jog", "waist", "10"]) == 3
    err = capsys.readouterr().err
    assert f"{model}: upper_arm_mm: must be <= 2000" in err and "Traceback" not in err, err


def test_the_library_refuses_a_huge_joint_increment_before_rounding_it() -> None:
    from movemaster.errors import LimitError
    from tools.arms import open_arm
    from movemaster.model import get_model

    with open_arm("rvm2sim://", get_model()) as arm:
        arm.home()
        for huge in (1e308, -1e308, 1e20):
            with pytest.raises(LimitError, match="exceeds the 120 deg cap"):
                arm.move_joints((huge, 0.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("timeout", [math.nan, math.inf, -1.0, 1e300, "2"])
def test_grab_refuses_a_timeout_that_is_not_finite_seconds(timeout: object) -> None:
    import numpy as np

    from vision.sources import SyntheticSource
    from vision.stereo import StereoGrabber

    def src(name: str) -> SyntheticSource:
        return SyntheticSource(lambda i: np.zeros((8, 8, 3), np.uint8), fps=50.0, name=name)

    with StereoGrabber(src("L"), src("R")) as g:
        with pytest.raises(ValueError, match="grab: timeout must be a finite number of seconds"):
            g.grab(timeout)  # type: ignore[arg-type]
        assert g.grab(1.0).frames[0].index == 0  # a good one still works
