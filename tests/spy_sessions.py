"""Host programs recorded through the serial spy, for the spy, replay and fit tests.

:func:`record_host_programs` runs the usage patterns of ``test_host_programs`` (plain
pyserial at 9600 7E2 with RTS/CTS opened twice in a row, LF-only and CR-LF lines, fixed
sleeps, DJ/DS/CR/DR, a client that ends in error mode II and then another) through a
:class:`tools.realarm.spy.Spy` in front of a virtual controller, and returns the log's path.
"""

from __future__ import annotations

import time
from pathlib import Path

from movemaster.model import RV_M2
from movemaster.serialport import open_serial
from movemaster.sessionlog import SessionLog
from test_host_programs import FIXED_SLEEP_S, ask, plain_client, status_after, wait_for
from tools.realarm.spy import Spy

import sim_twin  # noqa: F401  (registers rvm2sim://)

#: The virtual controller the recordings are made on: the RV-M2 with wire time, simulated clock.
RECORDED_ON = "rvm2sim://?wire=1"


def start_spy(far_url: str, log_path: Path, **kw) -> Spy:
    far, framing, _ = open_serial(far_url, RV_M2.serial)
    spy = Spy(far, SessionLog(log_path, source="spy"), framing=framing, name=far_url, **kw)
    spy.start()
    return spy


def closed(spy: Spy, client) -> None:
    client.close()
    assert wait_for(lambda: spy.clients_open == 0)


def record_host_programs(log_path: Path, far_url: str = RECORDED_ON) -> tuple[Path, dict[str, bytes]]:
    """Run the host programs through a spy; the log and what the hosts were answered."""
    answers: dict[str, bytes] = {}
    spy = start_spy(far_url, log_path)
    try:
        for i in range(2):  # opened twice in a row, 7E2 and RTS/CTS, no fallback
            c = plain_client(spy.path)
            answers[f"open{i}"] = ask(c, b"ER")
            if i == 0:  # a nest on its own: the power-on speed's barrier
                answers["nest"] = status_after(c, b"NT\r")
            closed(spy, c)
        for end, name in ((b"\n", "LF"), (b"\r\n", "CRLF")):  # LF-only and CR-LF lines with fixed sleeps
            c = plain_client(spy.path)
            for line in (b"NT", b"SP 5", b"MJ +10.0,+0.0,+0.0,+0.0,+0.0"):
                c.write(line + end)
                time.sleep(FIXED_SLEEP_S)
            answers[f"wh {name}"] = ask(c, b"WH", end)
            answers[f"er {name}"] = ask(c, b"ER", end)
            closed(spy, c)
        c = plain_client(spy.path)  # DJ, DS, CR and DR as third-party hosts send them
        for line in (b"NT", b"DJ 1,10.0", b"DJ 3, -5", b"DS 0.0,0.0,-20.0", b"SC 7,42"):
            c.write(line + b"\r")
            time.sleep(FIXED_SLEEP_S)
        for q in (b"ER", b"WH", b"CR 7", b"DR", b"PR 3"):
            answers[q.decode()] = ask(c, q)
        closed(spy, c)
        c = plain_client(spy.path)  # ends in error mode II ...
        answers["bad"] = status_after(c, b"NT\rXX 1\r")
        closed(spy, c)
        c = plain_client(spy.path)  # ... and the next client finds it latched (the spy sends nothing of its own)
        answers["latched"] = status_after(c, b"NT\rMJ +5.0,+0.0,+0.0,+0.0,+0.0\r")
        answers["reset"] = status_after(c, b"RS\r")
        answers["after"] = status_after(c, b"NT\rMJ +5.0,+0.0,+0.0,+0.0,+0.0\r")
        answers["far"] = status_after(c, b"MJ +60.0,+0.0,+0.0,+0.0,+0.0\r")  # far enough to cruise at SP 5
        answers["GO"] = status_after(c, b"GO\r")
        answers["GC"] = status_after(c, b"GC\r")
        answers["last wh"] = ask(c, b"WH")
        closed(spy, c)
    finally:
        spy.close()
    return log_path, answers
