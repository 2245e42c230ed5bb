"""Grasp campaigns on the twin: strategies side by side on the same placements.

Strategies:

* ``paper``: the knowledge base with trial and error as the fallback (the paper).
* ``trial-and-error``: no knowledge base (the paper's baseline, Graefe 1995).
* ``oracle``: twin only; triangulates the object with the *true* camera parameters and
  moves above it with inverse kinematics in one motion: what a perfectly calibrated
  system would do (``sim_twin.twin.evaluation``, with the ground-truth evaluator).

Each strategy gets its own twin, clock and arm, the same seeded object placements and
the same scene events (placement ``i`` is drawn from a generator seeded with
``(seed, i)`` in the scene as it stands at trial ``i``, so events that move a camera
keep every placement visible). Every event names the trial it comes before
(``camera1.yaw+5@100``); the events of a trial are applied before its grasp. By default
the arm is driven through the virtual serial port (``rvm2sim://``, the real driver's
code path, 9600 baud 7E2 wire time counted on the simulated clock); ``--backend
inprocess`` uses the in-process ``TwinArm``.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kb.controller import GraspOutcome
from kb.knowledge_base import PAPER_GRID_CONSTANT_PX
from kb.records import TrialRecord, by_object, recovery, summarize
from kb.session import GraspSession
from kb.strategies import NO_MEMORY, memory_names, strategy_name
from movemaster.arm import Arm
from movemaster.clock import SimulatedClock
from movemaster.errors import (
    CommunicationTimeout,
    NotHomedError,
    ProtocolError,
    SyncError,
)
from movemaster.model import check_speed_level
from movemaster.outfiles import check_output
from movemaster.sessionlog import SessionLog
from sim_twin.line import FaultPlan
from sim_twin.twin import Event, Twin, events_through, get_scene
from sim_twin.twin.evaluation import Evaluator, OracleController
from sim_twin.twin.objects import object_for_trial, use_object
from sim_twin.twin.placement import random_object_position
from tools.arms import VIRTUAL_PORT, open_arm
from tools.campaign.journal import CampaignJournal
from tools.campaign.report import format_table, plot, write_outputs
from tools.processes import Job, JobOutcome, Post, ProcessRunner, ProgressBar
from tools.rundir import RunDir, check_writable
from vision.appearance import Hint, LearningError, parse_hint
from vision.config import VisionConfig, load_config
from vision.observation import Observer
from vision.pipeline import VisionObserver

log = logging.getLogger(__name__)

#: Every strategy ``--strategies`` knows (``all``: every one), in their report order:
#: the memories of ``kb.strategies``, trial and error alone, the calibrated oracle.
STRATEGIES = (*memory_names(), NO_MEMORY, "oracle")
#: Speed level of the campaign's motions (SP 0..9); the paper gives none.
DEFAULT_SPEED = 5
#: ``--vision``: the built-in colours (the twin's own), or learned from the ready pose
#: before the first trial of each strategy's run, or any other value: a vision
#: configuration TOML file; ``auto`` (the default): ``learn`` on the rendered cameras,
#: ``builtin`` on the geometric ones (which read no colours).
BUILTIN, LEARN, AUTO = "builtin", "learn", "auto"
#: Several ``--object-hint`` values (one per camera) in the one ``object_hint`` setting.
HINT_SEPARATOR = ";"
DEFAULT_VISION = AUTO
#: The learning placement's index in the placements' seed ``(seed, i)``: trial numbers
#: start at 1, so learning's object never stands where a trial's does by construction.
LEARNING_PLACEMENT = 0


@dataclass
class CampaignConfig:
    """Everything that defines a campaign (written into its JSON file)."""

    trials: int = 200
    strategies: tuple[str, ...] = ("paper", "trial-and-error")
    seed: int = 1
    scene: str | None = None
    model: str | None = None
    backend: str = "serial"  # "serial" (rvm2sim:// through MovemasterArm) or "inprocess" (TwinArm)
    cameras: str = "geometric"  # or "rendered" (TinyRenderer frames through the vision pipeline)
    #: Rendered mode: render only the windows the vision tracks in (issue 22; False: whole
    #: images always; recording keeps whole images).
    windows: bool = True
    events: tuple[str, ...] = ()
    speed: int = DEFAULT_SPEED
    wire: bool = True
    update_rule: str = "paper"
    grid_constant: float = PAPER_GRID_CONSTANT_PX
    kb_dir: str | None = None  # where each strategy's base is saved (and resumed from)
    workers: int = 2
    grasp: dict = field(default_factory=dict)  # GraspConfig overrides
    #: Line faults of the virtual port (:meth:`FaultPlan.parse`, the ``rvm2sim://`` option
    #: names): ``"drop=0.005,garble=0.005"`` (seeded from ``seed`` unless ``seed=`` is given).
    faults: str = ""
    #: Rendered mode: keep the frames of chosen grasps here as sessions and videos
    #: (``tools.campaign.recording``); ``keep``: ``failures``, ``all`` or ``every:N``.
    record: str | None = None
    keep: str = "failures"
    #: How a kept grasp is written: ``session`` (a replayable folder) or ``mcap`` (one file).
    record_format: str = "session"
    #: Session log of each strategy's line: ``lines.jsonl`` -> ``lines-paper.jsonl`` (serial only).
    log: str | None = None
    #: Rendered mode: the targets' colours (:data:`BUILTIN`, :data:`LEARN` or a vision
    #: configuration file) and, for ``learn``, a point on the object (``CAM:U,V``; one
    #: per camera at most, joined by :data:`HINT_SEPARATOR`).
    vision: str = DEFAULT_VISION
    object_hint: str | None = None

    def __post_init__(self) -> None:
        self.strategies = tuple(strategy_name(s) for s in self.strategies)  # a former name: the new one, noted
        if self.vision == AUTO:
            self.vision = LEARN if self.cameras == "rendered" else BUILTIN

    def validate(self) -> None:
        """:class:`ValueError` for a config that cannot run (before any grasp); a logged
        warning for each scene event that no trial of the campaign reaches (:meth:`check_events`)."""
        if not self.strategies:
            raise ValueError(f"no strategy given; choose from {', '.join(STRATEGIES)}")
        bad = [s for s in self.strategies if s not in STRATEGIES]
        if bad:
            raise ValueError(f"unknown strategies {bad}; choose from {', '.join(STRATEGIES)}")
        twice = sorted({s for s in self.strategies if self.strategies.count(s) > 1})
        if twice:
            raise ValueError(f"strategies given twice: {', '.join(twice)}")
        if isinstance(self.trials, bool) or not isinstance(self.trials, int) or self.trials < 1:
            raise ValueError(f"a campaign needs at least one trial, got {self.trials!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ValueError(f"workers must be at least 1, got {self.workers!r}")
        if self.faults and self.backend != "serial":
            raise ValueError("line faults (--faults) need the serial backend: the in-process twin has no line")
        if self.log and self.backend != "serial":
            raise ValueError("a session log (--log) needs the serial backend: the in-process twin has no line")
        self.fault_plan()  # a bad --faults is refused here
        for s in self.strategies if self.log else ():
            check_output(self.log_path(s), "--log")  # a link, a read-only file or folder: refused before any grasp
        if self.record is not None:
            if self.cameras != "rendered":
                raise ValueError("--record keeps camera frames: it needs --cameras rendered")
            from tools.campaign.recording import RECORD_FORMATS, parse_keep

            parse_keep(self.keep)
            if self.record_format not in RECORD_FORMATS:
                raise ValueError(f"--record-format must be one of {', '.join(RECORD_FORMATS)}, got {self.record_format!r}")
            if self.record_format == "mcap":
                from tools.export.mcapfile import require_mcap

                require_mcap()  # a missing extra is named before the first grasp
        if self.backend not in ("serial", "inprocess"):
            raise ValueError(f"backend {self.backend!r} is not 'serial' or 'inprocess'")
        if self.cameras not in ("geometric", "rendered"):
            raise ValueError(f"camera mode {self.cameras!r} is not 'geometric' or 'rendered'")
        self.vision_config()  # a missing or bad --vision file is refused here
        if self.vision != BUILTIN and self.cameras != "rendered":
            raise ValueError(f"--vision {self.vision} sets the colours the cameras' images are read with: "
                             "it needs --cameras rendered (the geometric cameras give points, not images)")
        if self.object_hint is not None:
            if self.vision != LEARN:
                raise ValueError("--object-hint helps learning the object: it needs --vision learn")
            self.hints()
        check_speed_level(self.speed)
        self.check_events()

    def check_events(self) -> None:
        """:class:`ValueError` for an event that names no trial; a logged warning for each
        scene event that no trial of the campaign reaches."""
        for ev in self.scene_events():
            if ev.trial is None or not 1 <= ev.trial <= self.trials:
                when = "names no trial" if ev.trial is None else f"comes before trial {ev.trial}"
                log.warning("scene event %s %s; the campaign runs trials 1..%d and will not apply it", ev, when, self.trials)

    def log_path(self, strategy: str) -> Path | None:
        """``strategy``'s session log: ``log`` with its name before the suffix
        (``lines.jsonl`` -> ``lines-paper.jsonl``); None without ``log``."""
        if not self.log:
            return None
        path = Path(self.log)
        return path.with_name(f"{path.stem}-{strategy}{path.suffix}")

    def memory_options(self, strategy: str) -> dict[str, Any]:
        """What the campaign's settings tell a strategy's memory (the grid and update rule
        are the paper's base's; other memories keep their own defaults)."""
        if strategy in ("paper", "paper-jacobian"):
            return {"grid_constant": self.grid_constant, "update_rule": self.update_rule}
        return {}

    def hints(self) -> list[Hint]:
        """The object hints of ``object_hint`` (:class:`ValueError` for a bad one)."""
        return [parse_hint(h) for h in self.object_hint.split(HINT_SEPARATOR)] if self.object_hint else []

    def vision_config(self) -> VisionConfig:
        """The vision configuration the rendered cameras start with: the built-in colours
        (also for ``learn``, until learned) or the ``vision`` file's; a ``ValueError``
        naming ``--vision`` and the file for a missing or bad one."""
        if self.vision in (BUILTIN, LEARN):
            return VisionConfig()
        try:
            return load_config(self.vision)
        except ValueError as exc:
            raise ValueError(f"--vision {self.vision}: {exc}") from exc

    def fault_plan(self) -> FaultPlan | None:
        """The line faults as a :class:`FaultPlan`, None for none; ``ValueError`` naming
        ``--faults`` and the unknown or bad option."""
        if not self.faults.strip():
            return None
        try:
            plan = FaultPlan.parse(self.faults)
        except ValueError as exc:
            raise ValueError(f"--faults {self.faults!r}: {exc}") from exc
        return plan if plan.seed is not None else dataclasses.replace(plan, seed=self.seed)

    def scene_events(self) -> list[Event]:
        """The campaign's scene events: ``events`` (each must name its trial), then the
        scene file's; :class:`ValueError` for an event without ``@TRIAL``."""
        given = [Event.parse(e) for e in self.events]
        for text, ev in zip(self.events, given):
            if ev.trial is None:
                raise ValueError(f"event {text!r} names no trial: write {text}@TRIAL to apply it before trial TRIAL (1..{self.trials})")
        return given + list(get_scene(self.scene).events)


