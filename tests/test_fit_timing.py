"""``rvm2 fit-timing``: a virtual controller whose timing differs from the defaults by known
amounts is recorded (through the spy, or directly), fitted, and its settings recovered."""

from __future__ import annotations

import sys

import pytest

from movemaster.driver import MovemasterArm
from movemaster.model import RV_M2, get_model, load_model
from movemaster.sessionlog import read_log
from spy_sessions import start_spy
from tools.campaign.run import CampaignConfig, run_campaign
from tools.cli import main
from tools.realarm.exchanges import Session
from tools.realarm.timing import fit_session, nest_starts, probe_plan, run_probe, samples_from

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs Linux pseudo-terminals")

#: The arm the lab has: its timing differs from the RV-M2 defaults by these known amounts.
TRUE = {
    "joint_speed_deg_s": (150.0, 70.0, 140.0, 180.0, 223.0),  # waist +7 %, shoulder -11 %, pitch +10 %
    "joint_accel_deg_s2": (500.0, 250.0, 400.0, 500.0, 600.0),  # waist +25 %, roll -14 %
    "speed_fractions": (0.1, 0.2, 0.3, 0.45, 0.5, 0.6, 0.7, 0.8, 0.85, 1.0),  # SP 3 and SP 8
    "low_accel_fraction": 0.6,
    "gripper_seconds": 0.7,
    "nest_search_fraction": 0.25,  # NT's search (the probe's NTs from known starts fit it)
    "nest_z_backoff_deg": 4.0,
}
WITHIN = 0.05


@pytest.fixture(scope="module")
def our_arm(tmp_path_factory):
    path = tmp_path_factory.mktemp("arm") / "true-arm.toml"
    lines = ['base = "RV-M2"', 'name = "the lab\'s arm"']
    for key, value in TRUE.items():
        lines.append(f"{key} = {list(value) if isinstance(value, tuple) else value}")
    path.write_text("\n".join(lines) + "\n")
    return path


def assert_recovered(model, within: float = WITHIN, wider: dict[str, float] | None = None) -> None:
    """Every TRUE figure recovered within ``within`` (relative), those in ``wider`` within theirs."""
    for key, want in TRUE.items():
        got = getattr(model, key)
        rel = (wider or {}).get(key, within)
        for g, w in zip(got if isinstance(got, tuple) else (got,), want if isinstance(want, tuple) else (want,)):
            assert g == pytest.approx(w, rel=rel), f"{key}: fitted {got}, true {want}"


def test_a_probe_recorded_through_the_spy_recovers_the_arms_timing(our_arm, tmp_path, capsys):
    log = tmp_path / "spy.jsonl"
    spy = start_spy(f"rvm2sim://?model={our_arm}&wire=1", log)
    try:  # the probe is a host program like any other: the driver on the spy's pty
        with MovemasterArm(spy.path, RV_M2, barrier_mode="er") as arm:
            run_probe(arm, probe_plan(RV_M2))
    finally:
        spy.close()
    fit = fit_session(Session.load(log), RV_M2)
    assert_recovered(fit.model)
    # NT's crawl speed is not told apart from its back-off by times alone: held at the base's
    assert fit.max_s < 1e-4 and not fit.dropped and fit.undetermined == ["nest_z_speed_deg_s"]
    assert all(fit.measured.values())
    out = tmp_path / "our-rvm2.toml"
    assert main(["fit-timing", str(log), "--model", "RV-M2", "--out", str(out)]) == 0
    fitted = load_model(out)
    assert_recovered(fitted)
    assert fitted.base_to_shoulder_mm == RV_M2.base_to_shoulder_mm  # geometry is the base's
    text = out.read_text()
    assert "# Residuals (measured - fitted): rms" in text and "SP 9 L waist" in text and "GO/GC" in text
    assert "speed_fractions SP 3" in capsys.readouterr().out


def test_fit_timing_probe_records_and_fits_in_one_command(our_arm, tmp_path):
    out = tmp_path / "fitted.toml"
    assert main(["fit-timing", "--probe", f"rvm2sim://?model={our_arm}&wire=1", "--model", "RV-M2",
                 "--out", str(out)]) == 0
    assert_recovered(get_model(out))
    probe_log = tmp_path / "fitted-probe.jsonl"
    assert sum(r.get("line", "").startswith("MJ") for r in read_log(probe_log)) == \
        sum(s.kind == "move" for s in probe_plan(RV_M2))


