"""``rvm2 ports``, ``rvm2 term PORT`` and ``rvm2 arm PORT ACTION...``: the arm at the terminal.

PORT is anything ``serial.serial_for_url`` accepts: ``/dev/ttyUSB0``, ``COM3``,
``rvm2sim://?clock=real`` (the virtual controller), ``socket://host:port``, ``loop://``.

``rvm2 arm`` runs its actions in order in one session, because the host's joint count
starts at NT: ``rvm2 arm rvm2sim:// home jog waist 10 where open close``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator, Sequence
from typing import Any

from tools.arms import enable_virtual_ports, open_arm
from tools.cli import options
from tools.cli.common import EXIT_FAILURE, add_json_option, print_json

#: Joint names and 1-based numbers accepted by ``jog``.
_JOINT_ALIASES = {"waist": 0, "shoulder": 1, "elbow": 2, "pitch": 3, "roll": 4,
                  "1": 0, "2": 1, "3": 2, "4": 3, "5": 4}
_LINE_ENDS = {"cr": "\r", "crlf": "\r\n", "lf": "\n"}
_ERROR_TEXT = {0: "ok", 1: "error mode I (hardware): power-cycle the drive unit",
               2: "error mode II (command rejected): `reset` clears it"}
#: Actions of ``rvm2 arm`` and how many arguments each takes.
ARM_ACTIONS = {"home": 0, "where": 0, "jog": 2, "open": 0, "close": 0, "speed": 1, "errors": 0, "reset": 0}


#: An argparse type: a finite number of seconds above zero (``nan``, ``inf`` refused).
positive_seconds = options.wait_seconds
#: Degrees of one ``jog``: more than a whole turn is no joint's motion (the model's
#: limits are checked when the arm moves).
MAX_JOG_DEG = 360.0


def _add_line_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("line settings (defaults: the robot model's, 9600 7E2 RTS/CTS)")
    g.add_argument("--model", default=None, help="robot model: RV-M2 (default), RV-M1 or a TOML file")
    g.add_argument("--baud", type=options.number(int, gt=0, le=options.MAX_BAUD, unit="baud"), default=None, help="baud rate")
    g.add_argument("--bytesize", type=int, choices=(7, 8), default=None, help="data bits")
    g.add_argument("--parity", choices=("N", "E", "O"), default=None, help="parity")
    g.add_argument("--stopbits", type=float, choices=(1, 1.5, 2), default=None, help="stop bits")
    g.add_argument("--no-rtscts", action="store_true", help="no RTS/CTS hardware flow control")
    g.add_argument("--timeout", type=positive_seconds, default=None, metavar="S", help="reply timeout, seconds (default 2)")
    add_log_option(g)


def add_log_option(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--log FILE``: the session log (docs/session-log.md) of every line on the port."""
    p.add_argument("--log", metavar="FILE", default=None,
                   help="write every line sent and received, with times, to FILE (JSON lines; docs/session-log.md)")