# -- one strategy ------------------------------------------------------------------------
#: Errors of the serial line that cost one trial and a resynchronisation, not the
#: campaign (a vanished port or error mode I end it).
TRANSIENT = (CommunicationTimeout, ProtocolError, SyncError, NotHomedError)
#: Attempts to bring the arm back to the ready pose after a transient fault.
RECOVERY_ATTEMPTS = 3


def _make_arm(cfg: CampaignConfig, twin: Twin, name: str, line_log: SessionLog | None = None) -> Arm:
    """The strategy's arm (through ``tools.arms``): the in-process twin, or the driver
    through a virtual controller on the twin (closing the arm closes it)."""
    if cfg.backend == "inprocess":
        return open_arm("inprocess", twin.model, twin=twin)
    options = {"log": line_log} if line_log is not None else {}
    return open_arm(VIRTUAL_PORT, twin.model, twin=twin, faults=cfg.fault_plan(), wire=cfg.wire, name=name, **options)


def _make_observer(cfg: CampaignConfig, twin: Twin, seed: int) -> Observer:
    if cfg.cameras == "geometric":
        from sim_twin.twin.observer import GeometricObserver

        return GeometricObserver(twin, seed=seed)
    from sim_twin.twin.observer import TwinCameraSource

    return VisionObserver.from_sources(TwinCameraSource(twin, 0), TwinCameraSource(twin, 1), cfg.vision_config(),
                                       windows=cfg.windows and cfg.record is None).start()


