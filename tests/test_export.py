"""Recordings as MCAP (``rvm2 export``, ``campaign --record-format mcap``), videos that
play anywhere, and the twin's URDF: every topic read back, counts and values checked.

The rendered campaign's size is ``RVM2_EXPORT_TRIALS`` grasps (default 3; the
acceptance run used 20: docs/recordings.md)."""

from __future__ import annotations

import json
import logging
import math
import os
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

from movemaster.model import JOINT_NAMES
from movemaster.sessionlog import SessionLog, read_log
from tools.campaign.recording import index_path, load_shots
from tools.export import export
from tools.export.mcapfile import read_mcap, read_metadata
from tools.export.messages import FINGER_JOINTS, joint_state, stamp
from tools.export.sources import collect, kind_of, read_journal
from vision.record import load_session, write_video

TRIALS = int(os.environ.get("RVM2_EXPORT_TRIALS", "3"))
#: JPEG at quality 90 of the twin's 512x512 frames: mean absolute difference from the PNG (grey levels).
JPEG_MEAN_ERROR = 3.0


def _stamp_s(header) -> float:  # type: ignore[no-untyped-def]
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _by_topic(path: Path) -> dict[str, list]:
    got: dict[str, list] = {}
    for m in read_mcap(path):
        got.setdefault(m.topic, []).append(m)
    return got


# -- pure parts ------------------------------------------------------------------------------
def test_joint_states_use_the_urdf_names_and_units() -> None:
    from sim_twin.twin.urdf import ARM_JOINTS, FINGER_JOINTS as URDF_FINGERS

    assert tuple(JOINT_NAMES) == ARM_JOINTS and FINGER_JOINTS == URDF_FINGERS
    js = joint_state(1.5, [90.0, -45.0, 0.0, 10.0, 180.0], [20.0, 2.0])
    assert js["name"] == [*ARM_JOINTS, *URDF_FINGERS]
    assert js["position"] == pytest.approx([math.pi / 2, -math.pi / 4, 0.0, math.radians(10), math.pi, 0.020, 0.002])
    assert stamp(1.5) == {"sec": 1, "nanosec": 500_000_000} and stamp(-1.0) == {"sec": 0, "nanosec": 0}


def test_a_session_log_exports_every_line_and_event(tmp_path) -> None:
    path = tmp_path / "lines.jsonl"
    clock = iter(np.arange(0.0, 100.0, 0.25))
    with SessionLog(path, clock=lambda: float(next(clock)), clock_name="virtual controller (simulated)") as sl:
        sl.event("open", port="rvm2sim://", framing={"baudrate": 9600})
        for k in range(5):
            sl.line("tx", f"MJ +{k}.0,+0.0,+0.0,+0.0,+0.0\r".encode())
            sl.line("rx", b"0\r\n")
        sl.event("close", port="rvm2sim://")
    assert kind_of(path) == "session-log"
    _, stats = export(str(path), str(tmp_path / "lines.mcap"))
    records = read_log(path)
    got = _by_topic(tmp_path / "lines.mcap")
    assert set(got) == {"/serial/tx", "/serial/rx", "/serial/events"} and stats.messages == len(records) - 1
    for direction in ("tx", "rx"):
        lines = [r for r in records if r.get("dir") == direction]
        assert [m.value.data for m in got[f"/serial/{direction}"]] == [r["line"] for r in lines]
        assert [m.t for m in got[f"/serial/{direction}"]] == pytest.approx([r["t"] for r in lines])
    assert [m.value["event"] for m in got["/serial/events"]] == ["open", "close"]
    assert read_metadata(tmp_path / "lines.mcap")["rvm2"]["kind"] == "session-log"


def test_bad_input_is_named_and_an_older_file_survives(tmp_path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        kind_of(tmp_path / "nothing")
    junk = tmp_path / "junk.jsonl"
    junk.write_text('{"kind": "header", "format": "something else"}\n')
    with pytest.raises(ValueError, match="rvm2-session-log"):
        kind_of(junk)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="not a campaign folder"):
        kind_of(tmp_path / "empty")
    old = tmp_path / "old.mcap"
    old.write_bytes(b"precious")
    with pytest.raises(ValueError):
        export(str(junk), str(old))
    assert old.read_bytes() == b"precious"


def _frames(n: int = 8) -> list[np.ndarray]:
    out = []
    for k in range(n):
        img = np.zeros((101, 203, 3), np.uint8)  # odd sides: the encoder pads them
        cv2.circle(img, (20 + 20 * k, 50), 12, (0, 140, 255), -1)
        out.append(img)
    return out


