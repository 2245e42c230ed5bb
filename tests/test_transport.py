"""LineTransport against a scripted fake port, loop:// and a real pseudo-terminal."""

from __future__ import annotations

import logging
import os
import threading
import time
import tty

import pytest
import serial

from movemaster.errors import CommunicationTimeout, NotConnectedError, ProtocolError
from movemaster.model import SerialSettings
from movemaster.transport import LineTransport, is_pseudo_terminal

from fakeport import VANISH, FakePort, Later

termios = pytest.importorskip("termios")

FAST = 0.1  # reply timeout used in these tests, s


def make(fake: FakePort, port: str = "fake://", **kw) -> LineTransport:
    kw.setdefault("reply_timeout", FAST)
    return LineTransport(port, opener=fake.opener, **kw)


# -- framing and life cycle ---------------------------------------------------------------
def test_default_framing_is_the_models_and_overridable() -> None:
    fake = FakePort()
    t = make(fake)
    assert (fake.baudrate, fake.bytesize, fake.parity, fake.stopbits, fake.rtscts) == (9600, 7, "E", 2, True)
    assert fake.timeout is not None and fake.timeout > 0  # reads never block forever
    t.close()
    fake2 = FakePort()
    make(fake2, baudrate=4800, rtscts=False, settings=SerialSettings(stopbits=1))
    assert (fake2.baudrate, fake2.bytesize, fake2.stopbits, fake2.rtscts) == (4800, 7, 1, False)


def test_close_is_idempotent_and_closed_port_refuses() -> None:
    fake = FakePort()
    t = make(fake)
    t.close()
    t.close()
    assert not t.is_open and not fake.is_open
    with pytest.raises(NotConnectedError):
        t.query("WH")
    with pytest.raises(NotConnectedError):
        t.send("GO")


def test_open_failure_is_not_connected() -> None:
    def boom(url: str, do_not_open: bool = False):
        raise serial.SerialException("could not open port /dev/nothing: [Errno 2] No such file")

    with pytest.raises(NotConnectedError, match="No such file"):
        LineTransport("/dev/nothing", opener=boom)


def test_context_manager_closes() -> None:
    fake = FakePort([("ER", b"0\r\n")])
    with make(fake) as t:
        assert t.query("ER") == "0"
    assert not fake.is_open


# -- lines ---------------------------------------------------------------------------------
def test_send_writes_the_line_and_cr_only() -> None:
    fake = FakePort([("MJ +10.0,+0.0,+0.0,+0.0,+0.0", None)])
    t = make(fake)
    t.send("MJ +10.0,+0.0,+0.0,+0.0,+0.0")
    assert bytes(fake.written) == b"MJ +10.0,+0.0,+0.0,+0.0,+0.0\r"
    assert t.history[-1] == "> MJ +10.0,+0.0,+0.0,+0.0,+0.0"


def test_configurable_line_end() -> None:
    fake = FakePort([("GO", None)])
    make(fake, line_end="\r\n").send("GO")
    assert bytes(fake.written) == b"GO\r\n"


@pytest.mark.parametrize("reply", [b"+1.0,+2.0,+3.0,+4.0,+5.0\r\n", b"+1.0,+2.0,+3.0,+4.0,+5.0\n", b"+1.0,+2.0,+3.0,+4.0,+5.0\r"])
def test_query_returns_the_line_without_its_end(reply: bytes) -> None:
    fake = FakePort([("WH", reply), ("ER", b"0\r\n")])
    t = make(fake)
    assert t.query("WH") == "+1.0,+2.0,+3.0,+4.0,+5.0"
    assert t.query("ER") == "0"
    assert fake.mismatches == []
    assert t.history[-4:] == ("> WH", "< +1.0,+2.0,+3.0,+4.0,+5.0", "> ER", "< 0")


def test_reply_in_pieces_is_assembled() -> None:
    fake = FakePort([("WH", [b"+1.0,+2.0,", Later(b"+3.0,+4.0", 0.03), Later(b",+5.0\r", 0.06), Later(b"\n", 0.07)])])
    t = make(fake)
    assert t.query("WH") == "+1.0,+2.0,+3.0,+4.0,+5.0"


@pytest.mark.parametrize("bad", ["WH\r", "W\nH", "", "WÄ"])
def test_bad_lines_are_refused_before_writing(bad: str) -> None:
    fake = FakePort()
    t = make(fake)
    with pytest.raises(ProtocolError):
        t.send(bad)
    assert bytes(fake.written) == b""


# -- timeouts -------------------------------------------------------------------------------
def test_lost_reply_times_out_with_command_and_history() -> None:
    fake = FakePort([("WH", None)])
    t = make(fake)
    t0 = time.monotonic()
    with pytest.raises(CommunicationTimeout) as info:
        t.query("WH")
    elapsed = time.monotonic() - t0
    assert isinstance(info.value, TimeoutError)
    assert info.value.command == "WH" and info.value.partial == b""
    assert "> WH" in info.value.history
    assert "nothing arrived" in str(info.value) and "last exchange" in str(info.value)
    assert FAST <= elapsed < FAST + 0.5


