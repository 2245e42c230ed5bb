"""A sweep file and its cells: the matrix of strategies, scenes, events and seeds.

A sweep file (TOML, read with :mod:`movemaster.tomlconf`) names the matrix and the
settings every cell shares (see :class:`SweepSpec`; ``tools.sweep.run`` runs it). Each cell
is one campaign: the shared settings (:meth:`SweepSpec.campaign`, checked once) with the
cell's strategy, scene, events and seed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from movemaster.tomlconf import ConfigError, build, load_toml, setting
from sim_twin.twin.scene import DEFAULT_SCENE_PATH
from tools.campaign.run import DEFAULT_SPEED, CampaignConfig

#: The scenes shipped with the twin (a sweep file may name them without a path).
SCENE_DIR = DEFAULT_SCENE_PATH.parent
#: Longest cell name before it is shortened with a hash.
MAX_NAME = 80
#: The keys of a sweep file that make its matrix (each cell takes one entry of each).
MATRIX_KEYS = ("strategies", "scenes", "events", "seeds")


@dataclass(frozen=True)
class SweepSpec:
    """A sweep file's content (every key optional)."""

    strategies: tuple[str, ...] = setting(("paper", "trial-and-error"), doc="strategies (rvm2 campaign --strategies names)")
    scenes: tuple[str, ...] = setting(("default",), doc='scene files ("default": the built-in scene)')
    events: tuple[tuple[str, ...] | str, ...] = setting(((),), doc="each entry the events of one cell (a list, [] for none)")
    seeds: tuple[int, ...] = setting((1,), ge=0, doc="seeds: each gives its placements and noise")
    trials: int = setting(200, ge=1, doc="grasps per cell")
    cameras: Literal["geometric", "rendered"] = setting("geometric", doc="camera mode")
    model: str | None = setting(None, doc="robot model name or TOML file (default RV-M2)")
    speed: int = setting(DEFAULT_SPEED, ge=0, le=9, doc="SP level of the motions")
    backend: Literal["serial", "inprocess"] = setting("serial", doc="rvm2sim:// or the in-process arm")
    wire: bool = setting(True, doc="count the 9600-baud wire time")
    update_rule: Literal["paper", "always"] = setting("paper", doc="when eq. 6 relearns")
    faults: str = setting("", doc='line faults, e.g. "drop=0.005" (rvm2sim:// option names)')
    vision: str = setting("auto", doc="rendered cameras' colours: learn (what auto means with rendered cameras), builtin, "
                                      "or a vision configuration TOML")

    def campaign(self) -> CampaignConfig:
        """The campaign settings every cell shares, with all the sweep's strategies: the
        keys the sweep file shares with :class:`CampaignConfig` (but the matrix's), and
        one process per cell. A cell's configuration is this with its own strategy,
        scene, events and seed."""
        shared = {f.name for f in dataclasses.fields(CampaignConfig)} & {f.name for f in dataclasses.fields(self)}
        settings = {k: getattr(self, k) for k in shared - set(MATRIX_KEYS)}
        return CampaignConfig(**settings, strategies=self.strategies, workers=1)


@dataclass(frozen=True)
class Cell:
    """One campaign of the sweep."""

    name: str
    strategy: str
    scene: str  # its label: "default" or the file's stem
    events: tuple[str, ...]
    seed: int
    config: CampaignConfig

    @property
    def events_label(self) -> str:
        return events_label(self.events)


def events_label(events: Sequence[str]) -> str:
    return "+".join(events) if events else "none"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]+", "_", text.replace("@", "at")).strip("_") or "x"


def cell_name(strategy: str, scene: str, events: Sequence[str], seed: int) -> str:
    """A folder name for the cell: readable, unique within the sweep."""
    name = f"{_slug(strategy)}__{_slug(scene)}__{_slug(events_label(events))}__seed{seed}"
    if len(name) > MAX_NAME:
        digest = hashlib.sha1(name.encode()).hexdigest()[:10]
        name = f"{name[:MAX_NAME - 12]}_{digest}"
    return name


def load_sweep(path: str | Path) -> SweepSpec:
    """The sweep file's spec; :class:`ConfigError` naming the file and key for a bad one."""
    p = Path(path)
    return build(SweepSpec, load_toml(p), origin=str(p))


def resolve_scene(name: str, base: Path) -> tuple[str, str | None]:
    """(label, path or None for the built-in scene) of a sweep's scene entry."""
    if name in ("default", ""):
        return "default", None
    for candidate in (base / name, Path(name), SCENE_DIR / name, SCENE_DIR / f"{name}.toml"):
        if candidate.is_file():
            return candidate.stem, str(candidate.resolve())
    raise ConfigError(f"scene {name!r}: no such file beside the sweep file, here or in {SCENE_DIR}")


def cells_of(spec: SweepSpec, base: Path = Path(".")) -> list[Cell]:
    """Every cell of the matrix, each with its checked campaign configuration: the shared
    settings are checked once (:meth:`CampaignConfig.validate`), each cell's events and scene
    (:meth:`CampaignConfig.check_events`); :class:`ConfigError` saying which is wrong."""
    for key in MATRIX_KEYS:
        values = getattr(spec, key)
        if not values:
            raise ConfigError(f"{key}: give at least one")
        if len(set(values)) != len(values):
            raise ConfigError(f"{key}: an entry is given twice")
    shared = spec.campaign()
    try:
        shared.validate()
    except ValueError as exc:
        raise ConfigError(f"the sweep's campaign settings: {exc}") from exc
    scenes = [resolve_scene(s, base) for s in spec.scenes]
    cells = []
    for label, path in scenes:
        for entry in spec.events:
            events = (entry,) if isinstance(entry, str) and entry else (() if isinstance(entry, str) else tuple(entry))
            for strategy in shared.strategies:  # former names already the new ones (CampaignConfig)
                for seed in spec.seeds:
                    cfg = dataclasses.replace(shared, strategies=(strategy,), seed=seed, scene=path, events=events)
                    try:
                        cfg.check_events()
                    except ValueError as exc:
                        raise ConfigError(f"cell {strategy} / {label} / {events_label(events)} / seed {seed}: {exc}") from exc
                    cells.append(Cell(cell_name(strategy, label, events, seed), strategy, label, events, seed, cfg))
    if len({c.name for c in cells}) != len(cells):
        raise ConfigError("two cells would share a folder: give the scenes distinct file names")
    return cells


__all__ = ["Cell", "MATRIX_KEYS", "SweepSpec", "cell_name", "cells_of", "events_label", "load_sweep", "resolve_scene"]