def framing_overrides(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, name in (("baudrate", "baud"), ("bytesize", "bytesize"), ("parity", "parity"), ("stopbits", "stopbits")):
        value = getattr(args, name, None)
        if value is not None:
            out[key] = int(value) if key == "stopbits" and float(value).is_integer() else value
    if getattr(args, "no_rtscts", False):
        out["rtscts"] = False
    return out


def line_settings(args: argparse.Namespace) -> Any:
    """The :class:`~movemaster.model.SerialSettings` that ``--model``, ``--baud`` ... ask for."""
    import dataclasses

    from movemaster.model import get_model

    return dataclasses.replace(get_model(args.model).serial, **framing_overrides(args))


def _transport_options(args: argparse.Namespace) -> dict[str, Any]:
    from movemaster.model import get_model

    opts: dict[str, Any] = {"settings": get_model(args.model).serial, **framing_overrides(args)}
    if getattr(args, "timeout", None) is not None:
        opts["reply_timeout"] = args.timeout
    if getattr(args, "log", None):
        opts["log"] = args.log
    return opts


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``ports``, ``term`` and ``arm`` to `rvm2`."""
    p = sub.add_parser("ports", description="List serial ports (device, USB VID:PID, description). Reads only.")
    p.add_argument("--all", action="store_true", help="also ports without USB ids")
    add_json_option(p, "the ports (device, usb, description, serial_number)")
    p.set_defaults(func=cmd_ports)

    p = sub.add_parser("term", description="Read command lines from stdin, send them, print the replies. By default "
                                   "a reply is awaited for read-outs (WH, ER, PR, LR) only.")
    p.add_argument("port", metavar="PORT", help="device path or URL (rvm2sim://, socket://...)")
    _add_line_options(p)
    p.add_argument("--no-reply-wait", action="store_true",
                   help="never wait for a reply; print whatever arrives shortly after each line")
    p.add_argument("--line-end", choices=sorted(_LINE_ENDS), default=None, help="host line end (default: cr)")
    p.add_argument("--check", action="store_true", help="after each command without reply, read ER and print it")
    p.set_defaults(func=cmd_term)

    actions = ", ".join(f"{a} {'JOINT DEG' if a == 'jog' else 'LEVEL' if a == 'speed' else ''}".strip()
                        for a in ARM_ACTIONS)
    p = sub.add_parser("arm", description="Run ACTIONs in order on one connection. Connecting never moves the arm; "
                                   "jog needs `home` earlier in the same command (the joint count starts at NT). "
                                   f"Actions: {actions}. JOINT: waist, shoulder, elbow, pitch, roll or 1-5.",
                       epilog="example: rvm2 arm rvm2sim:// home jog waist 10 jog elbow -5 where open close")
    p.add_argument("port", metavar="PORT", help="device path or URL (rvm2sim://, socket://...)")
    p.add_argument("actions", nargs="+", metavar="ACTION", help="home | where | jog JOINT DEG | open | close | "
                                                                "speed LEVEL | errors | reset")
    _add_line_options(p)
    p.add_argument("--no-verify", action="store_true", help="do not cross-check moves against WH")
    p.add_argument("--vertical", action="store_true",
                   help="jog shoulder/elbow with the wrist pitch compensating (gripper stays vertical)")
    p.set_defaults(func=cmd_arm)


# -- ports ----------------------------------------------------------------------------------
def cmd_ports(args: argparse.Namespace) -> int:
    from serial.tools import list_ports

    ports = sorted(list_ports.comports(), key=lambda p: p.device)
    rows = []
    for info in ports:
        usb = f"{info.vid:04X}:{info.pid:04X}" if info.vid is not None and info.pid is not None else ""
        if usb or args.all:
            rows.append({"device": info.device, "usb": usb or None,
                         "description": info.description if info.description != "n/a" else None,
                         "serial_number": info.serial_number or None})
    if args.json:
        print_json(rows)
        return 0
    for row in rows:
        extra = " ".join(x for x in (row["description"] or "",
                                     f"serial={row['serial_number']}" if row["serial_number"] else "") if x)
        print(f"{row['device']}\t{row['usb'] or '-'}\t{extra}".rstrip())
    if not rows:
        hint = "" if args.all else " with USB ids (try --all)"
        print(f"no serial ports found{hint}; the virtual arm is rvm2sim:// or `rvm2 virtual-port`", file=sys.stderr)
    return 0


# -- term -----------------------------------------------------------------------------------
def _stdin_lines() -> Iterator[str]:
    interactive = sys.stdin.isatty()
    while True:
        if interactive:
            print("> ", end="", flush=True)
        line = sys.stdin.readline()
        if not line:
            return
        yield line.rstrip("\r\n")


def cmd_term(args: argparse.Namespace) -> int:
    from movemaster.errors import MovemasterError, ProtocolError
    from movemaster.protocol import expects_reply
    from movemaster.transport import LineTransport

    enable_virtual_ports(args.port)
    opts = _transport_options(args)
    if args.line_end:
        opts["line_end"] = _LINE_ENDS[args.line_end]
    failures = 0
    with LineTransport(args.port, **opts) as line_port:
        if line_port.fell_back:
            print(f"note: {args.port} is a pseudo-terminal; using 8N1 framing", file=sys.stderr)
        for text in _stdin_lines():
            if not text.strip():
                continue
            try:
                if args.no_reply_wait:
                    line_port.send(text)
                    junk = line_port.drain(quiet_s=0.2)
                    if junk:
                        print(junk.decode("ascii", "replace").rstrip("\r\n"))
                elif expects_reply(text):
                    print(line_port.query(text))
                else:
                    line_port.send(text)
                    if args.check:
                        print(f"ER {line_port.barrier() or line_port.query('ER')}")
            except (MovemasterError, ProtocolError) as exc:
                failures += 1
                print(f"error: {exc.args[0]}", file=sys.stderr)
                if isinstance(exc, ConnectionError):
                    return EXIT_FAILURE
    return EXIT_FAILURE if failures else 0


# -- arm ------------------------------------------------------------------------------------
def parse_actions(tokens: Sequence[str]) -> list[tuple[str, tuple[str, ...]]]:
    """Split ``home jog waist 5 where`` into actions with their arguments; ValueError if bad."""
    out: list[tuple[str, tuple[str, ...]]] = []
    i = 0
    while i < len(tokens):
        name = tokens[i].lower()
        if name not in ARM_ACTIONS:
            raise ValueError(f"unknown action {tokens[i]!r}; actions: {', '.join(ARM_ACTIONS)}")
        n = ARM_ACTIONS[name]
        params = tuple(tokens[i + 1 : i + 1 + n])
        if len(params) != n:
            raise ValueError(f"{name} needs {n} argument(s)")
        _check_params(name, params)
        out.append((name, params))
        i += 1 + n
    return out


def _check_params(name: str, params: tuple[str, ...]) -> None:
    """Refuse bad arguments before the port is opened, so nothing moves (``jog waist inf``)."""
    if name == "jog":
        if params[0].lower() not in _JOINT_ALIASES:
            raise ValueError(f"unknown joint {params[0]!r}; use waist, shoulder, elbow, pitch, roll or 1-5")
        try:
            deg = float(params[1])
        except ValueError:
            raise ValueError(f"jog {params[0]}: {params[1]!r} is not a number of degrees") from None
        if not math.isfinite(deg) or abs(deg) > MAX_JOG_DEG:
            raise ValueError(f"jog {params[0]}: {params[1]!r} is not a finite number of degrees within "
                             f"+-{MAX_JOG_DEG:g}")
    elif name == "speed":
        if not params[0].isdigit():
            raise ValueError(f"speed: {params[0]!r} is not a speed level (a whole number)")


def _jog_delta(joint: str, degrees: float, vertical: bool) -> tuple[float, ...]:
    key = joint.lower()
    if key not in _JOINT_ALIASES:
        raise ValueError(f"unknown joint {joint!r}; use waist, shoulder, elbow, pitch, roll or 1-5")
    delta = [0.0] * 5
    delta[_JOINT_ALIASES[key]] = degrees
    if vertical and _JOINT_ALIASES[key] in (1, 2):
        delta[3] = -degrees
    return tuple(delta)


def cmd_arm(args: argparse.Namespace) -> int:
    from movemaster.model import get_model
    from movemaster.protocol import format_pose

    actions = parse_actions(args.actions)
    model = get_model(args.model)
    arm = open_arm(args.port, model, verify=not args.no_verify, **_transport_options(args))
    with arm:
        for name, params in actions:
            if name == "home":
                joints = arm.home()
                print("homed; joints " + " ".join(f"{v:+.1f}" for v in joints))
            elif name == "where":
                pose = arm.where()
                print(f"WH {format_pose(pose.as_tuple())}")
                if arm.homed:
                    print("joints " + " ".join(f"{v:+.1f}" for v in arm.joints))
            elif name == "jog":
                if not arm.homed:
                    raise ValueError("jog needs `home` first in the same command: the joint count starts at NT")
                delta = _jog_delta(params[0], float(params[1]), args.vertical)
                arm.move_joints(delta)
                print("joints " + " ".join(f"{v:+.1f}" for v in arm.joints))
            elif name == "open":
                arm.open_gripper()
                print("gripper open")
            elif name == "close":
                arm.close_gripper()
                print("gripper closed")
            elif name == "speed":
                arm.set_speed(int(params[0]))
                print(f"speed {arm.speed_level}")
            elif name == "errors":
                code = arm.error_status()
                print(f"ER {code}: {_ERROR_TEXT.get(code, '?')}")
            elif name == "reset":
                arm.reset()
                print("reset; ER 0")
    return 0
