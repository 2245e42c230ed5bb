"""``rvm2 campaign``: learning grasp campaigns on the simulated twin."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path
from types import FrameType

from tools.cli import options
from tools.cli.common import EXIT_FAILURE, add_camera_option, former_names, print_json

#: The strategies a campaign runs, as ``--help`` lists them and ``all`` expands: the
#: memories of ``kb.strategies`` in their order, trial and error, the oracle. Written out
#: here so that the parser does not import the memories and the twin to list them;
#: ``tests/test_cli.py`` holds it equal to ``tools.campaign.run.STRATEGIES``.
STRATEGY_NAMES: tuple[str, ...] = ("paper", "paper-jacobian", "kalman", "adaptive", "factored", "local-linear",
                                   "broyden", "trial-and-error", "oracle")
#: ``--json`` alone: the summary goes to standard output.
_STDOUT = "-"


def parse_strategies(text: str) -> tuple[str, ...]:
    """``paper,broyden`` as a tuple; ``all`` for every strategy."""
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    return STRATEGY_NAMES if names == ("all",) else names


def add_vision_options(p: argparse.ArgumentParser, where: str = "", *, default: str = "auto") -> None:
    """``--vision builtin|learn|FILE`` and ``--object-hint CAM:U,V`` (campaign, grasp).
    ``default``: ``auto`` (a campaign: learn with rendered cameras) or ``builtin``."""
    said = ("learn (what the default, auto, does with rendered cameras: " if default == "auto" else "learn (")
    p.add_argument("--vision", default=default, metavar="builtin|learn|FILE",
                   help=where + "the colours the cameras' images are read with: " + said + "learned from a dozen small "
                        "motions at the ready pose before the first grasp, the object standing below it; a resumed "
                        "campaign learns again), builtin (the twin's own colours" + (", the default" if default == "builtin" else "")
                        + "), or a vision configuration TOML (rvm2 vision learn, rvm2 vision tune)")
    p.add_argument("--object-hint", action="append", metavar="CAM:U,V",
                   help="with --vision learn: a pixel on the object in camera 1 or 2 at the ready pose, "
                        "when several things could be it (repeatable: one per camera)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``rvm2 campaign`` and ``rvm2 grasp``."""
    _register_campaign(sub)
    register_grasp(sub)