def _learn(cfg: CampaignConfig, twin: Twin, session: GraspSession, observer: VisionObserver, first: int) -> dict:
    """Learn the targets' appearance from the ready pose (the first trial's object below
    it, at the learning spot) and detect with it from now on; what learning cost and found."""
    from tools.vision_learning import learn_with, learning_spot

    objects = twin.scene.graspable
    if len(objects) > 1:
        use_object(twin, object_for_trial(objects, first))
    session.to_ready()
    twin.place_object(*learning_spot(twin, [cfg.seed, LEARNING_PLACEMENT]))
    twin.settle_object()
    hint = cfg.hints() or None
    learned, cost = learn_with(session.arm, observer, clock=session.clock, hint=hint, ready=session.ready)
    return {"before_trial": first, **cost.to_dict(), "confidence": learned.report.confidence,
            "summary": learned.report.summary()}


@dataclass
class StrategyRun:
    """One strategy's trials: the records, its memory's statistics after each trial
    (``Memory.stats()``; none without a memory), the cameras' image size (width, height)
    the base's grid spans and, with ``--vision learn``, what learning cost and found
    (:func:`_learn`)."""

    records: list[TrialRecord]
    fill: list[dict]
    image_size: tuple[int, int]
    learning: dict | None = None
    #: Rendered mode: what the renderer drew (images, pixels) and how many windowed
    #: frames the vision had completed (:func:`_rendering`).
    rendering: dict | None = None