def test_partial_reply_times_out_carrying_the_bytes() -> None:
    fake = FakePort([("WH", b"+250.0,-12")])
    t = make(fake)
    with pytest.raises(CommunicationTimeout) as info:
        t.query("WH")
    assert info.value.partial == b"+250.0,-12"
    assert "partial reply b'+250.0,-12'" in str(info.value)


def test_explicit_timeout_wins() -> None:
    fake = FakePort([("ER", Later(b"0\r\n", 0.3))])
    t = make(fake)
    assert t.query("ER", timeout=1.0) == "0"


def test_late_reply_is_discarded_not_taken_for_the_next_one() -> None:
    fake = FakePort([("WH", Later(b"+9.0,+9.0,+9.0,+9.0,+9.0\r\n", 0.2)), ("ER", Later(b"0\r\n", 0.05))])
    t = make(fake)
    with pytest.raises(CommunicationTimeout):
        t.query("WH")
    time.sleep(0.2)  # the late WH reply arrives now
    assert t.query("ER") == "0"
    assert any("stale" in h for h in t.history)


def test_garbled_reply_is_a_protocol_error_and_the_line_recovers() -> None:
    fake = FakePort([("ER", b"\xb0\xff\r\n"), ("ER", b"0\r\n")])
    t = make(fake)
    with pytest.raises(ProtocolError) as info:
        t.query("ER")
    assert info.value.line == b"\xb0\xff"
    assert t.query("ER") == "0"


def test_endless_reply_without_line_end_is_refused() -> None:
    fake = FakePort([("LR 1", b"x" * 400)])
    t = make(fake)
    with pytest.raises(ProtocolError, match="without a line end"):
        t.query("LR 1")


# -- motion time -----------------------------------------------------------------------------
def test_a_long_motion_does_not_time_out() -> None:
    """The barrier's reply comes after the motion; its deadline grows with the motion."""
    fake = FakePort([("MJ +90.0,+0.0,+0.0,+0.0,+0.0", None), ("ER", Later(b"0\r\n", 0.4))])
    t = make(fake)
    t.send("MJ +90.0,+0.0,+0.0,+0.0,+0.0", busy_seconds=0.4)
    assert t.expected_busy_seconds > 0.3
    assert t.barrier() == "0"
    assert t.expected_busy_seconds == 0.0


def test_a_silent_controller_times_out_even_after_a_motion() -> None:
    fake = FakePort([("MJ +1.0,+0.0,+0.0,+0.0,+0.0", None), ("ER", None)])
    t = make(fake)
    t.send("MJ +1.0,+0.0,+0.0,+0.0,+0.0", busy_seconds=0.1)
    t0 = time.monotonic()
    with pytest.raises(CommunicationTimeout):
        t.barrier()
    elapsed = time.monotonic() - t0
    assert 0.1 < elapsed < FAST + 2 * 0.1 + 0.5


def test_same_reply_without_announced_motion_times_out() -> None:
    fake = FakePort([("MJ +90.0,+0.0,+0.0,+0.0,+0.0", None), ("ER", Later(b"0\r\n", 0.4))])
    t = make(fake)
    t.send("MJ +90.0,+0.0,+0.0,+0.0,+0.0")
    with pytest.raises(CommunicationTimeout):
        t.barrier()


def test_cts_barrier_waits_for_cts_to_rise() -> None:
    fake = FakePort([("NT", None)], modem_lines=True, cts_sequence=[True, False, False, False, True])
    t = make(fake, port="/dev/ttyFAKE0")
    assert t.has_modem_lines
    t.send("NT", busy_seconds=1.0)
    assert t.barrier() is None
    assert fake.cts_sequence == []  # polled until it rose again
    assert fake.lines == ["NT"]  # no ER was needed


def test_cts_barrier_times_out_if_cts_stays_low() -> None:
    fake = FakePort([("NT", None)], modem_lines=True, cts_sequence=[False] * 10_000)
    t = make(fake, port="/dev/ttyFAKE0")
    t.send("NT", busy_seconds=0.05)
    with pytest.raises(CommunicationTimeout, match="CTS"):
        t.barrier()


def test_no_modem_lines_means_er_barrier() -> None:
    fake = FakePort([("GO", None), ("ER", b"0\r\n")], modem_lines=False)
    t = make(fake, port="/dev/ttyFAKE1")
    t.send("GO", busy_seconds=0.01)
    assert not t.has_modem_lines  # errno 25 guarded
    assert t.barrier() == "0"
    assert fake.lines == ["GO", "ER"]


# -- vanished port -----------------------------------------------------------------------------
def test_port_vanishing_during_a_read_is_not_connected() -> None:
    fake = FakePort([("WH", VANISH)])
    t = make(fake)
    with pytest.raises(NotConnectedError) as info:
        t.query("WH")
    assert isinstance(info.value, ConnectionError)
    assert "> WH" in info.value.history
    assert not t.is_open
    with pytest.raises(NotConnectedError):
        t.query("ER")
    t.close()  # still fine