def test_a_real_clock_with_its_jitter_fits_too(our_arm, tmp_path):
    """Five times faster than real: each millisecond this shared machine's scheduler delays a
    reply is 5 ms of the controller's time (a real arm runs at 1), hence the wider bound;
    measured at a load average of 4 on 2 cores: within 5 % in most runs at scale 10."""
    out = tmp_path / "real.toml"
    assert main(["fit-timing", "--probe", f"rvm2sim://?model={our_arm}&wire=1&clock=real&scale=5",
                 "--model", "RV-M2", "--out", str(out)]) == 0
    # NT's back-off is a small part of an NT's 10 s (a few degrees at the crawl speed): under
    # the scheduler's jitter it came out 4.82 for 4.0 at a load average of 4
    assert_recovered(get_model(out), within=0.10, wider={"nest_z_backoff_deg": 0.30})


def test_a_campaign_runs_on_the_fitted_model_with_a_log_per_strategy(our_arm, tmp_path):
    fitted = tmp_path / "fitted.toml"
    assert main(["fit-timing", "--probe", f"rvm2sim://?model={our_arm}&wire=1", "--model", "RV-M2",
                 "--out", str(fitted)]) == 0
    cfg = CampaignConfig(trials=3, strategies=("paper", "trial-and-error"), model=str(fitted), workers=1,
                         log=str(tmp_path / "lines.jsonl"))
    res = run_campaign(cfg, show_progress=False)
    assert len(res["records"]) == 6 and sum(r.success for r in res["records"]) >= 4
    for strategy in cfg.strategies:
        recs = read_log(tmp_path / f"lines-{strategy}.jsonl")
        assert recs[0]["clock"] == "virtual controller (simulated)"
        assert sum(r.get("line") == "NT" for r in recs) >= 1


