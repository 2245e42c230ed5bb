"""``python -m tools.scene_doc``: write ``docs/scene.md``, the reference of the twin's scene file.

The page has two parts. The head, down to the marker line, is written by hand and kept
as it is. Everything after the marker is generated here from the scene dataclasses
(``sim_twin/twin/scene.py``, ``sim_twin/twin/events.py``) with
:func:`movemaster.tomlconf.describe`: one table per section with every key's type, unit,
range, default and doc line. ``--check`` writes nothing and exits 1 if the page differs
from what would be written (``tests/test_scene_doc.py`` does the same).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import typing
from collections.abc import Iterable
from pathlib import Path

from movemaster.tomlconf import describe
from sim_twin.twin.events import CAMERA_FIELDS, JOINT_FIELDS, LIGHT_FIELDS, OBJECT_FIELDS, RENDER_FIELDS, TIMING_FIELDS, Event
from sim_twin.twin.scene import SECTIONS, CameraShorthands, CameraSpec
from tools import ROOT

PAGE = ROOT / "docs" / "scene.md"
MARKER = "<!-- Generated below this line by `python -m tools.scene_doc` from sim_twin/twin/scene.py and events.py: edit those, not this. -->"
COLUMNS = ("key", "type", "unit", "range", "default", "doc")
#: Defaults that a file gets although the dataclass has none.
FILE_DEFAULTS = {("cameras", "name"): '"cameraN" (N: its place in the file)'}


def _cell(text: str) -> str:
    return text.replace("|", "\\|") if text else ""


def _table(section: str, rows: Iterable[dict[str, str]]) -> list[str]:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for row in rows:
        key = row["key"]
        cells = dict(row, key=f"`{key}`")
        if cells["default"] == "required":
            cells["default"] = FILE_DEFAULTS.get((section, key), "required")
        lines.append("| " + " | ".join(_cell(cells[c]) for c in COLUMNS) + " |")
    return lines


def _first_line(cls: type) -> str:
    return (cls.__doc__ or "").strip().splitlines()[0]


def _section(heading: str, cls: type, name: str) -> list[str]:
    """A table's keys; its sub-tables (nested dataclasses) after it under their own heading."""
    hints = typing.get_type_hints(cls)
    subs = {f.name: hints[f.name] for f in dataclasses.fields(cls) if dataclasses.is_dataclass(hints[f.name])}
    rows = [r for r in describe(cls) if r["key"].partition(".")[0] not in subs]
    out = [f"## {heading}", "", _first_line(cls), "", *_table(name, rows)]
    for sub, sub_cls in subs.items():
        out += ["", f"### [{name}.{sub}]", "", _first_line(sub_cls), "", *_table(f"{name}.{sub}", describe(sub_cls))]
    return out + [""]


def generated() -> str:
    """The generated part of the page."""
    out = [MARKER, "", "# Keys", ""]
    out += _section("[[cameras]] (exactly two)", CameraSpec, "cameras")
    out += ["### Camera shorthands", "", _first_line(CameraShorthands), "",
            *_table("cameras", describe(CameraShorthands)), ""]
    for name, cls in SECTIONS.items():
        out += _section(f"[{name}]", cls, name)
    out += ["## [[events]]", "", "The keys of an event table (or give `event = \"...\"` alone, in the grammar above).", "",
            *_table("events", describe(Event)), "",
            "Event fields by target:", "",
            f"* `cameraN` (or a camera's `name`): {', '.join(f'`{f}`' for f in CAMERA_FIELDS)}",
            f"* `joint`: {', '.join(f'`{f}`' for f in JOINT_FIELDS)}",
            f"* `object`: {', '.join(f'`{f}`' for f in OBJECT_FIELDS)} (no operator or value)",
            f"* `light`: {', '.join(f'`{f}`' for f in LIGHT_FIELDS)} ([render] light_level; light_direction as azimuth "
            "and elevation, deg; shadows: 1 on, 0 off)",
            f"* `render`: {', '.join(f'`{f}` ({k})' for f, k in RENDER_FIELDS.items())}",
            f"* `timing`: {', '.join(f'`{f}` ({k})' for f, k in TIMING_FIELDS.items())}", ""]
    return "\n".join(out)


def render(page: str) -> str:
    """``page`` with everything after its marker line generated anew."""
    head, found, _ = page.partition(MARKER)
    if not found:
        raise ValueError(f"the page has no marker line; put this line after the hand-written head:\n{MARKER}")
    return head + generated()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--page", type=Path, default=PAGE, help=f"the page (default {PAGE})")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if the page is stale")
    args = p.parse_args(argv)
    old = args.page.read_text(encoding="utf-8")
    new = render(old)
    if args.check:
        if new != old:
            print(f"{args.page} is stale: run python -m tools.scene_doc", file=sys.stderr)
            return 1
        return 0
    if new != old:
        args.page.write_text(new, encoding="utf-8")
        print(f"wrote {args.page}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