def _register_campaign(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "campaign",
        description="Grasp objects placed at random (seeded) on the PyBullet twin with the paper's "
        "knowledge base, trial and error alone, or the calibrated oracle, on the same placements.",
    )
    p.add_argument("--trials", type=options.trials, default=200, help="grasps per strategy (default 200)")
    p.add_argument("--strategies", default="paper,trial-and-error",
                   help="comma list of strategies, or all: " + ", ".join(STRATEGY_NAMES))
    p.add_argument("--seed", type=options.seed, default=1, help="seed of the placements and image noise")
    p.add_argument("--scene", help="scene TOML file (default: the built-in scene)")
    p.add_argument("--model", help="robot model name (RV-M2, RV-M1) or TOML file")
    p.add_argument("--backend", choices=("serial", "inprocess"), default="serial", help="serial: drive the twin through rvm2sim:// (the real driver's code path; default serial); inprocess: call it in-process")
    p.add_argument("--cameras", choices=("geometric", "rendered"), default="geometric", help="camera mode (rendered: TinyRenderer frames through the vision pipeline)")
    add_vision_options(p, "rendered mode: ")
    p.add_argument("--full-frames", action="store_true",
                   help="rendered mode: render whole images always (default: only the windows the vision tracks in)")
    p.add_argument("--event", action="append", default=[], metavar="EVENT", help='scene event, e.g. "camera1.yaw+5@100" (repeatable)')
    p.add_argument("--speed", type=options.speed_level, default=None, help="SP level of the motions (default 5)")
    p.add_argument("--no-wire", action="store_true", help="do not count 9600-baud wire time")
    p.add_argument("--update-rule", choices=("paper", "always"), default="paper", help="when eq. 6 relearns")
    p.add_argument("--kb-dir", metavar="DIR", help="save each base here after every update and resume from it")
    p.add_argument("--workers", type=options.workers, default=2, help="strategies run in parallel processes (default 2)")
    p.add_argument("--faults", default="", metavar="OPTS",
                   help='line faults of the virtual port, e.g. "drop=0.005,garble=0.005" (rvm2sim:// option names)')
    p.add_argument("--out", default="results/campaign", metavar="DIR",
                   help="folder for campaign.jsonl (every trial as it ends), campaign.json, .csv and plots; "
                        "a re-run with the same folder resumes")
    p.add_argument("--fresh", action="store_true", help="start anew in --out instead of resuming what is there")
    p.add_argument("--record", metavar="DIR", help="rendered mode: keep the frames of chosen grasps in DIR as replayable "
                                                   "sessions (rvm2 vision view) and MP4 videos with the detections drawn")
    p.add_argument("--record-format", choices=("session", "mcap"), default="session",
                   help="with --record: each kept grasp as a replayable session folder (default) or one MCAP file "
                        "(Foxglove, Rerun; needs pip install -e '.[export]'); its video either way")
    p.add_argument("--keep", default="failures", metavar="WHICH",
                   help="with --record: failures (default), all, or every:N (every Nth trial and every failure)")
    p.add_argument("--log", metavar="FILE", help="a session log of each strategy's serial line: FILE with the "
                                                 "strategy's name before its suffix (lines.jsonl -> lines-paper.jsonl)")
    p.add_argument("--json", nargs="?", const=_STDOUT, default=None, metavar="FILE",
                   help="alone: print the campaign's summary (the result without its records) as JSON on standard "
                        "output, the table and file list going to standard error; with FILE: as --json-file FILE "
                        "(its former spelling)")
    p.add_argument("--json-file", dest="json_path", metavar="FILE", help="also write the whole campaign JSON to FILE")
    p.add_argument("--no-plots", action="store_true", help="write no plots (learning_curve.png, kb_fill.png)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from movemaster.outfiles import check_output
    from tools.campaign.run import DEFAULT_SPEED, HINT_SEPARATOR, CampaignConfig, format_table, run_campaign, write_outputs
    from tools.rundir import RunDir, check_writable

    cfg = CampaignConfig(
        trials=args.trials,
        strategies=parse_strategies(args.strategies),
        seed=args.seed,
        scene=args.scene,
        model=args.model,
        backend=args.backend,
        cameras=args.cameras,
        windows=not args.full_frames,
        events=tuple(args.event),
        speed=DEFAULT_SPEED if args.speed is None else args.speed,
        wire=not args.no_wire,
        update_rule=args.update_rule,
        kb_dir=args.kb_dir,
        workers=args.workers,
        faults=args.faults,
        record=args.record,
        keep=args.keep,
        record_format=args.record_format,
        log=args.log,
        vision=args.vision,
        object_hint=HINT_SEPARATOR.join(args.object_hint) if args.object_hint else None,
    )
    if cfg.cameras == "rendered":
        logging.getLogger("rvm2").warning("rendered mode renders two 512x512 images per observation: expect ~0.1 s per observation")
    if args.json not in (None, _STDOUT):  # the former --json FILE
        args.json_path, args.json = args.json_path or args.json, None
    cfg.validate()
    if args.json_path:  # every output is checked before the first grasp, not after the last
        check_output(args.json_path, "--json-file")
    check_writable(Path(args.out), "--out")
    held = RunDir(args.out).hold()  # the folder is this campaign's until its files are written
    try:
        previous = signal.signal(signal.SIGTERM, _interrupt)  # SIGTERM ends the campaign like Ctrl-C: records are kept
        try:
            result = run_campaign(cfg, out=args.out, fresh=args.fresh, lock=False)
        except KeyboardInterrupt:
            print(f"rvm2 campaign: interrupted; every finished trial is in {RunDir(args.out).journal}: "
                  "run the same command again to resume", file=sys.stderr)
            return 130
        finally:
            signal.signal(signal.SIGTERM, previous)
        paths = write_outputs(result, args.out, plots=not args.no_plots)
        if args.json_path:
            from kb.atomicfile import atomic_path
            from kb.records import write_json

            with atomic_path(args.json_path) as tmp:
                write_json(tmp, result["records"], {k: v for k, v in result.items() if k != "records"})
            paths.append(Path(args.json_path))
    finally:
        held.release()
    text = sys.stderr if args.json else sys.stdout
    if args.json:
        print_json({k: v for k, v in result.items() if k != "records"})
    print(format_table(result), file=text)
    for strategy, error in result["errors"].items():
        print(f"strategy {strategy} stopped early: {error}", file=sys.stderr)
    print("wrote " + ", ".join(str(p) for p in paths), file=text)
    return EXIT_FAILURE if result["errors"] else 0


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def register_grasp(sub: argparse._SubParsersAction) -> None:
    """Add ``rvm2 grasp`` (a real arm with two real cameras)."""
    from tools.cli.arm import add_log_option

    p = sub.add_parser(
        "grasp",
        description="Home the arm on PORT and grasp objects the user places, with the same controller as on the twin.",
    )
    p.add_argument("port", help="serial port: /dev/ttyUSB0, COM3, rvm2sim://, socket://host:port ...")
    add_camera_option(p, "camera 1 then camera 2: device index, /dev/videoN, URL, video file or image folder")
    p.add_argument("--kb", help="the memory's file (created if missing, saved after every update); without it: trial and error only")
    p.add_argument("--strategy", "--strategies", dest="strategy", default="paper", metavar="NAME",
                   help="the memory to learn with (as rvm2 campaign --strategies names them; default paper)")
    p.add_argument("--trials", type=options.trials, default=1, help="grasps to make (default 1)")
    p.add_argument("--model", help="robot model name or TOML file (default RV-M2)")
    p.add_argument("--speed", type=options.speed_level, default=None, help="SP level (default 3; a level above the model's cap is refused)")
    # A real arm's cameras: its colours come from rvm2 vision learn / tune (a file) or are
    # learned here when asked; the built-in ones stay the default of a session with them.
    add_vision_options(p, default="builtin")
    former_names(p, "--vision-config", dest="vision")  # the former spelling of --vision FILE
    p.add_argument("--yes", action="store_true", help="do not ask before homing and before each grasp")
    add_log_option(p)
    p.set_defaults(func=_run_grasp)


def _run_grasp(args: argparse.Namespace) -> int:
    from kb.session import GRASP_SPEED_LEVEL
    from tools.realarm.grasp import main_grasp

    if args.speed is None:
        args.speed = GRASP_SPEED_LEVEL
    return main_grasp(args)
