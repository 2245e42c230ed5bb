"""``rvm2sim://``: the virtual controller behind pyserial's serial_for_url."""

from __future__ import annotations

import statistics
import time

import pytest
import serial

import sim_twin
from movemaster.clock import RealClock, SimulatedClock
from movemaster.model import RV_M1, RV_M2, nest_search_seconds
from movemaster.protocol import parse_pose
from sim_twin import sessions
from sim_twin.backend import KinematicBackend
from sim_twin.controller import ControllerSettings, FaultPlan, VirtualController
from sim_twin.urlhandler.protocol_rvm2sim import URL_OPTIONS, parse_url, port_opener

NEST_WH = b"+0.0,+320.0,+485.0,-90.0,+0.0\r\n"


class RecordingBackend(KinematicBackend):
    def __init__(self, model=RV_M2) -> None:
        super().__init__(model)
        self.moves: list[tuple] = []
        self.closed = False

    def move(self, start, target, duration):
        self.moves.append((start, target, duration))
        super().move(start, target, duration)

    def close(self):
        self.closed = True


def open_url(url: str, **kw) -> serial.SerialBase:
    kw.setdefault("timeout", 1.0)
    return serial.serial_for_url(url, **kw)


def ask(port: serial.SerialBase, line: bytes) -> bytes:
    port.write(line + b"\r")
    return port.read_until(b"\r\n")


@pytest.fixture
def port():
    p = open_url("rvm2sim://")
    yield p
    p.close()


# -- the port ------------------------------------------------------------------------------
def test_import_registers_the_scheme_once():
    assert serial.protocol_handler_packages.count(sim_twin.URL_HANDLER_PACKAGE) == 1
    import importlib

    importlib.reload(sim_twin)
    assert serial.protocol_handler_packages.count(sim_twin.URL_HANDLER_PACKAGE) == 1


def test_serial_for_url_opens_a_controller(port):
    assert port.is_open and isinstance(port.controller, VirtualController)
    assert ask(port, b"WH") == NEST_WH
    assert ask(port, b"ER") == b"0\r\n"


def test_read_honours_the_timeout_and_returns_partial_data(port):
    port.timeout = 0.05
    t0 = time.monotonic()
    assert port.read(10) == b""
    assert 0.04 <= time.monotonic() - t0 < 0.5
    port.write(b"ER\r")
    assert port.read(10) == b"0\r\n"  # what arrived within the timeout
    port.timeout = 0
    assert port.read(1) == b""


def test_in_waiting_readline_and_reset_input_buffer(port):
    port.write(b"WH\rER\r")
    assert port.in_waiting == len(NEST_WH) + 3
    assert port.readline() == NEST_WH
    port.reset_input_buffer()
    assert port.in_waiting == 0
    port.write(b"ER\r")
    assert port.read(3) == b"0\r\n"


def test_no_reply_to_a_motion(port):
    port.timeout = 0.05
    port.write(b"NT\rMJ +10.0,+0.0,+0.0,+0.0,+0.0\r")
    assert port.read(1) == b""
    assert parse_pose(ask(port, b"WH")) == pytest.approx(RV_M2.forward((10, 90, -90, -90, 0)), abs=0.05)


def test_closed_port_refuses_io():
    p = open_url("rvm2sim://")
    ctl = p.controller
    p.close()
    assert ctl.closed  # a controller the URL built goes with the port
    with pytest.raises(serial.PortNotOpenError):
        p.write(b"WH\r")
    with pytest.raises(serial.PortNotOpenError):
        p.read(1)


def test_cts_follows_the_units_readiness_on_a_real_clock():
    p = open_url("rvm2sim://?clock=real&scale=20")
    try:
        assert p.cts
        p.write(b"NT\rSP 0\rMJ +40.0,+0,+0,+0,+0\r")
        assert not p.cts
        t0 = time.monotonic()
        while not p.cts and time.monotonic() - t0 < 5:
            time.sleep(0.005)
        waited = time.monotonic() - t0
        assert p.cts
        assert waited >= 0.9 * RV_M2.move_duration((40, 0, 0, 0, 0), 0) / 20
        assert ask(p, b"ER") == b"0\r\n"
    finally:
        p.close()