def test_what_a_session_does_not_exercise_keeps_the_bases_value(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text('base = "RV-M2"\nforearm_mm = 260.0\n[serial]\nbaudrate = 9600\n')
    log = tmp_path / "waist.jsonl"
    with MovemasterArm("rvm2sim://?wire=1", RV_M2, barrier_mode="er", log=str(log)) as arm:
        arm.home()
        arm.set_speed(9)
        for d in (10.0, 80.0, 40.0):
            arm.move_joints((d, 0, 0, 0, 0))
            arm.move_joints((-d, 0, 0, 0, 0))
    session = Session.load(log)
    two = Session([r for r in session.records if "40.0" not in r.get("line", "")])
    assert {"joint_speed_deg_s[waist]", "joint_accel_deg_s2[waist]", "c"} <= set(fit_session(two, RV_M2).undetermined)
    fit = fit_session(session, get_model(base))  # three distances fix speed, acceleration and c
    assert not fit.undetermined
    assert fit.measured["joint_speed_deg_s[waist]"] and not fit.measured["joint_speed_deg_s[roll]"]
    assert not fit.measured["gripper_seconds"] and fit.model.gripper_seconds == RV_M2.gripper_seconds
    out = tmp_path / "out.toml"
    assert main(["fit-timing", str(log), "--model", str(base), "--out", str(out)]) == 0
    fitted = load_model(out)
    assert fitted.forearm_mm == 260.0 and fitted.serial.baudrate == 9600
    assert fitted.joint_speed_deg_s[0] == pytest.approx(140.0, rel=1e-3)
    assert "Not measured by the session" in out.read_text()


def test_a_session_without_motions_is_refused_clearly(tmp_path, capsys):
    log = tmp_path / "quiet.jsonl"
    assert main(["arm", "rvm2sim://", "errors", "--log", str(log)]) == 0
    assert main(["fit-timing", str(log), "--out", str(tmp_path / "x.toml")]) == 3
    assert "no usable motion" in capsys.readouterr().err


def test_probing_a_real_port_needs_the_users_yes(tmp_path, capsys):
    assert main(["fit-timing", "--probe", "/dev/ttyUSB9", "--out", str(tmp_path / "x.toml")]) == 3
    assert "add --yes" in capsys.readouterr().err


#: NT's search on the lab's arm, against RV-M2's 0.3, 3 deg, 10 deg/s.
NEST_TRUE = {"nest_search_fraction": 0.22, "nest_z_backoff_deg": 5.0, "nest_z_speed_deg_s": 6.0}
#: NT start poses as MJ increments from the nest (the nest itself among them).
NEST_STARTS = ((0, 0, 0, 0, 0), (100, 0, 0, 0, 0), (0, -40, 30, 0, 0), (-60, -30, 40, 20, 60))


def _nest_log(tmp_path, starts, *, where: bool = True):
    true = tmp_path / "nest-arm.toml"
    true.write_text('base = "RV-M2"\n' + "".join(f"{k} = {v}\n" for k, v in NEST_TRUE.items()))
    log = tmp_path / "nest.jsonl"
    with MovemasterArm(f"rvm2sim://?model={true}&wire=1", RV_M2, barrier_mode="er", log=str(log)) as arm:
        arm.home()
        arm.set_speed(9)
        for d in (10.0, 80.0, 40.0):  # the waist's speed, acceleration and c
            arm.move_joints((d, 0, 0, 0, 0))
            arm.move_joints((-d, 0, 0, 0, 0))
        for delta in starts:
            arm.move_joints(delta)
            if where:
                arm.where()
            arm.home()
    return Session.load(log)


def test_nts_from_known_starts_fit_the_search_fraction_and_back_off(tmp_path):
    session = _nest_log(tmp_path, NEST_STARTS)
    assert len([s for s in samples_from(session, model=RV_M2) if s.start is not None]) == len(NEST_STARTS)
    fit = fit_session(session, RV_M2)
    # the crawl speed enters NT's time only with the back-off (backoff/speed plus a shorter
    # return): held at the base's value, the back-off absorbs it and the times still fit
    assert fit.undetermined == ["nest_z_speed_deg_s"] and fit.model.nest_z_speed_deg_s == RV_M2.nest_z_speed_deg_s
    assert fit.model.nest_search_fraction == pytest.approx(NEST_TRUE["nest_search_fraction"], rel=1e-3)
    assert fit.max_s < 1e-4
    base = tmp_path / "base.toml"  # with the crawl speed right, the back-off is recovered too
    base.write_text(f'base = "RV-M2"\nnest_z_speed_deg_s = {NEST_TRUE["nest_z_speed_deg_s"]}\n')
    fit = fit_session(session, get_model(base))
    for key, want in NEST_TRUE.items():
        assert getattr(fit.model, key) == pytest.approx(want, rel=1e-3), key
    out = tmp_path / "fitted.toml"
    assert main(["fit-timing", str(session.path), "--model", str(base), "--out", str(out)]) == 0
    fitted = load_model(out)
    for key, want in NEST_TRUE.items():
        assert getattr(fitted, key) == pytest.approx(want, rel=1e-3), key
    assert "nest_z_backoff_deg = 5.0" in out.read_text()


def test_nest_starts_come_from_the_joint_count_or_from_wh(tmp_path):
    counted = nest_starts(_nest_log(tmp_path, NEST_STARTS[1:2], where=False), RV_M2)
    by_wh = nest_starts(_nest_log(tmp_path, NEST_STARTS[1:2]), RV_M2)
    start = tuple(n + d for n, d in zip(RV_M2.nest_joints_deg, NEST_STARTS[1]))
    assert list(counted.values()) == [pytest.approx(start)]
    assert list(by_wh.values()) == [pytest.approx(start, abs=0.1)]


def test_nts_from_one_start_or_none_leave_nts_settings_alone(tmp_path):
    for starts in ((), NEST_STARTS[1:2]):
        fit = fit_session(_nest_log(tmp_path, starts), RV_M2)
        for key in NEST_TRUE:
            assert getattr(fit.model, key) == getattr(RV_M2, key), key
            assert (key in fit.undetermined) == bool(starts), (key, starts)
            assert fit.measured[key] == bool(starts)
        out = tmp_path / "out.toml"
        out.unlink(missing_ok=True)
        assert main(["fit-timing", str(tmp_path / "nest.jsonl"), "--model", "RV-M2", "--out", str(out)]) == 0
        assert "nest_search_fraction =" not in out.read_text()