#: Where each finished trial goes: its record, its memory's statistics and, with a learned
#: appearance, where following the light has taken it (None where not).
RecordSink = Callable[[TrialRecord, "dict | None", "dict | None"], None]
#: Where a strategy's learning goes as it ends (strategy, :func:`_learn`'s record).
LearningSink = Callable[[str, dict], None]


def _recover(arm: Arm, speed: int, exc: Exception) -> None:
    """After a transient fault: clear error mode II, re-home if the joint count is lost,
    and go on; a fault that persists through the recovery ends the strategy."""
    for attempt in range(1, RECOVERY_ATTEMPTS + 1):
        try:
            if arm.error_status() == 2:
                arm.reset()
            if not arm.homed:
                arm.home()
                arm.set_speed(speed)
            return
        except TRANSIENT as again:
            log.warning("recovery attempt %d after %s failed: %s", attempt, type(exc).__name__, again)
    raise exc


def run_strategy(cfg: CampaignConfig, strategy: str, progress: Callable[[str, int], None] | None = None, *,
                 start_after: int = 0, sink: RecordSink | None = None, kb_path: Path | None = None,
                 on_learning: LearningSink | None = None) -> StrategyRun:
    """Run one strategy's trials ``start_after + 1 .. cfg.trials``; each finished trial
    goes to ``sink`` (the journal) at once. The base learns into ``kb_path`` if given.
    With ``--vision learn`` the targets' appearance is learned before the first of these
    trials (a resumed run learns again), and goes to ``on_learning``."""
    events = cfg.scene_events()
    clock = SimulatedClock()
    twin = Twin(cfg.model, cfg.scene, clock=clock, seed=cfg.seed)
    log_file = cfg.log_path(strategy)
    line_log = SessionLog(log_file, append=start_after > 0) if log_file else None
    arm = _make_arm(cfg, twin, f"campaign-{strategy}-{cfg.seed}", line_log)
    observer = _make_observer(cfg, twin, seed=cfg.seed * 1000 + 7)
    cameras = observer
    learning = None
    recorder = None
    if cfg.record is not None and isinstance(observer, VisionObserver):
        from tools.campaign.recording import GraspRecorder, RecordingObserver, twin_truth

        recorder = GraspRecorder(cfg.record, cfg.keep, record_format=cfg.record_format, truth=twin_truth(twin), clock=clock)
        observer = RecordingObserver(observer, recorder)
    records: list[TrialRecord] = []
    fill: list[dict] = []
    try:
        session = GraspSession(arm, observer, speed=cfg.speed, strategy=strategy if strategy != "oracle" else NO_MEMORY,
                               kb_path=kb_path, memory_options=cfg.memory_options(strategy), grasp=cfg.grasp, clock=clock)
        evaluator = Evaluator(twin, session.config)
        on_phase = evaluator if recorder is None else _both(evaluator, recorder.phase)
        memory = session.memory
        session.start()
        for ev in events_through(events, start_after):
            twin.apply_event(ev)  # the scene as it stood when the campaign was interrupted
        if cfg.vision == LEARN and isinstance(cameras, VisionObserver) and start_after < cfg.trials:
            learning = _learn(cfg, twin, session, cameras, start_after + 1)
            if on_learning is not None:
                on_learning(strategy, learning)
        if strategy == "oracle":
            ctl: Any = OracleController(arm, observer, twin, session.config, new_outcome=GraspOutcome, on_phase=on_phase)
        else:
            ctl = session.controller(on_phase=on_phase)
        objects = twin.scene.graspable  # grasped in turn (trial i: object (i - 1) mod n)
        for i in range(start_after + 1, cfg.trials + 1):
            wall0 = time.perf_counter()
            due = twin.apply_events_for_trial(i, events)
            if len(objects) > 1:
                use_object(twin, object_for_trial(objects, i))
            evaluator.reset()
            if recorder is not None:
                recorder.begin(strategy, i)
            try:
                session.to_ready()
                x, y = random_object_position(twin, np.random.default_rng([cfg.seed, i]))
                twin.place_object(x, y)
                twin.settle_object()  # at rest before the grasp's first look (no gripper action may come first)
                out = ctl.grasp(check=twin.object_held)
            except TRANSIENT as exc:  # the line failed between grasps: this trial is lost, not the campaign
                log.warning("%s trial %d: %s: %s; resynchronising", strategy, i, type(exc).__name__, str(exc).splitlines()[0])
                out = GraspOutcome(reason=f"communication: {type(exc).__name__}: {str(exc).splitlines()[0]}")
                _recover(arm, cfg.speed, exc)
            if not out.success and not arm.homed:  # a grasp that lost the joint count
                _recover(arm, cfg.speed, RuntimeError(out.reason))
            if recorder is not None:
                recorder.end(out.success, out.reason, out.approach_goal_px, outcome=out)
            stats = memory.stats() if memory is not None else None
            filled = int(stats.get("filled", 0)) if stats is not None else 0  # a grid's support points
            rec = _record(strategy, i, out, evaluator, filled, due, cfg.seed, time.perf_counter() - wall0)
            rec.object = twin.scene.object.name
            records.append(rec)
            if stats is not None:
                fill.append({"index": i, **stats})
            follower = cameras.follower if isinstance(cameras, VisionObserver) else None
            if sink is not None:
                sink(rec, stats, None if follower is None else {**follower.state(), "relearn_due": follower.relearn_due})
            if cfg.vision == LEARN and isinstance(cameras, VisionObserver) and cameras.relearn_due and i < cfg.trials:
                log.warning("%s: the learned appearance lost both targets after trial %d: learning it again", strategy, i)
                try:
                    learning = _learn(cfg, twin, session, cameras, i + 1)
                except LearningError as exc:  # the old appearance stays; the next loss asks again
                    log.warning("%s: relearning before trial %d failed: %s", strategy, i + 1, exc)
                    learning = {"before_trial": i + 1, "error": f"{type(exc).__name__}: {exc}"}
                if on_learning is not None:
                    on_learning(strategy, learning)
            if not out.success:
                log.info("%s trial %d failed: %s", strategy, i, out.reason)
            if progress:
                progress(strategy, i)
        rendering = _rendering(twin, cameras, len(records))
    finally:
        arm.close()
        observer.close()
        twin.close()
        if line_log is not None:
            line_log.close()
    return StrategyRun(records, fill, tuple(observer.image_size), learning, rendering)  # type: ignore[arg-type]