def test_er_barrier_over_the_url():
    p = open_url("rvm2sim://?clock=real&scale=20", timeout=5)
    try:
        p.write(b"NT\rSP 0\r")
        t0 = time.monotonic()
        p.write(b"MJ -40.0,+0,+0,+0,+0\r")
        assert ask(p, b"ER") == b"0\r\n"
        assert time.monotonic() - t0 >= 0.95 * RV_M2.move_duration((40, 0, 0, 0, 0), 0) / 20
    finally:
        p.close()


def test_in_process_round_trip_is_fast(port):
    times = []
    for _ in range(300):
        t0 = time.perf_counter()
        port.write(b"WH\r")
        port.read_until(b"\r\n")
        times.append(time.perf_counter() - t0)
    assert statistics.median(times) < 1e-3  # the benchmark's target is 100 us; keep slack for a busy CI


def test_wire_emulation_matches_the_computed_wire_time():
    p = open_url("rvm2sim://?clock=real&wire=1")
    try:
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            reply = ask(p, b"WH")
            times.append(time.perf_counter() - t0)
        expected = RV_M2.serial.wire_seconds(3 + len(reply))
        assert reply == NEST_WH
        # never faster than the wire; the slack above is for a busy machine
        assert 0.95 * expected <= min(times) and statistics.median(times) <= expected + 0.01
    finally:
        p.close()


# -- options -------------------------------------------------------------------------------
def test_options_are_parsed():
    o = parse_url("rvm2sim://?model=RV-M1&clock=real&scale=2.5&wire=1&drop=0.1&garble=0.2&delay=0.3"
                  "&seed=4&vanish_after=5&errmode1=1&twin=0")
    assert (o.model, o.clock, o.scale, o.wire, o.twin, o.session) == ("RV-M1", "real", 2.5, True, False, None)
    assert o.faults == FaultPlan(drop=0.1, garble=0.2, delay=0.3, seed=4, vanish_after=5, errmode1=True)
    assert parse_url("rvm2sim://").clock == "sim"
    assert set(URL_OPTIONS) >= {"model", "clock", "scale", "wire", "session", "twin", "drop", "garble", "delay",
                                "seed", "vanish_after", "errmode1"}


def test_model_and_clock_options_reach_the_controller(tmp_path):
    p = open_url("rvm2sim://?model=rv-m1&clock=real&scale=5")
    try:
        assert p.controller.model.name == "RV-M1"
        assert isinstance(p.controller.clock, RealClock) and p.controller.clock.scale == 5
        assert parse_pose(ask(p, b"WH")) == pytest.approx(RV_M1.forward(RV_M1.nest_joints_deg), abs=0.05)
    finally:
        p.close()
    toml = tmp_path / "long.toml"
    toml.write_text('base = "RV-M2"\nname = "long arm"\nforearm_mm = 260.0\n')
    p = open_url(f"rvm2sim://?model={toml}")
    try:
        assert p.controller.model.name == "long arm"
        assert isinstance(p.controller.clock, SimulatedClock)
        assert parse_pose(ask(p, b"WH"))[1] == pytest.approx(380.0)
    finally:
        p.close()


@pytest.mark.parametrize(
    "url, words",
    [("rvm2sim://?bogus=1", ["bogus"]), ("rvm2sim://?speed=3&colour=red&wire=1", ["colour", "speed"])],
)
def test_unknown_options_raise_valueerror_naming_them(url, words):
    with pytest.raises(ValueError) as err:
        serial.serial_for_url(url)
    for w in words:
        assert w in str(err.value)


