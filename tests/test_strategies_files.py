"""The strategies' memory files (kb/strategies/_file.py): round trip, every refusal, one writer."""

from __future__ import annotations

import hashlib
import json
import os
import struct

import numpy as np
import pytest

from kb.controller import GraspConfig
from kb.memory import Lesson, Recall
from kb.storage import KnowledgeBaseFileError, KnowledgeBaseLockedError
from kb.strategies import _file, make_memory, memory_names
from kb.strategies._common import FileMemory

FILED = [n for n in memory_names() if isinstance(make_memory(n, image_size=(512, 512)), FileMemory)]
CENTRE = np.array([256.0, 256.0, 256.0, 256.0])
HOVER_MM = GraspConfig().hover_mm
#: The Jacobian ``taught`` teaches with.
JAC = np.array([[3.0, -2.0, -3.0], [-4.0, -4.5, -1.0], [3.0, 2.0, 3.0], [3.5, -4.5, -1.0]])


def _taught_control(p: np.ndarray) -> np.ndarray:
    """The smooth mapping ``taught`` teaches: control words for the index point ``p``."""
    return np.array([0.1 * (p[0] - 256), 14 + 0.01 * (p[1] - 256), -95 + 0.05 * (p[3] - 256)])


def taught(name: str, path=None, lock: bool = False, n: int = 30, seed: int = 0):
    """A memory of strategy ``name`` taught ``n`` lessons of a smooth mapping around the centre."""
    m = make_memory(name, image_size=(512, 512), path=path, lock=lock)
    rng = np.random.default_rng(seed)
    for _ in range(n):
        p = CENTRE + rng.uniform(-60, 60, 4)
        got = m.recall(p)
        m.learn(Lesson(p, _taught_control(p), hover_mm=HOVER_MM, recalled=got, jacobian=JAC,
                       vertical=np.array([0.0, -0.84, 0.0, -0.84])))
    return m


def test_every_strategy_but_the_papers_keeps_a_memory_file() -> None:
    assert set(memory_names()) - set(FILED) == {"paper"}


@pytest.mark.parametrize("name", FILED)
def test_a_saved_memory_recalls_the_same_after_loading(name: str, tmp_path) -> None:
    path = tmp_path / "m.mem"
    with taught(name, path, lock=True) as m:
        m.save()
        queries = [CENTRE + d for d in np.random.default_rng(1).uniform(-40, 40, (5, 4))]
        before = [m.recall(q) for q in queries]
        stats = m.stats()
    again = make_memory(name, image_size=(512, 512), path=path)
    for q, b in zip(queries, before):
        a = again.recall(q)
        assert np.allclose(a.control, b.control) and (a.vertical is None) == (b.vertical is None)
        assert a.vertical is None or np.allclose(a.vertical, b.vertical)
    assert again.stats()["items"] == stats["items"]
    assert not list(tmp_path.glob("*.tmp"))  # the atomic write left no temporary behind


def _moved_toward(m, p: np.ndarray, control: np.ndarray, recalled) -> int:
    """Teach ``m`` that ``control`` reached ``p``; how many items changed, after checking
    that the recall at ``p`` came closer to ``control``."""
    before = np.abs(m.recall(p).control - control).max()
    changed = m.learn(Lesson(p, control, hover_mm=HOVER_MM, recalled=recalled, jacobian=JAC))
    assert np.abs(m.recall(p).control - control).max() < before
    return changed


@pytest.mark.parametrize("name", FILED)
def test_learning_goes_on_after_loading(name: str, tmp_path) -> None:
    path = tmp_path / "m.mem"
    with taught(name, path, n=20) as m:
        m.save()
        lessons = m.stats()["lessons"]
    p = CENTRE + 5.0
    new = _taught_control(p) + np.array([2.0, 0.5, -1.0])  # the mapping has changed here
    with make_memory(name, image_size=(512, 512), path=path, lock=True) as m:
        assert m.stats()["lessons"] == lessons  # resumed, not restarted
        assert _moved_toward(m, p, new, m.recall(p)) > 0
        assert m.stats()["lessons"] == lessons + 1
        after = m.recall(p).control
        m.save()
    again = make_memory(name, image_size=(512, 512), path=path)
    assert again.stats()["lessons"] == lessons + 1 and np.allclose(again.recall(p).control, after)


def _raw(name: str, tmp_path) -> bytes:
    path = tmp_path / "good.mem"
    with taught(name, path) as m:
        m.save()
    return path.read_bytes()