def _rendering(twin: Twin, cameras: Observer, grasps: int) -> dict | None:
    """Rendered mode: images and pixels the renderer drew (learning included), per grasp
    too, and the windowed frames completed (a target lost in its window)."""
    if not isinstance(cameras, VisionObserver):
        return None
    rig = twin.rig
    sources = cameras.grabber.sources
    n = max(grasps, 1)
    return {"images": rig.images_rendered, "pixels": rig.pixels_rendered, "grasps": grasps,
            "images_per_grasp": rig.images_rendered / n, "pixels_per_grasp": rig.pixels_rendered / n,
            "windows": cameras.windows,
            "completions": sum(getattr(src, "completions", 0) for src in sources),
            "inexact_completions": sum(getattr(src, "inexact_completions", 0) for src in sources)}


def _both(first: Callable[[str, Any], None], second: Callable[[str, Any], None]) -> Callable[[str, Any], None]:
    def call(name: str, out: Any) -> None:
        first(name, out)
        second(name, out)

    return call


def _record(strategy: str, i: int, out: GraspOutcome, ev: Evaluator, filled: int, due: list,
            seed: int, wall: float) -> TrialRecord:
    return TrialRecord(
        strategy=strategy, index=i, success=out.success, approach_motions=out.approach_motions,
        test_motions=out.test_motions, used_kb=out.used_kb, first_error_px=out.first_error_px,
        approach_error_px=out.final_error_px, sim_seconds=out.sim_seconds,
        grasp_motions=out.grasp_motions, approach_seconds=out.approach_seconds, recall_close=out.recall_close,
        kb_filled=filled, approach_error_mm=ev.approach_error_mm,
        hover_lateral_mm=ev.hover_lateral_mm, grasp_error_mm=ev.grasp_error_mm,
        grasp_error_px=getattr(out, "grasp_error_px", None), approach_unreachable_px=out.unreachable_px,
        looks=out.looks, straight_descent=out.straight_descent, recall_undone=out.recall_undone,
        last_step_down=out.last_step_down, reason=out.reason, events=[str(e) for e in due],
        seed=seed, wall_seconds=wall,
    )