def test_port_vanishing_before_a_write_is_not_connected() -> None:
    fake = FakePort()
    t = make(fake)
    fake.vanished = True
    with pytest.raises(NotConnectedError, match="vanished"):
        t.send("GO")


# -- history ------------------------------------------------------------------------------------
def test_history_is_bounded_and_debug_logged(caplog: pytest.LogCaptureFixture) -> None:
    fake = FakePort([("ER", b"0\r\n")] * 10)
    t = make(fake, history=4)
    with caplog.at_level(logging.DEBUG, logger="movemaster.transport"):
        for _ in range(10):
            t.query("ER")
    assert len(t.history) == 4
    assert t.history == ("> ER", "< 0", "> ER", "< 0")
    assert any("> ER" in r.getMessage() for r in caplog.records)


# -- concurrency ---------------------------------------------------------------------------------
def test_one_command_in_flight_across_threads() -> None:
    fake = FakePort(responder=lambda line: f"re:{line}\r\n".encode())
    t = make(fake)
    errors: list[str] = []

    def worker(k: int) -> None:
        for i in range(50):
            line = f"PR {k * 100 + i}"
            reply = t.query(line)
            if reply != f"re:{line}":
                errors.append(f"{line} -> {reply}")

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert errors == []
    assert len(fake.lines) == 200


# -- real pyserial ports -----------------------------------------------------------------------------
def test_loop_url_round_trip() -> None:
    t = LineTransport("loop://", reply_timeout=FAST)
    assert t.query("WH") == "WH"  # loop:// echoes
    t.close()


def test_pty_7e2_problem_falls_back_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    def refuse_7e2(port: FakePort) -> BaseException | None:
        return termios.error(22, "Invalid argument") if port.bytesize == 7 else None

    fake = FakePort([("ER", b"0\r\n")], open_error=refuse_7e2)
    with caplog.at_level(logging.WARNING, logger="movemaster.transport"):
        t = make(fake, port="/dev/pts/99")
    assert t.fell_back and t.framing.bytesize == 8 and t.framing.parity == "N"
    assert t.settings.bytesize == 7  # what was asked for is kept
    assert any("falling back" in r.getMessage() for r in caplog.records)
    assert t.query("ER") == "0"


def test_7e2_refused_on_a_real_device_is_an_error_not_a_fallback() -> None:
    fake = FakePort(open_error=lambda p: termios.error(22, "Invalid argument") if p.bytesize == 7 else None)
    with pytest.raises(NotConnectedError, match="cannot set 9600 7E2"):
        make(fake, port="/dev/ttyUSB9")


def test_real_pseudo_terminal_opens_twice() -> None:
    """The kernel refuses 7E2 on the second open of a pty: both opens must work."""
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    assert is_pseudo_terminal(name)

    def answer_wh() -> None:
        got = b""
        while not got.endswith(b"\r"):
            got += os.read(master, 100)
        if got == b"WH\r":
            os.write(master, b"+1.0,+2.0,+3.0,+4.0,+5.0\r\n")

    try:
        for _ in range(2):
            t = LineTransport(name, reply_timeout=1.0)
            assert t.is_open
            assert not t.has_modem_lines  # CTS on a pty raises errno 25, guarded
            t.send("GO")
            assert os.read(master, 100) == b"GO\r"
            responder = threading.Thread(target=answer_wh)
            responder.start()
            assert t.query("WH") == "+1.0,+2.0,+3.0,+4.0,+5.0"
            responder.join()
            t.close()
    finally:
        os.close(master)
        os.close(slave)


def test_spy_url_wraps_a_device(tmp_path) -> None:
    """spy:// wraps device paths only (not other URLs); it logs the traffic to a file."""
    master, slave = os.openpty()
    tty.setraw(slave)
    log_file = tmp_path / "spy.txt"

    def answer() -> None:
        got = b""
        while not got.endswith(b"\r"):
            got += os.read(master, 100)
        os.write(master, b"0\r\n")

    try:
        th = threading.Thread(target=answer)
        th.start()
        t = LineTransport(f"spy://{os.ttyname(slave)}?file={log_file}", reply_timeout=1.0)
        assert t.query("ER") == "0"
        th.join()
        t.close()
        assert "ER" in log_file.read_text()
    finally:
        os.close(master)
        os.close(slave)


def test_socket_url_round_trip() -> None:
    import socket

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]

    def serve() -> None:
        conn, _ = server.accept()
        with conn:
            data = b""
            while not data.endswith(b"\r"):
                data += conn.recv(100)
            if data == b"ER\r":
                conn.sendall(b"0\r\n")
            time.sleep(0.1)

    th = threading.Thread(target=serve)
    th.start()
    try:
        t = LineTransport(f"socket://127.0.0.1:{port}", reply_timeout=1.0)
        assert t.query("ER") == "0"
        t.close()
    finally:
        th.join()
        server.close()