def _resealed(body: bytes) -> bytes:
    """``body`` (without its checksum) with a valid checksum: a file whose content is wrong."""
    return body + hashlib.sha256(body).digest()


def _with_header(raw: bytes, change) -> bytes:
    """The file with its JSON header changed by ``change(header)``, checksum made valid again."""
    _, version, hlen = _file._PRELUDE.unpack_from(raw)
    start = _file._PRELUDE.size
    header = json.loads(raw[start:start + hlen])
    change(header)
    h = json.dumps(header).encode()
    body = _file._PRELUDE.pack(_file.MAGIC, version, len(h)) + h + raw[start + hlen:-32]
    return _resealed(body)


def _corruptions(raw: bytes) -> dict[str, bytes]:
    _, version, hlen = _file._PRELUDE.unpack_from(raw)
    data_start = _file._PRELUDE.size + hlen
    flipped = bytearray(raw)
    flipped[len(raw) // 2] ^= 0x01
    nan_body = bytearray(raw[:-32])
    nan_body[data_start:data_start + 8] = struct.pack("<d", float("nan"))
    return {
        "empty": b"",
        "truncated": raw[: len(raw) // 2],
        "last byte gone": raw[:-1],
        "a flipped byte": bytes(flipped),
        "foreign": b"hello, this is not a memory file at all" * 4,
        "future version": _resealed(_file._PRELUDE.pack(_file.MAGIC, version + 1, hlen) + raw[_file._PRELUDE.size:-32]),
        "non-finite value": _resealed(bytes(nan_body)),
        "another strategy": _with_header(raw, lambda h: h.update(strategy="someone-else")),
        "a shape that does not fit": _with_header(raw, lambda h: h["arrays"][0][2].__setitem__(0, h["arrays"][0][2][0] + 1)
                                                  if h["arrays"][0][2] else h["arrays"][0][2].append(2)),
        "an unknown dtype": _with_header(raw, lambda h: h["arrays"][0].__setitem__(1, "<c16")),
        "an array missing": _with_header(raw, lambda h: h["arrays"].pop()),
    }


@pytest.mark.parametrize("name", FILED)
def test_a_corrupt_file_is_refused_and_left_as_it_is(name: str, tmp_path) -> None:
    raw = _raw(name, tmp_path)
    for what, bad in _corruptions(raw).items():
        path = tmp_path / f"bad-{what.replace(' ', '-')}.mem"
        path.write_bytes(bad)
        with pytest.raises(KnowledgeBaseFileError, match=str(path.name)):
            make_memory(name, image_size=(512, 512), path=path)
        m = taught(name, n=3)
        with pytest.raises(KnowledgeBaseFileError, match="not overwritten"):
            m.save(path)
        assert path.read_bytes() == bad, what


def test_a_file_over_the_cap_is_refused_before_it_is_read(tmp_path) -> None:
    path = tmp_path / "huge.mem"
    with open(path, "wb") as fh:
        fh.truncate(_file.MAX_FILE_BYTES + 1)
    with pytest.raises(KnowledgeBaseFileError, match="over the cap"):
        make_memory("adaptive", image_size=(512, 512), path=path)


@pytest.mark.parametrize("name", FILED)
def test_a_memory_has_one_writer(name: str, tmp_path) -> None:
    path = tmp_path / "m.mem"
    with make_memory(name, image_size=(512, 512), path=path, lock=True):
        with pytest.raises(KnowledgeBaseLockedError, match=f"pid {os.getpid()}"):
            make_memory(name, image_size=(512, 512), path=path, lock=True)
        reader = make_memory(name, image_size=(512, 512), path=path)  # readers take no lock
        with pytest.raises(KnowledgeBaseLockedError):
            reader.save()  # a save without the lock takes it: refused while the writer holds it
    with make_memory(name, image_size=(512, 512), path=path, lock=True) as m:  # released by close
        m.save()


def test_a_memory_saved_elsewhere_writes_a_new_file_there(tmp_path) -> None:
    m = taught("adaptive")
    target = tmp_path / "sub.mem"
    m.save(target)
    again = make_memory("adaptive", image_size=(512, 512), path=target)
    assert np.allclose(again.recall(CENTRE).control, m.recall(CENTRE).control)


def test_a_grid_strategy_refuses_a_file_of_another_grid(tmp_path) -> None:
    path = tmp_path / "k.mem"
    with taught("kalman", path) as m:
        m.save()
    with pytest.raises(KnowledgeBaseFileError, match="grid"):
        make_memory("kalman", image_size=(512, 512), path=path, grid_constant=64.0)


class _Foreign:
    """A Recalled of no strategy here: control words only, no ``info`` to read back."""

    def __init__(self, control) -> None:
        self.control, self.jacobian, self.vertical = np.asarray(control, dtype=float), None, None


@pytest.mark.parametrize("name", FILED)
def test_the_recall_object_is_what_learn_gets_back(name: str) -> None:
    """Strategies read their own recall's info back in learn; a foreign Recalled must do too:
    either way the lesson is learned (items change, the recall comes closer to it)."""
    p = CENTRE + 3.0
    new = _taught_control(p) + np.array([2.0, 0.5, -1.0])
    own = taught(name, n=10)
    assert _moved_toward(own, p, new, own.recall(p)) > 0
    for foreign in (_Foreign(own.recall(p).control), Recall((0.0, 14.0, -95.0))):
        m = taught(name, n=10)
        assert _moved_toward(m, p, new, foreign) > 0


@pytest.mark.parametrize("name", FILED)
def test_rvm2_kb_prints_any_memorys_statistics_and_refuses_a_corrupt_one(name: str, tmp_path, capsys) -> None:
    from tools.cli import main as rvm2

    path = tmp_path / f"kb-{name}.json"
    m = taught(name, path)
    m.save()
    stats = m.stats()
    m.close()
    assert _file.strategy_of(path) == name
    assert rvm2(["kb", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"memory of strategy {name!r}" in out
    for key in stats:
        assert f"  {key}: " in out
    raw = bytearray(path.read_bytes())
    raw[-40] ^= 0xFF  # a byte of the arrays changed: the checksum refuses it
    path.write_bytes(bytes(raw))
    assert rvm2(["kb", str(path)]) == 3
    assert "checksum" in capsys.readouterr().err


def test_strategy_of_is_none_for_what_is_not_a_memory_file(tmp_path) -> None:
    other = tmp_path / "kb.json"
    other.write_bytes(b"RVM2KB\x00\x01 not a strategy memory")
    assert _file.strategy_of(other) is None


def test_the_former_name_llm_is_taken_for_local_linear_with_a_note(caplog) -> None:
    from kb.strategies import strategy_name
    from tools.campaign.run import CampaignConfig
    from tools.sweep.spec import SweepSpec, cells_of

    with caplog.at_level("WARNING", logger="kb.strategies"):
        assert make_memory("llm", image_size=(512, 512)).name == "local-linear"
        assert CampaignConfig(strategies=("paper", "llm")).strategies == ("paper", "local-linear")
        assert [c.strategy for c in cells_of(SweepSpec(strategies=("llm",), trials=2))] == ["local-linear"]
    assert caplog.text.count("'llm' is now named 'local-linear'") == 3
    caplog.clear()
    assert strategy_name("local-linear") == "local-linear" and strategy_name("magic") == "magic"
    assert not caplog.text  # no note for a current name, nor for an unknown one (refused where it is used)


def test_a_memory_file_of_llm_is_read_as_local_linears_and_saved_under_the_new_name(tmp_path, capsys) -> None:
    from tools.cli import main as rvm2

    raw = _raw("local-linear", tmp_path)
    old = tmp_path / "kb-llm.json"
    old.write_bytes(_with_header(raw, lambda h: h.update(strategy="llm")))  # as the strategy wrote it before its rename
    assert _file.strategy_of(old) == "llm"
    want = make_memory("local-linear", image_size=(512, 512), path=tmp_path / "good.mem").recall(CENTRE).control
    for name in ("local-linear", "llm"):
        assert np.allclose(make_memory(name, image_size=(512, 512), path=old).recall(CENTRE).control, want)
    assert rvm2(["kb", str(old)]) == 0 and "memory of strategy 'llm'" in capsys.readouterr().out
    with pytest.raises(KnowledgeBaseFileError, match="strategy 'llm'"):
        make_memory("adaptive", image_size=(512, 512), path=old)  # still no other strategy's file
    with make_memory("local-linear", image_size=(512, 512), path=old, lock=True) as m:
        m.save()
    assert _file.strategy_of(old) == "local-linear"
    assert np.allclose(make_memory("local-linear", image_size=(512, 512), path=old).recall(CENTRE).control, want)