# -- worker processes ----------------------------------------------------------------------
def _strategy_job(post: Post, cfg: CampaignConfig, strategy: str, start_after: int, kb_path: Path | None) -> StrategyRun:
    """A worker process's job: one strategy, each finished trial posted to the parent."""

    def sink(rec: TrialRecord, stats: dict | None, appearance: dict | None) -> None:
        post((rec, stats, appearance))

    def learned(name: str, info: dict) -> None:
        post(info)  # a dict: the parent tells it from a trial's (record, stats)

    return run_strategy(cfg, strategy, start_after=start_after, sink=sink, kb_path=kb_path, on_learning=learned)


def run_campaign(cfg: CampaignConfig, *, out: str | Path | None = None, fresh: bool = False,
                 show_progress: bool = True, lock: bool = True) -> dict:
    """All strategies (in parallel processes where ``workers`` > 1); the result document.

    With ``out``, every finished trial is journaled there at once (``campaign.jsonl``)
    and the memories are kept there (unless ``kb_dir`` says elsewhere), so a re-run
    with the same ``out`` resumes where the last one stopped (``fresh``: start anew).
    The folder is this campaign's alone while it runs (:meth:`RunDir.hold`; ``lock=False``:
    the caller holds it): another campaign in it is refused before anything is touched.
    A strategy whose run fails is reported with its error; the others go on.
    """
    cfg.validate()
    if out is None or not lock:
        return _run_campaign(cfg, out, fresh, show_progress)
    check_writable(Path(out), "--out")
    held = RunDir(out).hold()
    try:
        return _run_campaign(cfg, out, fresh, show_progress)
    finally:
        held.release()