def test_videos_are_h264_through_pyav_and_decode(tmp_path, caplog) -> None:
    av = pytest.importorskip("av")
    caplog.set_level(logging.INFO, logger="vision.record")
    frames = _frames()
    codec = write_video(tmp_path / "v.mp4", frames, 6.0)
    assert codec == "h264" and "(h264, 8 frames" in caplog.text  # the codec named in the log line
    with av.open(str(tmp_path / "v.mp4")) as c:
        stream = c.streams.video[0]
        assert stream.codec_context.name == "h264"
        decoded = [f.to_ndarray(format="bgr24") for f in c.decode(stream)]
    assert len(decoded) == len(frames) and decoded[0].shape == (102, 204, 3)
    assert float(np.abs(decoded[3][:101, :203].astype(int) - frames[3]).mean()) < JPEG_MEAN_ERROR


def test_without_x264_the_video_is_av1(tmp_path, monkeypatch) -> None:
    import importlib

    av = pytest.importorskip("av")
    if "libsvtav1" not in av.codecs_available:
        pytest.skip("this PyAV has no SVT-AV1 encoder")
    record = importlib.import_module("vision.record")  # the package's name `record` is the function
    monkeypatch.setattr(record, "VIDEO_ENCODERS", (("libx264-missing", "h264"), ("libsvtav1", "av1")))
    assert write_video(tmp_path / "v.mp4", _frames(), 6.0) == "av1"
    with av.open(str(tmp_path / "v.mp4")) as c:
        assert sum(1 for _ in c.decode(c.streams.video[0])) == 8


def test_without_pyav_the_video_falls_back_to_mp4v_with_a_warning(tmp_path, monkeypatch, caplog) -> None:
    monkeypatch.setitem(sys.modules, "av", None)  # import av raises ImportError
    caplog.set_level(logging.INFO, logger="vision.record")
    assert write_video(tmp_path / "v.mp4", _frames(), 6.0) == "mp4v"
    assert "PyAV is not installed" in caplog.text and "(mp4v, 8 frames" in caplog.text
    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 8


def test_twin_urdf_loads_with_the_joints_an_export_names(tmp_path) -> None:
    import pybullet as pb
    from pybullet_utils import bullet_client

    from tools.cli import main

    out = tmp_path / "urdf" / "rvm2.urdf"
    assert main(["twin", "urdf", "--out", str(out)]) == 0
    assert (out.parent / "marker.obj").is_file()
    client = bullet_client.BulletClient(connection_mode=pb.DIRECT)
    try:
        body = client.loadURDF(str(out), useFixedBase=True)
        names = [client.getJointInfo(body, j)[1].decode() for j in range(client.getNumJoints(body))]
    finally:
        client.disconnect()
    assert [n for n in names if n != "tool"] == [*JOINT_NAMES, *FINGER_JOINTS]
    # A JointState drawn on this URDF puts the tool point where the model's forward kinematics
    # (what WH reports) has it: the positions are the URDF's joint values, as they are.
    from movemaster.model import get_model

    model = get_model(None)
    client = bullet_client.BulletClient(connection_mode=pb.DIRECT)
    try:
        body = client.loadURDF(str(out), useFixedBase=True)
        index = {client.getJointInfo(body, j)[1].decode(): j for j in range(client.getNumJoints(body))}
        for joints in ([0.0, 0.0, 0.0, 0.0, 0.0], [30.0, 20.0, -60.0, -40.0, 45.0], [-100.0, 60.0, -100.0, -50.0, 0.0]):
            js = joint_state(0.0, joints, [10.0, 10.0])
            for name, q in zip(js["name"], js["position"]):
                client.resetJointState(body, index[name], q)
            tool = client.getLinkState(body, index["tool"], computeForwardKinematics=True)[4]
            assert [v * 1e3 for v in tool] == pytest.approx(list(model.forward(joints)[:3]), abs=0.01)
    finally:
        client.disconnect()
    assert main(["twin", "urdf"]) == 2  # --out-file is required: a usage error
    assert main(["twin", "urdf", "--out-file", str(out)]) == 0 and out.read_text().startswith("<?xml")