@pytest.mark.parametrize(
    "url",
    ["rvm2sim://?clock=fast", "rvm2sim://?drop=2", "rvm2sim://?wire=maybe", "rvm2sim://?scale=0&clock=real",
     "rvm2sim://?scale=2", "rvm2sim://?seed=x", "rvm2sim://?model=RV-M9", "rvm2sim://?wire=1&wire=0",
     "rvm2sim://somehost", "rvm2sim://?session=a&wire=1", "rvm2sim://?delay=-1"],
)
def test_bad_option_values_raise_valueerror(url):
    with pytest.raises(ValueError):
        serial.serial_for_url(url)


def test_sw1_option_gives_cr_only_replies_and_refuses_ho():
    p = open_url("rvm2sim://?sw1=1=down,4=down")
    try:
        p.write(b"ER\r")
        assert p.read_until(b"\r") == b"0\r"
        p.timeout = 0.2
        assert p.read(1) == b""  # no LF follows
        p.timeout = 1.0
        p.write(b"NT\rHO\rER\r")
        assert p.read_until(b"\r") == b"2\r" and "SW1 bit 4" in p.controller.last_error
    finally:
        p.close()
    assert parse_url("rvm2sim://?sw1=1%3Dup").settings.reply_end == "\r\n"  # percent-encoded works too
    assert parse_url("rvm2sim://").settings.reply_end == "\r\n"  # the default: bit 1 up


def test_og_option_reaches_the_controller():
    p = open_url("rvm2sim://?og=zeros")
    try:
        p.write(b"NT\rOG\r")
        assert parse_pose(ask(p, b"WH")) == pytest.approx(RV_M2.forward((0.0,) * 5), abs=0.05)
    finally:
        p.close()
    assert parse_url("rvm2sim://").settings.og_target == "ho"


@pytest.mark.parametrize("url, words", [
    ("rvm2sim://?sw1=3=up", "sw1='3=up': SW1 bit 3: no source describes it"),
    ("rvm2sim://?sw1=1=sideways", "not up or down"),
    ("rvm2sim://?sw1=1", "BIT=up|down"),
    ("rvm2sim://?og=home", "og='home': must be one of ho|zeros|nest"),
])
def test_bad_sw1_and_og_values_are_a_clear_valueerror(url, words):
    with pytest.raises(ValueError, match=words.replace("|", "\\|")):
        serial.serial_for_url(url)


# -- faults --------------------------------------------------------------------------------
def test_drop_makes_replies_time_out():
    p = open_url("rvm2sim://?drop=1", timeout=0.05)
    try:
        assert ask(p, b"WH") == b""
    finally:
        p.close()


def test_garble_is_seeded():
    replies = []
    for _ in range(2):
        p = open_url("rvm2sim://?garble=0.5&seed=11")
        p.write(b"WH\r")
        replies.append(p.read(len(NEST_WH)))
        p.close()
    assert replies[0] == replies[1] != NEST_WH
    assert len(replies[0]) == len(NEST_WH)


def test_delay_on_a_real_clock():
    p = open_url("rvm2sim://?clock=real&delay=0.1", timeout=0.05)
    try:
        assert ask(p, b"ER") == b""
        p.timeout = 1.0
        assert p.read_until(b"\r\n") == b"0\r\n"
    finally:
        p.close()


def test_errmode1_is_not_cleared_by_rs():
    p = open_url("rvm2sim://?errmode1=1")
    try:
        p.write(b"RS\r")
        assert ask(p, b"ER") == b"1\r\n"
    finally:
        p.close()


def test_the_port_vanishes_after_n_commands():
    p = open_url("rvm2sim://?vanish_after=2", timeout=0.2)
    try:
        assert ask(p, b"ER") == b"0\r\n"
        assert ask(p, b"WH") == NEST_WH
        with pytest.raises(serial.SerialException):
            p.write(b"ER\r")
        with pytest.raises(OSError):  # SerialException is an OSError
            p.read(1)
    finally:
        p.close()


