"""What differs between a recorded session and its replay: replies, error latches, barrier times.

:func:`compare` pairs the two sessions' exchanges by position (the replay sent the same
host lines in the same order) and finds:

* replies that differ in **format** (the shape of the text: signs, digits, decimals,
  spaces, field count) or in **value** beyond a tolerance (pose numbers within
  ``tolerance`` mm/deg; status, counters and text exactly), and replies one side lacks;
* **error latches**: an ``ER`` that says 2 (or 1) on one side and 0 on the other; the
  commands sent since the previous ``ER`` are named, since one of them latched it;
* **barrier times**: for every motion, the time until its ``ER`` barrier answered on each
  side; a motion differs when the times differ by more than ``time_rel`` of the recorded
  time and more than ``time_abs`` seconds. Differences are summed up by what the time
  depends on (the SP level and acceleration in force, or the gripper; where several
  motions share one barrier, what a barrier of one such group proves), which points at
  the timing setting that differs.

:func:`format_comparison` prints it; a comparison with no finding prints ``no difference``.
"""

from __future__ import annotations

import re
import statistics
from collections import Counter, defaultdict
from dataclasses import dataclass, field

from movemaster.errors import ProtocolError
from movemaster.protocol import COMMANDS, parse_error_status, parse_reply

from movemaster.transport import BARRIER_COMMAND

from .exchanges import Barrier, Exchange, Session

#: Pose numbers within this of each other (mm or degrees) count as equal: WH's 0.1 resolution [multi].
POSE_TOLERANCE = 0.15
#: Barrier times differ when they differ by more than this fraction of the recorded time ...
TIME_REL = 0.05
#: ... and by more than this many seconds.
TIME_ABS = 0.02

_DIGITS = re.compile(r"\d+")
_DECIMALS = re.compile(r"\.(\d+)")


@dataclass
class Finding:
    """One difference: ``kind`` is format, value, missing, extra, latch or timing; ``what``
    names what differs (a read-out's mnemonic, or a timing group such as ``SP 5 H``)."""

    kind: str
    what: str
    index: int
    command: str
    recorded: str
    replayed: str
    note: str = ""


@dataclass
class BarrierRow:
    """One motion's barrier time on both sides."""

    index: int
    command: str
    group: str
    recorded: float | None
    replayed: float | None
    differs: bool


@dataclass
class Comparison:
    findings: list[Finding] = field(default_factory=list)
    barriers: list[BarrierRow] = field(default_factory=list)
    sent: int = 0
    replies: int = 0

    @property
    def same(self) -> bool:
        return not self.findings

    def named(self) -> set[tuple[str, str]]:
        """``(kind, what)`` of every finding: what the diff names."""
        return {(f.kind, f.what) for f in self.findings}


def shape(text: str) -> str:
    """The format of a reply: any sign as ``±``, the digits before a decimal point as one
    ``9`` (their count is the value's), each decimal as ``d`` (their count is the format's),
    the rest as it is: ``+320.0,-12.5`` and ``+0.0,+1.5`` have the shape ``±9.d,±9.d``."""
    text = _DECIMALS.sub(lambda m: "." + "d" * len(m.group(1)), text.replace("-", "±").replace("+", "±"))
    return _DIGITS.sub("9", text)


def _same_shape_but_sign(a: str, b: str) -> bool:
    """True if ``a`` and ``b`` differ only where one number has a sign and the other none
    (a unit that prints no ``+``: then a sign flip is a value, not a format)."""
    fa, fb = a.split(","), b.split(",")
    if len(fa) != len(fb):
        return False
    return all(shape(x.lstrip(" +-")) == shape(y.lstrip(" +-")) for x, y in zip(fa, fb))


def _reply_finding(ex: Exchange, rec: str, rep: str, tolerance: float) -> Finding | None:
    m = ex.mnemonic or "?"
    if shape(rec) != shape(rep) and not _same_shape_but_sign(rec, rep):
        return Finding("format", m, ex.index, ex.text, rec, rep, f"format {shape(rec)!r} against {shape(rep)!r}")
    if m not in COMMANDS or not COMMANDS[m].replies:
        return None if rec == rep else Finding("value", m, ex.index, ex.text, rec, rep)
    try:
        a, b = parse_reply(m, rec), parse_reply(m, rep)
    except ProtocolError as exc:
        return Finding("format", m, ex.index, ex.text, rec, rep, f"does not parse: {exc.args[0]}")
    if isinstance(a, tuple):
        worst = max(abs(x - y) for x, y in zip(a, b))
        if worst > tolerance:
            return Finding("value", m, ex.index, ex.text, rec, rep, f"up to {worst:.2f} apart (tolerance {tolerance:g})")
        return None
    return None if a == b else Finding("value", m, ex.index, ex.text, rec, rep)