def _run_campaign(cfg: CampaignConfig, out: str | Path | None, fresh: bool, show_progress: bool) -> dict:
    t0 = time.perf_counter()
    journal = None
    memories = RunDir(cfg.kb_dir) if cfg.kb_dir else None
    if memories is not None:
        check_writable(memories.path, "--kb-dir")
    if out is not None:
        folder = RunDir(out)
        check_writable(folder.path, "--out")
        folder.check_outputs("--out")
        journal = CampaignJournal(folder.path, {k: v for k, v in dataclasses.asdict(cfg).items() if k != "log"}, fresh=fresh)
        if memories is None:  # the memories beside the journal, so that a re-run resumes them too
            memories = folder
            if fresh:
                folder.forget_memories(cfg.strategies)
    start = {s: journal.finished(s) if journal else 0 for s in cfg.strategies}
    total = sum(cfg.trials - start[s] for s in cfg.strategies)
    bar = ProgressBar(total) if show_progress and total else None
    errors: dict[str, str] = {}
    image_size: tuple[int, int] | None = None

    def sink(rec: TrialRecord, stats: dict | None, appearance: dict | None = None) -> None:
        if journal is not None:
            journal.append(rec, stats, appearance)
        if bar:
            bar.update(1, rec.strategy)

    def kb_path(strategy: str) -> Path | None:
        return memories.memory(strategy) if memories is not None and strategy in memory_names() else None

    learnings: dict[str, list[dict]] = {}

    def learned(strategy: str, info: dict) -> None:
        learnings.setdefault(strategy, []).append(info)
        if journal is not None:
            journal.note_learning(strategy, info)

    def posted(strategy: str, message: Any) -> None:
        if isinstance(message, dict):
            learned(strategy, message)
        else:
            sink(*message)

    todo = [s for s in cfg.strategies if start[s] < cfg.trials]
    runs: dict[str, StrategyRun] = {}
    try:
        workers = max(1, min(cfg.workers, len(todo)))
        if workers == 1:
            for s in todo:
                runs[s] = run_strategy(cfg, s, start_after=start[s], sink=sink, kb_path=kb_path(s), on_learning=learned)
        else:
            def ended(outcome: JobOutcome) -> None:
                if outcome.ok:
                    runs[outcome.key] = outcome.value
                else:  # one strategy's failure is its result; the others go on
                    errors[outcome.key] = outcome.error
                    log.error("strategy %s stopped: %s", outcome.key, outcome.error)

            jobs = [Job(s, _strategy_job, (cfg, s, start[s], kb_path(s))) for s in todo]
            ProcessRunner(workers, name="campaign").run(jobs, ended, on_post=posted)
    finally:
        if bar:
            bar.close()
        if journal is not None:
            journal.close()
    for s, run in runs.items():
        image_size = image_size or run.image_size
    return _result(cfg, journal, runs, errors, image_size, t0, learnings)


def _result(cfg: CampaignConfig, journal: CampaignJournal | None, runs: dict[str, StrategyRun], errors: dict[str, str],
            image_size: tuple[int, int] | None, t0: float, learnings: dict[str, list[dict]]) -> dict:
    if journal is not None:  # every trial ever finished, this run's and earlier runs'
        records = [r for s in cfg.strategies for r in journal.records(s)]
        fills = {s: journal.kb_stats(s) for s in cfg.strategies if journal.kb_stats(s)}
        learnings = {s: journal.learnings(s) for s in cfg.strategies if journal.learnings(s)}
    else:
        records = [r for s in cfg.strategies if s in runs for r in runs[s].records]
        fills = {s: runs[s].fill for s in runs if runs[s].fill}
    if image_size is None:  # nothing ran in this process run (all resumed): ask the scene
        cam = get_scene(cfg.scene).cameras[0]
        image_size = (cam.width, cam.height)
    n = cfg.trials
    early, late = (1, min(50, n)), (max(1, n - 49), n)
    recoveries: dict = {}
    for ev in cfg.events:
        trial = Event.parse(ev).trial
        for s in cfg.strategies:
            recoveries.setdefault(ev, {})[s] = recovery([r for r in records if r.strategy == s], trial)
    wall = time.perf_counter() - t0
    ran = sum(len(r.records) for r in runs.values())
    return {
        "config": dataclasses.asdict(cfg),
        # Each strategy's learning, one per process run (a resumed run learns again).
        "vision": {"mode": cfg.vision, "learning": learnings},
        "summary": summarize(records, early=early, late=late),
        "objects": by_object(records),
        "recovery": recoveries,
        "kb_fill": fills,
        "rendering": {s: run.rendering for s, run in runs.items() if run.rendering is not None},
        "image_size": list(image_size),
        "errors": errors,
        "wall_seconds": wall,
        "grasps_per_second": ran / max(wall, 1e-9),
        "records": records,
    }


__all__ = ["AUTO", "BUILTIN", "CampaignConfig", "DEFAULT_SPEED", "DEFAULT_VISION", "LEARN", "STRATEGIES", "StrategyRun", "format_table", "plot", "run_campaign",
           "run_strategy", "write_outputs"]