def test_the_port_vanishes_on_demand():
    p = open_url("rvm2sim://", timeout=0.2)
    try:
        p.controller.vanish()
        with pytest.raises(serial.SerialException):
            p.read(1)
        with pytest.raises(serial.SerialException):
            p.write(b"WH\r")
    finally:
        p.close()


@pytest.mark.parametrize(
    "text, words",
    [("shake=0.1", ["shake", "drop"]), ("drop", ["drop", "no value"]), ("drop=x", ["drop", "number"]),
     ("drop=0.1,drop=0.2", ["drop", "twice"]), ("drop=2", ["drop"]), ("seed=1.5", ["seed", "whole"])],
)
def test_a_fault_plan_is_written_as_text_and_a_bad_one_names_the_option(text, words):
    assert FaultPlan.parse("drop=0.005, garble=0.01,seed=3,vanish_after=9") == \
        FaultPlan(drop=0.005, garble=0.01, seed=3, vanish_after=9)
    assert FaultPlan.parse("") == FaultPlan() == parse_url("rvm2sim://").faults
    with pytest.raises(ValueError) as err:
        FaultPlan.parse(text)
    assert all(w in str(err.value) for w in words), str(err.value)


def test_a_program_reaches_its_own_controller_without_a_url_and_closing_the_port_closes_it():
    be = RecordingBackend()
    ctl = VirtualController(backend=be)
    p = port_opener(ctl)("rvm2sim://#mine", timeout=1.0)
    try:
        assert p.controller is ctl and all(sessions.get(n) is not ctl for n in sessions.names())  # no registry holds it
        p.write(b"NT\rMJ +10.0,+0,+0,+0,+0\r")
        assert be.moves and be.moves[-1][1][0] == 10.0
        assert parse_pose(ask(p, b"WH"))[0] == pytest.approx(RV_M2.forward((10, 90, -90, -90, 0))[0], abs=0.05)
    finally:
        p.close()
    assert ctl.closed and not be.closed  # the port owned the controller, not the program's backend
    with pytest.raises(serial.SerialException):
        port_opener(ctl)("rvm2sim://#mine")


# -- sessions ------------------------------------------------------------------------------
@pytest.fixture
def session_name():
    name = "test-session"
    yield name
    sessions.unregister(name)


def test_a_session_shares_its_backend_and_clock(session_name):
    be, clock = RecordingBackend(), SimulatedClock(10.0)
    ctl = sessions.register(session_name, backend=be, clock=clock)
    assert sessions.get(session_name) is ctl and session_name in sessions.names()
    p = open_url(f"rvm2sim://?session={session_name}")
    assert p.controller is ctl
    p.write(b"NT\rMJ +10.0,+0,+0,+0,+0\r")
    assert be.moves and be.moves[-1][1][0] == 10.0
    nt = nest_search_seconds(RV_M2, RV_M2.nest_joints_deg)
    assert clock.now() == pytest.approx(10.0 + nt + RV_M2.move_duration((10, 0, 0, 0, 0), 4))
    p.close()
    assert not ctl.closed  # the program owns a session's controller
    p = open_url(f"rvm2sim://?session={session_name}")
    assert parse_pose(ask(p, b"WH"))[0] == pytest.approx(RV_M2.forward((10, 90, -90, -90, 0))[0], abs=0.05)
    p.close()
    sessions.unregister(session_name)
    assert ctl.closed and not be.closed  # the backend belongs to whoever passed it in
    with pytest.raises(ValueError, match=session_name):
        serial.serial_for_url(f"rvm2sim://?session={session_name}")


def test_attach_an_existing_controller_and_refuse_duplicates(session_name):
    ctl = VirtualController("RV-M1")
    assert sessions.register(session_name, controller=ctl) is ctl
    with pytest.raises(ValueError, match="already"):
        sessions.register(session_name)
    with pytest.raises(ValueError):
        sessions.register("other", controller=ctl, clock=SimulatedClock())
    new = sessions.register(session_name, replace=True)
    assert ctl.closed and sessions.get(session_name) is new


