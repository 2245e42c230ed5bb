"""Where OG drives to: the sources disagree, so it is a setting (``ControllerSettings.og_target``).

Sources (``shared/docs/rvm2-protocol.md`` sections 2 and 6, tagged [disputed] there):

* ``"ho"``: the reference posture set with HO. This is what the manual says, as cited
  by an RV-M1 simulator's data file; the same file is the source for SW1 and the
  direct-only commands. It is the best source, so it is the default [single]. No source
  says where OG goes before any HO: the twin takes
  ``ControllerSettings.origin_joints``, else the model's nest posture [guess].
* ``"zeros"``: all joints to 0 deg, as another source says [single]; HO is then ignored.
* ``"nest"``: always the nest posture (where NT ends), which is what the twin did before
  this setting existed [guess]; HO is ignored.
"""

from __future__ import annotations

from collections.abc import Sequence

#: The OG behaviours the sources describe, and the twin's earlier one.
OG_TARGETS = ("ho", "zeros", "nest")
#: The default: the manual as cited (the HO reference posture) [single; disputed].
OG_TARGET_DEFAULT = "ho"


def og_posture(target: str, ho_joints: Sequence[float] | None, origin_joints: Sequence[float] | None,
               nest_joints: Sequence[float]) -> tuple[float, ...]:
    """The joints (deg) OG drives to under ``target`` (one of :data:`OG_TARGETS`).

    ``ho_joints``: the posture HO stored, or None; ``origin_joints``: the setting used
    before any HO, or None; ``nest_joints``: the model's nest posture.
    """
    if target == "ho":
        return tuple(ho_joints or origin_joints or nest_joints)
    if target == "zeros":
        return (0.0,) * len(nest_joints)
    if target == "nest":
        return tuple(nest_joints)
    raise ValueError(f"og_target must be one of {'|'.join(OG_TARGETS)}, got {target!r}")


__all__ = ["OG_TARGETS", "OG_TARGET_DEFAULT", "og_posture"]
