"""The drive unit's DIP switch SW1, as far as sources describe it: text in, settings out.

Sources (``shared/docs/rvm2-protocol.md`` sections 1 and 6; ``docs/protocol.md``):

* bit 1: reply lines end with CR (down) or CR LF (up). An RV-M1 simulator's data file
  citing the manual, and one RV-M1 driver's notes [single]; CR LF is what every driver
  saw [multi], so "up" is the default.
* bit 4: HO (set the reference posture of OG) is accepted only with the bit up (the same
  simulator's data file) [single]. Which way the switch leaves the factory is unknown:
  "up" is the default [guess], so HO works as before.

Other bits are not described by any source and are refused, so a typo cannot pass as a
setting. Written as ``1=down,4=up`` (``rvm2 virtual-port --sw1``).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TypeVar

#: SW1 bit that selects the reply end (down: CR, up: CR LF) [single].
SW1_REPLY_END_BIT = 1
#: SW1 bit that allows HO (up: allowed) [single].
SW1_HO_BIT = 4
#: Reply ends by the position of :data:`SW1_REPLY_END_BIT`.
REPLY_END_BY_POSITION = {"down": "\r", "up": "\r\n"}
_POSITIONS = {"down": False, "up": True, "off": False, "on": True, "0": False, "1": True}

S = TypeVar("S")


def parse_sw1(text: str) -> dict[int, bool]:
    """``"1=down,4=up"`` -> ``{1: False, 4: True}`` (True: up); ``ValueError`` names what is wrong."""
    out: dict[int, bool] = {}
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        bit_text, sep, pos_text = item.partition("=")
        if not sep:
            raise ValueError(f"SW1 item {item!r}: write BIT=up|down, e.g. 1=down,4=up")
        try:
            bit = int(bit_text)
        except ValueError:
            raise ValueError(f"SW1 item {item!r}: the bit must be a number") from None
        if bit not in (SW1_REPLY_END_BIT, SW1_HO_BIT):
            raise ValueError(f"SW1 bit {bit}: no source describes it; known bits: "
                             f"{SW1_REPLY_END_BIT} (reply end), {SW1_HO_BIT} (HO allowed)")
        position = pos_text.strip().lower()
        if position not in _POSITIONS:
            raise ValueError(f"SW1 bit {bit}: position {pos_text!r} is not up or down")
        if bit in out:
            raise ValueError(f"SW1 bit {bit} given twice")
        out[bit] = _POSITIONS[position]
    return out


def apply_sw1(settings: S, text: str) -> S:
    """``settings`` (a :class:`~sim_twin.unit.ControllerSettings`) with the switch positions
    of ``text`` applied: ``reply_end`` and ``ho_allowed``."""
    bits = parse_sw1(text)
    changes: dict[str, object] = {}
    if SW1_REPLY_END_BIT in bits:
        changes["reply_end"] = REPLY_END_BY_POSITION["up" if bits[SW1_REPLY_END_BIT] else "down"]
    if SW1_HO_BIT in bits:
        changes["ho_allowed"] = bits[SW1_HO_BIT]
    return replace(settings, **changes)  # type: ignore[type-var]


__all__ = ["REPLY_END_BY_POSITION", "SW1_HO_BIT", "SW1_REPLY_END_BIT", "apply_sw1", "parse_sw1"]