def _status(ex: Exchange) -> int | None:
    if not ex.replies:
        return None
    try:
        return parse_error_status(ex.replies[0].text)
    except ProtocolError:
        return None


def compare(recorded: Session, replayed: Session, *, tolerance: float = POSE_TOLERANCE, time_rel: float = TIME_REL,
            time_abs: float = TIME_ABS) -> Comparison:
    """The differences between ``recorded`` and ``replayed`` (see the module docstring)."""
    out = Comparison(sent=len(replayed.exchanges), replies=sum(len(e.replies) for e in replayed.exchanges))
    since_er: list[Exchange] = []
    latched_before = False
    for rec, rep in zip(recorded.exchanges, replayed.exchanges):
        if rec.mnemonic == BARRIER_COMMAND:
            a, b = _status(rec), _status(rep)
            differs = a is not None and b is not None and a != b
            if differs and not latched_before:
                suspects = "; ".join(e.text for e in since_er if e.text.strip()) or "(nothing since the last ER)"
                side = "replayed" if (b or 0) > (a or 0) else "recorded"
                out.findings.append(Finding("latch", suspects, rec.index, rec.text, str(a), str(b),
                                            f"error mode {max(a, b)} on the {side} side only, after: {suspects}"))
            latched_before = differs
            since_er = []
        else:
            since_er.append(rec)
        for k in range(max(len(rec.replies), len(rep.replies))):
            if k >= len(rep.replies):
                out.findings.append(Finding("missing", rec.mnemonic or "?", rec.index, rec.text,
                                            rec.replies[k].text, "(no reply)"))
            elif k >= len(rec.replies):
                out.findings.append(Finding("extra", rec.mnemonic or "?", rec.index, rec.text, "(no reply)",
                                            rep.replies[k].text))
            elif rec.mnemonic == BARRIER_COMMAND and k == 0:
                ra, rb = rec.replies[0].text, rep.replies[0].text
                if shape(ra) != shape(rb) and not (_status(rec) is not None and _status(rep) is not None):
                    out.findings.append(Finding("format", BARRIER_COMMAND, rec.index, rec.text, ra, rb))
            else:
                f = _reply_finding(rec, rec.replies[k].text, rep.replies[k].text, tolerance)
                if f is not None:
                    out.findings.append(f)
    if len(recorded.exchanges) != len(replayed.exchanges):
        out.findings.append(Finding("commands", "sent", len(replayed.exchanges), "", str(len(recorded.exchanges)),
                                    str(len(replayed.exchanges)), "the replay did not send every host line"))
    _compare_barriers(out, recorded.barriers(), replayed.barriers(), time_rel, time_abs)
    return out


def _compare_barriers(out: Comparison, rec: list[Barrier], rep: list[Barrier], rel: float, abs_s: float) -> None:
    """Every motion's barrier time on both sides, and the timing findings.

    Several motions sent before one ER share its barrier, so a difference there cannot be
    pinned on one of them by itself. What the times depend on (:attr:`Barrier.group`) is
    named where it is proven: a differing barrier whose motions all belong to one group
    names that group; a differing barrier of several groups names those of them proven
    elsewhere, or, if none is, all of them joined with ``+``."""
    by_index = {b.motion.index: b for b in rep}
    rows: list[tuple[BarrierRow, int]] = []
    per_er: dict[int, dict] = {}
    for b in rec:
        r = by_index.pop(b.motion.index, None)
        replayed = r.seconds if r is not None else None
        differs = replayed is None or abs(replayed - b.seconds) > max(abs_s, rel * abs(b.seconds))
        rows.append((BarrierRow(b.motion.index, b.motion.text, b.group, b.seconds, replayed, differs), b.er.index))
        e = per_er.setdefault(b.er.index, {"groups": set(), "differs": False})
        e["groups"].add(b.group)
        e["differs"] |= differs
    proven = set().union(*(e["groups"] for e in per_er.values() if e["differs"] and len(e["groups"]) == 1))
    for row, er in rows:
        out.barriers.append(row)
        if not row.differs:
            continue
        named = per_er[er]["groups"] & proven or {"+".join(sorted(per_er[er]["groups"]))}
        what = row.group if row.group in named else "+".join(sorted(named))
        out.findings.append(Finding("timing", what, row.index, row.command, f"{row.recorded:.3f}",
                                    "(no barrier)" if row.replayed is None else f"{row.replayed:.3f}"))
    for r in by_index.values():  # barriers only the replay has
        out.barriers.append(BarrierRow(r.motion.index, r.motion.text, r.group, None, r.seconds, True))
        out.findings.append(Finding("timing", r.group, r.motion.index, r.motion.text, "(no barrier)", f"{r.seconds:.3f}"))
    out.barriers.sort(key=lambda row: row.index)