def test_unknown_session():
    with pytest.raises(ValueError, match="no virtual controller session"):
        sessions.get("no-such-session")
    assert sessions.unregister("no-such-session") is None


def test_twin_without_a_factory_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(sessions, "_factories", {})
    monkeypatch.setattr(sessions, "BACKEND_PROVIDERS", {})
    with pytest.raises(ValueError, match="register_backend_factory"):
        serial.serial_for_url("rvm2sim://?twin=1")


def test_twin_uses_the_registered_factory(monkeypatch):
    monkeypatch.setattr(sessions, "_factories", {})
    built = []

    def factory(model, clock):
        be = RecordingBackend(model)
        built.append((be, model, clock))
        return be

    sessions.register_backend_factory("twin", factory)
    p = open_url("rvm2sim://?twin=1&model=RV-M1&clock=real&scale=50")
    be, model, clock = built[0]
    assert p.controller.backend is be and model is RV_M1 and clock is p.controller.clock
    p.write(b"NT\rMJ +5.0,+0,+0,+0,+0\r")
    assert ask(p, b"ER") == b"0\r\n"
    assert be.moves[-1][1][0] == 5.0
    p.close()
    assert be.closed  # built for the URL's controller, closed with it


# -- back-pressure: RTS/CTS holds a streaming host back (issue 24) ---------------------------------
TEN_DS = b"".join(b"DS +5.0,+0,+0\r\n" if i % 2 == 0 else b"DS -5.0,+0,+0\r\n" for i in range(10))
NO_NT = ControllerSettings(motion_requires_nest=False)


def _ten_ds_seconds() -> tuple[float, float]:
    """Clock seconds of the ten DS, and of the last one alone (a simulated-clock run)."""
    c = VirtualController(settings=NO_NT)
    c.feed(TEN_DS[: len(TEN_DS) - 15])
    nine = c.clock.now()
    c.feed(TEN_DS[len(TEN_DS) - 15:])
    return c.clock.now(), c.clock.now() - nine


@pytest.mark.parametrize("rtscts", [False, True])
def test_ten_ds_back_to_back_block_the_write_only_with_rtscts(rtscts):
    total, last = _ten_ds_seconds()
    ctl = VirtualController(settings=NO_NT, clock=RealClock(1.0))
    p = port_opener(ctl)("rvm2sim://", timeout=5, rtscts=rtscts)
    try:
        t0 = time.monotonic()
        assert p.write(TEN_DS) == len(TEN_DS)
        wrote = time.monotonic() - t0
        if rtscts:  # held back until the tenth line could go: nine motions
            assert total - last - 0.05 <= wrote <= total - last + 0.3
            assert not p.cts  # the tenth runs
        else:
            assert wrote < 0.05
        assert ask(p, b"ER").strip() == b"0"
        assert time.monotonic() - t0 == pytest.approx(total, abs=0.3)
    finally:
        p.close()


def test_an_rtscts_write_times_out_while_the_unit_is_busy():
    ctl = VirtualController(settings=NO_NT, clock=RealClock(1.0))
    p = port_opener(ctl)("rvm2sim://", timeout=5, rtscts=True, write_timeout=0.05)
    try:
        with pytest.raises(serial.SerialTimeoutException, match="busy"):
            p.write(TEN_DS)
        assert ctl.wait_idle(5.0)
        assert ctl.lines_received < 10  # the rest never left the host
    finally:
        p.close()


def test_rtscts_on_a_simulated_clock_costs_no_wall_time():
    p = serial.serial_for_url("rvm2sim://", timeout=1, rtscts=True)
    try:
        p.write(b"NT\r")
        t0 = time.monotonic()
        p.write(TEN_DS * 5)
        assert time.monotonic() - t0 < 0.5
        assert p.controller.lines_received == 51
    finally:
        p.close()