# -- a rendered campaign, recorded and exported ----------------------------------------------
@pytest.fixture(scope="module")
def campaign(tmp_path_factory):  # type: ignore[no-untyped-def]
    from tools.campaign.run import CampaignConfig, run_campaign

    root = tmp_path_factory.mktemp("export")
    cfg = CampaignConfig(trials=TRIALS, strategies=("paper",), seed=5, cameras="rendered", workers=1,
                         record=str(root / "record"), keep="all", log=str(root / "lines.jsonl"))
    run_campaign(cfg, out=root / "run", show_progress=False)
    return root


@pytest.mark.slow
def test_a_rendered_campaign_exports_every_topic_with_its_values(campaign) -> None:
    root = campaign
    mcap = root / "campaign.mcap"
    got, stats = export(str(root / "run"), str(mcap), logs=[str(root / "lines.jsonl")])
    assert got.kind == "campaign" and got.grasps == TRIALS
    topics = _by_topic(mcap)
    assert {t: len(v) for t, v in topics.items()} == dict(stats.topics)

    sessions = [root / "record" / f"paper-{i:04d}" for i in range(1, TRIALS + 1)]
    shots = [s for d in sessions for s in load_shots(d)[0]]
    pairs = [e for d in sessions for e in load_session(d).entries]
    n = len(shots)
    assert n == len(pairs) >= 10 * TRIALS
    phases = sum(1 + sum(a["phase"] != b["phase"] for a, b in zip(sh, sh[1:]))
                 for sh in (load_shots(d)[0] for d in sessions))
    head, entries = read_journal(root / "run" / "campaign.jsonl")
    trials = [e for e in entries if e["kind"] == "trial"]
    learnings = [e for e in entries if e["kind"] == "learning"]
    log_records = read_log(root / "lines-paper.jsonl")
    expected = {
        "/camera1/image/compressed": n, "/camera2/image/compressed": n, "/camera1/annotations": n,
        "/camera2/annotations": n, "/truth/camera1/annotations": n, "/truth/camera2/annotations": n,
        "/detections": n, "/joint_states": n, "/truth/joint_states": n, "/truth/gripper": n, "/truth/object": n,
        "/truth/image_points": n, "/grasp/phase": phases, "/grasp": TRIALS, "/trials": TRIALS,
        "/memory/events": 2 * TRIALS, "/vision/learning": len(learnings), "/campaign/config": 1,
        "/serial/tx": sum(r.get("dir") == "tx" for r in log_records),
        "/serial/rx": sum(r.get("dir") == "rx" for r in log_records),
        "/serial/events": sum(r["kind"] == "event" for r in log_records),
    }
    assert {t: len(v) for t, v in topics.items()} == expected

    # Images: the recorded frames, JPEG-compressed, stamped with their frame times.
    for cam in (0, 1):
        msgs = topics[f"/camera{cam + 1}/image/compressed"]
        assert [m.t for m in msgs] == pytest.approx([e[cam] for e in sorted(pairs, key=lambda e: e[cam])])
        for m in msgs[:: max(1, n // 6)]:
            assert m.value.format == "jpeg" and m.value.header.frame_id == f"camera{cam + 1}"
            assert _stamp_s(m.value.header) == pytest.approx(m.t, abs=1e-9)
            entry = min(pairs, key=lambda e: abs(e[cam] - m.t))
            img = cv2.imdecode(np.frombuffer(bytes(m.value.data), np.uint8), cv2.IMREAD_COLOR)
            png = cv2.imread(str(entry[2 + cam]))
            assert img.shape == png.shape == (512, 512, 3)
            assert float(np.abs(img.astype(int) - png).mean()) < JPEG_MEAN_ERROR

    # Detections and their uncertainties, as the grasp saw them; the annotations drawn from them.
    for m, shot in zip(topics["/detections"], shots):
        for target in ("gripper", "object"):
            assert m.value[target]["uv"] == shot["observation"][target]["uv"]
            assert m.value[target]["sigma"] == shot["observation"][target]["sigma"]
        assert m.value["phase"] == shot["phase"]
    for m, shot in zip(topics["/camera1/annotations"], shots):
        valid = [t for t in ("gripper", "object") if shot["observation"][t]["uv"][0] is not None]
        assert len(m.value.circles) == len(valid) and len(m.value.texts) == 2
        for c, t in zip(m.value.circles, valid):
            assert (c.position.x, c.position.y) == pytest.approx(tuple(shot["observation"][t]["uv"][0]))
            sigma = shot["observation"][t]["sigma"][0]
            if sigma is not None:
                assert c.diameter == pytest.approx(max(4.0, 6.0 * sigma))

    # Joints: commanded and the twin's physical ones, in radians and the URDF's names.
    for m, shot in zip(topics["/joint_states"], shots):
        assert list(m.value.name) == list(JOINT_NAMES)
        assert list(m.value.position) == pytest.approx(np.radians(shot["truth"]["commanded_joints"]))
        assert m.t == pytest.approx(shot["truth"]["t"])
    for m, shot in zip(topics["/truth/joint_states"], shots):
        assert list(m.value.name) == [*JOINT_NAMES, *FINGER_JOINTS]
        want = [*np.radians(shot["truth"]["physical_joints"]), *(f * 1e-3 for f in shot["truth"]["fingers_mm"])]
        assert list(m.value.position) == pytest.approx(want)
    for key in ("gripper", "object"):
        for m, shot in zip(topics[f"/truth/{key}"], shots):
            p = m.value.point
            assert (p.x, p.y, p.z) == pytest.approx(tuple(v * 1e-3 for v in shot["truth"][f"{key}_mm"]))
    for m, shot in zip(topics["/truth/image_points"], shots):
        assert m.value["object_uv"] == shot["truth"]["object_uv"] and m.value["held"] == shot["truth"]["held"]

    # Serial lines, in order, on the log's clock.
    for d in ("tx", "rx"):
        lines = [r for r in log_records if r.get("dir") == d]
        assert [m.value.data for m in topics[f"/serial/{d}"]] == [r["line"] for r in lines]
        assert [m.t for m in topics[f"/serial/{d}"]] == pytest.approx([r["t"] for r in lines])
    # The frames and the serial lines share the twin's clock: each grasp's frames fall
    # within the span of the log (the campaign's wall time before the port opened aside).
    assert log_records[-1]["t"] >= max(max(e[0], e[1]) for e in pairs) - 1.0

    # Trials, the memory's events, the grasps' summaries and the campaign's configuration.
    index = {json.loads(line)["trial"]: json.loads(line)
             for line in index_path(root / "record", "paper").read_text().splitlines()}
    assert [m.value["record"] for m in topics["/trials"]] == [e["record"] for e in trials]
    assert [m.t for m in topics["/trials"]] == pytest.approx([index[i]["end_t"] for i in range(1, TRIALS + 1)])
    events = topics["/memory/events"]
    assert [(e.value["event"], e.value["trial"]) for e in events] == \
        [(k, i) for i in range(1, TRIALS + 1) for k in ("recall", "learn")]
    for e in events:
        rec = trials[e.value["trial"] - 1]["record"]
        if e.value["event"] == "recall":
            assert e.value["used"] == rec["used_kb"] and e.value["close"] == rec["recall_close"]
        else:
            assert e.value["success"] == rec["success"]
    assert [(g.value["trial"], g.value["success"]) for g in topics["/grasp"]] == \
        [(e["record"]["index"], e["record"]["success"]) for e in trials]
    assert topics["/campaign/config"][0].value == head["config"]
    assert [m.value for m in topics["/vision/learning"]] == [e["learning"] for e in learnings]
    # Time order throughout.
    all_t = [m.t for m in read_mcap(mcap, decode=False)]
    assert all_t == sorted(all_t)


@pytest.mark.slow
def test_one_recorded_grasp_and_the_record_folder_export_alone(campaign, tmp_path) -> None:
    root = campaign
    one = root / "record" / "paper-0001"
    assert kind_of(one) == "grasp" and kind_of(root / "record") == "record"
    got = collect(one)
    shots, grasp = load_shots(one)
    counts = Counter(m.topic for m in got.messages)
    assert counts["/camera1/image/compressed"] == len(shots) == counts["/truth/joint_states"]
    assert counts["/memory/events"] == len(grasp["memory"]) == 2 and "/serial/tx" not in counts
    folder = collect(root / "record")
    assert Counter(m.topic for m in folder.messages)["/grasp"] == TRIALS and folder.grasps == TRIALS


@pytest.mark.slow
def test_record_format_mcap_writes_each_grasp_directly(tmp_path, campaign) -> None:
    from tools.campaign.run import CampaignConfig, run_campaign
    from tools.cli import main

    cfg = CampaignConfig(trials=1, strategies=("paper",), seed=5, cameras="rendered", workers=1,
                         record=str(tmp_path / "record"), keep="all", record_format="mcap")
    run_campaign(cfg, out=tmp_path / "run", show_progress=False)
    grasp = tmp_path / "record" / "paper-0001.mcap"
    assert grasp.is_file() and not (tmp_path / "record" / "paper-0001").exists()
    direct = _by_topic(grasp)
    # The same grasp as the session-format campaign with the same seed recorded it.
    session_export = collect(campaign / "record" / "paper-0001")
    shots, _ = load_shots(campaign / "record" / "paper-0001")
    assert set(direct) == {m.topic for m in session_export.messages}
    assert len(direct["/camera2/image/compressed"]) == len(shots)
    np.testing.assert_allclose([list(m.value.position) for m in direct["/joint_states"]],
                               [np.radians(s["truth"]["commanded_joints"]) for s in shots])
    # rvm2 export of that campaign copies the grasp's messages byte for byte.
    assert main(["export", str(tmp_path / "run"), "--mcap", str(tmp_path / "all.mcap")]) == 0
    merged = {m.topic: [x.raw for x in read_mcap(tmp_path / "all.mcap", topics=[m.topic], decode=False)]
              for m in read_mcap(grasp, decode=False)}
    for t, msgs in direct.items():
        assert merged[t] == [m.raw for m in msgs], t


def test_without_the_extra_the_error_names_it(tmp_path, monkeypatch, capsys) -> None:
    from tools.campaign.run import CampaignConfig
    from tools.cli import main
    from tools.export.mcapfile import ExportDependencyError

    log = tmp_path / "lines.jsonl"
    with SessionLog(log) as sl:
        sl.line("tx", b"NT\r")
    monkeypatch.setitem(sys.modules, "mcap", None)
    monkeypatch.setitem(sys.modules, "mcap.writer", None)
    with pytest.raises(ExportDependencyError, match=r"pip install -e '\.\[export\]'"):
        export(str(log), str(tmp_path / "x.mcap"))
    assert main(["export", str(log), "--mcap", str(tmp_path / "x.mcap")]) == 3  # a failure
    assert "export extra" in capsys.readouterr().err and not (tmp_path / "x.mcap").exists()
    with pytest.raises(ExportDependencyError):  # refused before the first grasp
        CampaignConfig(trials=1, cameras="rendered", record=str(tmp_path / "r"), record_format="mcap").validate()


def test_a_geometric_campaign_of_two_strategies_goes_under_their_names(tmp_path) -> None:
    from tools.campaign.run import CampaignConfig, run_campaign
    from tools.cli import main

    strategies = ("paper", "trial-and-error")
    cfg = CampaignConfig(trials=3, strategies=strategies, seed=2, workers=1, log=str(tmp_path / "lines.jsonl"))
    run_campaign(cfg, out=tmp_path / "run", show_progress=False)
    _, stats = export(str(tmp_path / "run"), str(tmp_path / "c.mcap"), logs=[str(tmp_path / "lines.jsonl")])
    topics = _by_topic(tmp_path / "c.mcap")
    _, entries = read_journal(tmp_path / "run" / "campaign.jsonl")
    for s in strategies:
        records = [e["record"] for e in entries if e.get("kind") == "trial" and e["record"]["strategy"] == s]
        trials = topics[f"/{s}/trials"]
        assert [m.value["record"] for m in trials] == records
        # No recording: each trial is stamped at its grasps' durations laid end to end.
        assert [m.t for m in trials] == pytest.approx(np.cumsum([r["sim_seconds"] for r in records]))
        assert len(topics[f"/{s}/memory/events"]) == 2 * len(records)
        lines = [r for r in read_log(tmp_path / f"lines-{s}.jsonl") if r.get("dir") == "tx"]
        assert [m.value.data for m in topics[f"/{s}/serial/tx"]] == [r["line"] for r in lines]
    assert not any(t.startswith("/camera") for t in topics)  # geometric cameras: no images
    assert main(["export", str(tmp_path / "run"), "--mcap", str(tmp_path / "p.mcap"), "--strategy", "paper",
                 "--log", str(tmp_path / "lines.jsonl")]) == 0
    one = _by_topic(tmp_path / "p.mcap")
    assert "/trials" in one and "/serial/tx" in one and not any("trial-and-error" in t for t in one)
    files = [str(tmp_path / f"lines-{s}.jsonl") for s in strategies]  # each strategy's own file, named
    _, again = export(str(tmp_path / "run"), str(tmp_path / "f.mcap"), logs=files)
    assert again.topics == stats.topics
    assert main(["export", str(tmp_path / "run"), "--mcap", str(tmp_path / "q.mcap"), "--strategy", "kalman"]) == 3
    with pytest.raises(SystemExit):
        main(["campaign", "--record-format", "png"])