def summary(cmp: Comparison) -> list[str]:
    """One line per thing that differs, most telling first."""
    if cmp.same:
        return ["no difference"]
    lines = []
    by_kind: dict[str, Counter[str]] = defaultdict(Counter)
    for f in cmp.findings:
        by_kind[f.kind][f.what] += 1
    for kind, title in (("format", "reply format"), ("value", "reply value"), ("missing", "reply missing on the replay"),
                        ("extra", "reply only on the replay"), ("commands", "host lines")):
        for what, n in sorted(by_kind.get(kind, {}).items()):
            lines.append(f"{title}: {what} ({n} {'reply' if n == 1 else 'replies'})" if kind != "commands"
                         else f"{title}: not all sent")
    for f in (f for f in cmp.findings if f.kind == "latch"):
        lines.append(f"error latch at {f.command!r} (#{f.index + 1}): {f.note}")
    rows_of = {row.index: row for row in cmp.barriers}
    groups: dict[str, list[BarrierRow]] = defaultdict(list)
    for f in cmp.findings:
        if f.kind == "timing" and f.index in rows_of:
            groups[f.what].append(rows_of[f.index])
    for group, rows in sorted(groups.items()):
        counts = Counter(r.command.strip()[:2] for r in rows)
        ratios = [r.replayed / r.recorded for r in rows if r.recorded and r.replayed is not None]
        ratio = f"; replayed/recorded {statistics.median(ratios):.3f} (median)" if ratios else ""
        kinds = ", ".join(f"{m} x{n}" for m, n in sorted(counts.items()))
        lines.append(f"barrier time at {group}: {len(rows)} motion(s) ({kinds}){ratio}")
    return lines


def format_comparison(cmp: Comparison, *, title: str = "", all_barriers: bool = True) -> str:
    """The diff as text: what differs in each reply, every motion's barrier times, a summary."""
    out = [title] if title else []
    out.append(f"{cmp.sent} host lines sent, {cmp.replies} replies")
    reply_findings = [f for f in cmp.findings if f.kind in ("format", "value", "missing", "extra", "latch")]
    if reply_findings:
        out.append("replies:")
        for f in reply_findings:
            note = f"  ({f.note})" if f.note else ""
            out.append(f"  #{f.index + 1:<5} {f.kind:<8} {f.command!r}: recorded {f.recorded!r}, replayed {f.replayed!r}{note}")
    if cmp.barriers:
        out.append("motions, seconds until the ER barrier answered:")
        out.append(f"  {'#':<6} {'command':<34} {'speed':<8} {'recorded':>9} {'replayed':>9}")
        for row in cmp.barriers:
            if not all_barriers and not row.differs:
                continue
            rec = "-" if row.recorded is None else f"{row.recorded:.3f}"
            rep = "-" if row.replayed is None else f"{row.replayed:.3f}"
            mark = "  differs" if row.differs else ""
            out.append(f"  {row.index + 1:<6} {row.command[:34]:<34} {row.group:<8} {rec:>9} {rep:>9}{mark}")
    out.append("summary:")
    out.extend(f"  {line}" for line in summary(cmp))
    return "\n".join(out)


__all__ = ["BarrierRow", "Comparison", "Finding", "POSE_TOLERANCE", "TIME_ABS", "TIME_REL", "compare",
           "format_comparison", "shape", "summary"]
