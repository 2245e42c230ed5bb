"""Inputs that cost memory or a traceback before they were refused (issue 24): a
knowledge-base file of millions of ``{}``, a scene image of 200000 px, a camera that
sees none of the placement region, a scene event that names no trial."""

from __future__ import annotations

import resource
import subprocess
import sys
import time
from pathlib import Path

import pytest

from movemaster.tomlconf import ConfigError
from sim_twin.twin.scene import DEFAULT_SCENE_PATH, load_scene

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_TEXT = DEFAULT_SCENE_PATH.read_text(encoding="utf-8")
#: The issue's file: 63 MiB, under the 64 MiB cap, of empty JSON objects.
EMPTY_OBJECTS_BYTES = 63 * 1024 * 1024
#: What refusing it may cost the process at most (it took 1.75 GB): the bytes read and a little.
REFUSAL_RSS_MB = 400


def _scene(tmp_path: Path, old: str, new: str, count: int = 1) -> Path:
    assert old in DEFAULT_TEXT, old
    path = tmp_path / "scene.toml"
    path.write_text(DEFAULT_TEXT.replace(old, new, count), encoding="utf-8")
    return path


def test_a_63_mib_base_of_empty_objects_is_refused_cheaply_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "kb.json"
    n = (EMPTY_OBJECTS_BYTES - 16) // 3
    path.write_bytes(b'{"a": [' + b"{}," * n + b"{}]}")
    assert path.stat().st_size < 64 * 1024 * 1024
    probe = ("import sys, time\n"
             "from kb.knowledge_base import KnowledgeBase, KnowledgeBaseFileError\n"
             "t0 = time.perf_counter()\n"
             "try:\n    KnowledgeBase.load(sys.argv[1])\nexcept KnowledgeBaseFileError as exc:\n    print(exc)\n"
             "print(time.perf_counter() - t0)\n"
             # The peak of this process's own memory since exec (VmHWM): ru_maxrss carries
             # the forking parent's size over exec on Linux, and pytest's grows with the suite.
             "print(next(int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmHWM')) // 1024)\n")
    done = subprocess.run([sys.executable, "-c", probe, str(path)], cwd=ROOT, capture_output=True, text=True, timeout=120,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    message, seconds, rss_mb = done.stdout.strip().splitlines()[-3:]
    assert str(path) in message and "objects and lists" in message and "not parsed" in message, done.stdout + done.stderr
    assert float(seconds) < 5.0 and int(rss_mb) < REFUSAL_RSS_MB, (seconds, rss_mb)


def test_a_version_one_base_still_loads(tmp_path: Path) -> None:
    import json

    from kb.knowledge_base import KnowledgeBase

    kb = KnowledgeBase()
    path = tmp_path / "old.json"
    path.write_text(json.dumps(kb.to_dict()), encoding="utf-8")  # version 1: the arrays as base64 strings
    assert KnowledgeBase.load(path).grid.size == kb.grid.size


@pytest.mark.parametrize("key", ["width", "height"])
def test_an_image_size_beyond_the_bound_is_refused_naming_file_and_key(tmp_path: Path, key: str) -> None:
    path = _scene(tmp_path, f"{key} = 512", f"{key} = 200000")
    t0 = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(ConfigError) as info:
        load_scene(path)
    assert str(path) in str(info.value) and key in str(info.value) and "<= 4096" in str(info.value)
    assert time.perf_counter() - t0 < 2.0 and resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 50_000


def test_a_camera_that_sees_none_of_the_placement_region_is_named_with_its_file(tmp_path: Path) -> None:
    from sim_twin.twin import Twin
    from sim_twin.twin.placement import random_object_position

    first = DEFAULT_TEXT.index("look_at_mm = [")
    second = DEFAULT_TEXT.index("look_at_mm = [", first + 1)
    end = DEFAULT_TEXT.index("]", second) + 1
    path = tmp_path / "blind_camera2.toml"
    path.write_text(DEFAULT_TEXT[:second] + "look_at_mm = [2000.0, 150.0, 900.0]" + DEFAULT_TEXT[end:], encoding="utf-8")
    with pytest.raises(ConfigError) as info:  # the twin places its first object as it starts
        twin = Twin(scene=path)
        try:
            random_object_position(twin)
        finally:
            twin.close()
    text = str(info.value)
    assert str(path) in text and "[cameras #2]" in text and "sees none of the placement region" in text, text


def test_a_blind_scene_ends_a_campaign_with_the_file_and_key(tmp_path: Path, capsys) -> None:
    from tools.cli import main as rvm2

    first = DEFAULT_TEXT.index("look_at_mm = [")
    second = DEFAULT_TEXT.index("look_at_mm = [", first + 1)
    end = DEFAULT_TEXT.index("]", second) + 1
    path = tmp_path / "blind_camera2.toml"
    path.write_text(DEFAULT_TEXT[:second] + "look_at_mm = [2000.0, 150.0, 900.0]" + DEFAULT_TEXT[end:], encoding="utf-8")
    code = rvm2(["campaign", "--trials", "1", "--strategies", "trial-and-error", "--backend", "inprocess", "--workers", "1",
                 "--no-plots", "--scene", str(path), "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 3 and str(path) in err and "[cameras #2]" in err and "Traceback" not in err, err


@pytest.mark.parametrize("old, new, words", [
    ("events = []", 'events = ["camera1.yaw+5"]', ["[events #1] trial", "names no trial"]),
    ("events = []", 'events = ["camera1.yaw+5@100", "camera2.x+20@0"]', ["[events #2] trial", "comes before trial 0"]),
    ("events = []\n", '[[events]]\ntarget = "camera1"\nfield = "yaw"\nop = "+"\nvalue = 5\n', ["[events #1] trial", "names no trial"]),
    ("events = []", '[events]\ncamera1 = "yaw+5@100"', ["events", "a list"]),
])
def test_scene_events_not_in_the_documented_form_are_refused(tmp_path: Path, old: str, new: str, words: list[str]) -> None:
    path = _scene(tmp_path, old, new)
    with pytest.raises(ConfigError) as info:
        load_scene(path)
    assert str(path) in str(info.value) and all(w in str(info.value) for w in words), str(info.value)
