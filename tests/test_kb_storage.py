"""The knowledge base's file (kb/storage.py): journal, compaction, every refusal, crashes, one writer.

About 500 lines: every way a file can be refused or a writer interrupted, one test each."""

from __future__ import annotations

import gc
import hashlib
import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
import weakref
from pathlib import Path

import numpy as np
import pytest

from kb import storage
from kb.knowledge_base import FILE_FIELDS, KnowledgeBase, KnowledgeBaseFileError, KnowledgeBaseLockedError

ROOT = Path(__file__).resolve().parent.parent
NAMES = [name for name, _, _ in FILE_FIELDS]


def learn_step(kb: KnowledgeBase, i: int) -> None:
    """The i-th grasp of a deterministic sequence (a child process and the test agree on it)."""
    rng = np.random.default_rng([7, i])
    kb.learn(rng.uniform(64, 448, 4), rng.uniform(-40, 40, 3), recalled_was_close=bool(i % 4 == 0),
             jacobian=rng.normal(size=(4, 3)), vertical=rng.normal(size=4))


def replayed(n_events: int) -> KnowledgeBase:
    kb = KnowledgeBase()
    for i in range(n_events):
        learn_step(kb, i)
    return kb


def same_state(a: KnowledgeBase, b: KnowledgeBase) -> bool:
    return a.n_events == b.n_events and all(np.array_equal(getattr(a, n), getattr(b, n)) for n in NAMES)


def journal_file(path: Path, grasps: int = 12, saves_from: int = 8) -> list[bytes]:
    """A base saved after each of ``grasps`` grasps (a snapshot, then appended records);
    the file's bytes after each save from ``saves_from`` on."""
    kb = KnowledgeBase.open(path, lock=True)
    states = []
    for i in range(grasps):
        learn_step(kb, i)
        kb.save()
        if i >= saves_from - 1:
            states.append(path.read_bytes())
    kb.close()
    return states


def records(raw: bytes) -> list[tuple[int, int]]:
    """(start, end) of every record of a version 2 file, read with the format's own constants."""
    hlen = storage._PRELUDE.unpack_from(raw, 0)[2]
    pos, out = storage._HEADER_OFFSET + hlen, []
    while pos < len(raw):
        _, blen = storage._FRAME.unpack_from(raw, pos)
        out.append((pos, pos + storage._FRAME.size + blen + storage._HASH))
        pos = out[-1][1]
    return out


def reseal(raw: bytes, header: dict | None = None) -> bytes:
    """Recompute every checksum of a version 2 file (as a buggy writer would write them):
    what is refused then is refused for its content, not its checksums."""
    hlen = storage._PRELUDE.unpack_from(raw, 0)[2]
    spans = records(raw)
    hbytes = json.dumps(header, separators=(",", ":")).encode() if header else raw[storage._HEADER_OFFSET:storage._HEADER_OFFSET + hlen]
    bodies = [raw[a + storage._FRAME.size:b - storage._HASH] for a, b in spans]
    prev = hashlib.sha256(hbytes).digest()
    out = bytearray(storage._HEADER_OFFSET)
    storage._PRELUDE.pack_into(out, 0, storage.MAGIC, storage.VERSION, len(hbytes), prev)
    out += hbytes
    for body in bodies:
        prev = hashlib.sha256(prev + body).digest()
        out += storage._FRAME.pack(storage._FRAME_MAGIC, len(body)) + body + prev
    for off in storage._SLOT_OFFSETS:
        out[off:off + storage._SLOT.size + storage._HASH] = storage._slot(len(bodies) - 1, len(out), prev)
    return bytes(out)


# -- the journal -------------------------------------------------------------------------
def test_saves_append_one_small_record_and_load_replays_them(tmp_path):
    path = tmp_path / "kb.json"
    kb = KnowledgeBase.open(path, lock=True)
    kinds, sizes = [], []
    for i in range(30):
        learn_step(kb, i)
        kb.save()
        kinds.append(kb.file.last_write)
        sizes.append(path.stat().st_size)
    assert kinds[0] == "compact" and set(kinds[1:]) == {"append"}
    assert max(np.diff(sizes)) < 16 * storage.row_bytes(FILE_FIELDS) + 200  # the 16 corners of one cell at most
    back = KnowledgeBase.load(path)
    assert same_state(back, kb) and same_state(back, replayed(30))
    assert back.file.state.seq == 29 and back.file.state.appendable
    kb.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kb.json"]  # lock file gone with the lock


def test_any_change_is_saved_not_only_learns(tmp_path):
    path = tmp_path / "kb.json"
    with KnowledgeBase.open(path, lock=True) as kb:
        learn_step(kb, 0)
        kb.save()
        kb.control[5] = (1.0, -0.0, 3.0)  # -0.0 differs bitwise from 0.0: saved too
        kb.has_vertical[6000] = True
        kb.save()
        assert kb.file.last_write == "append"
        kb.forget()  # the file stays the base's: the next save writes the empty base
        kb.save()
    back = KnowledgeBase.load(path)
    assert back.n_filled == 0 and not back.has_vertical.any() and np.array_equal(back.control, kb.control)


def test_the_journal_is_compacted_when_it_outgrows_the_snapshot(tmp_path, monkeypatch):
    monkeypatch.setattr(storage, "JOURNAL_MIN_BYTES", 20_000)
    path = tmp_path / "kb.json"
    kb = KnowledgeBase.open(path, lock=True)
    kinds = []
    for i in range(60):
        learn_step(kb, i)
        kb.save()
        kinds.append(kb.file.last_write)
        st = kb.file.state
        assert st.journal_bytes <= max(storage.JOURNAL_MIN_BYTES, st.snapshot_bytes)
    assert kinds.count("compact") >= 3
    assert same_state(KnowledgeBase.load(path), replayed(60))
    kb.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kb.json"]  # no temporary left behind


# -- refusals ------------------------------------------------------------------------------
def test_truncation_at_any_point_is_refused(tmp_path):
    path = tmp_path / "kb.json"
    raw = journal_file(path)[-1]
    spans = records(raw)
    hlen = storage._PRELUDE.unpack_from(raw, 0)[2]
    cuts = {0, 1, 7, 20, 48, 511, 512, 600, 1100, 1536, 1536 + hlen // 2, 1536 + hlen, len(raw) - 1}
    for a, b in spans:  # at every record boundary, inside the frame, the body and the hash
        cuts |= {a, a + 3, (a + b) // 2, b - 5}
    for cut in sorted(cuts):
        path.write_bytes(raw[:cut])
        with pytest.raises(KnowledgeBaseFileError, match="kb.json") as err:
            KnowledgeBase.load(path)
        assert cut < 1536 or "truncated" in str(err.value), (cut, err.value)
        with pytest.raises(KnowledgeBaseFileError):
            KnowledgeBase.open(path, lock=True)
        assert path.read_bytes() == raw[:cut]


def test_a_flipped_byte_is_refused_or_reads_a_committed_state(tmp_path):
    """Every byte is covered: prelude, padding, header, records by sha256; a damaged
    commit slot reads as a torn write of it would, the previous commit."""
    path = tmp_path / "kb.json"
    raw = journal_file(path, grasps=6, saves_from=5)[-1]
    committed = [replayed(5), replayed(6)]
    offsets = set(range(0, len(raw), 41)) | set(range(500, 1200, 3)) | {len(raw) - 1}
    slots = [range(off, off + storage._SECTOR) for off in storage._SLOT_OFFSETS]
    for off in sorted(offsets):
        bad = bytearray(raw)
        bad[off] ^= 0x10
        path.write_bytes(bytes(bad))
        try:
            got = KnowledgeBase.load(path)
        except KnowledgeBaseFileError as exc:
            assert "kb.json" in str(exc)
            continue
        assert any(off in s for s in slots), f"a flipped byte at {off} was not noticed"
        assert any(same_state(got, c) for c in committed) and got.file.state.fell_back


@pytest.mark.parametrize("doc", [
    {"format": "something-else", "version": 1},
    {"format": "rvm2-knowledge-base", "version": 3, "sha256": "", "payload": {}},
    [1, 2, 3],
    "rvm2-knowledge-base",
], ids=["foreign-json", "future-json", "json-list", "json-string"])
def test_foreign_and_future_json_files_are_refused(tmp_path, doc):
    path = tmp_path / "kb.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(KnowledgeBaseFileError, match="kb.json"):
        KnowledgeBase.load(path)


def test_a_future_binary_version_is_refused_and_never_overwritten(tmp_path):
    path = tmp_path / "kb.json"
    raw = bytearray(journal_file(path)[-1])
    raw[8:12] = struct.pack("<I", 3)
    path.write_bytes(bytes(raw))
    with pytest.raises(KnowledgeBaseFileError, match="has version 3; this program reads versions"):
        KnowledgeBase.load(path)
    with pytest.raises(KnowledgeBaseFileError, match="not overwritten"):
        replayed(3).save(path)
    assert path.read_bytes() == bytes(raw)


def test_the_resealer_of_these_tests_makes_valid_files(tmp_path):
    path = tmp_path / "kb.json"
    raw = journal_file(path)[-1]
    path.write_bytes(reseal(raw))
    assert same_state(KnowledgeBase.load(path), replayed(12))


@pytest.mark.parametrize("value, field, message", [
    (float("nan"), "control", "non-finite values in 'control'"),
    (float("inf"), "jacobian", "non-finite values in 'jacobian'"),
    (-1, "updates", "negative counts in 'updates'"),
    (2, "valid", "flags other than 0 and 1 in 'valid'"),
])
def test_bad_values_are_refused_even_under_a_valid_checksum(tmp_path, value, field, message):
    path = tmp_path / "kb.json"
    raw = journal_file(path)[-1]
    a, b = records(raw)[-1]  # the last record: put the bad value into its first row of ``field``
    body = bytearray(raw[a + storage._FRAME.size:b - storage._HASH])
    _, mlen, count = storage._BODY.unpack_from(body, 0)
    off = storage._BODY.size + mlen + 4 * count
    for name, dt, shape in FILE_FIELDS:
        if name == field:
            body[off:off + np.dtype(dt).itemsize] = np.array([value], dtype=dt).tobytes()
            break
        off += count * np.dtype(dt).itemsize * int(np.prod(shape))
    bad = reseal(raw[:a + storage._FRAME.size] + bytes(body) + raw[b - storage._HASH:])
    path.write_bytes(bad)
    with pytest.raises(KnowledgeBaseFileError, match=message) as err:
        KnowledgeBase.load(path)
    assert "kb.json" in str(err.value)
    assert path.read_bytes() == bad


def test_nan_under_a_valid_version_1_checksum_is_refused(tmp_path):
    kb = replayed(5)
    kb.control[kb.valid.argmax(), 1] = np.nan  # a buggy writer: to_dict checksums whatever it is given
    path = tmp_path / "kb.json"
    path.write_text(json.dumps(kb.to_dict()))
    with pytest.raises(KnowledgeBaseFileError, match="kb.json holds non-finite values in 'control'"):
        KnowledgeBase.load(path)


def writer_after_one_grasp(path: Path) -> KnowledgeBase:
    kb = KnowledgeBase.open(path, lock=True)
    learn_step(kb, 0)
    kb.save()
    return kb


def test_a_base_with_nan_is_not_saved(tmp_path):
    path = tmp_path / "kb.json"
    kb = writer_after_one_grasp(path)
    before = path.read_bytes()
    kb.anchor[3] = np.inf
    with pytest.raises(ValueError, match="kb.json: 'anchor' holds non-finite values at support points \\[3\\]"):
        kb.save()
    assert path.read_bytes() == before
    kb.close()


@pytest.mark.parametrize("edit, message", [
    (lambda h: h.update(n_points=100), "says 100 support points, its grid has 6561"),
    (lambda h: h.update(grid_constant=60.0), "invalid grid"),
    (lambda h: h.update(grid_constant=float("nan")), "grid_constant"),
    (lambda h: h.update(grid_constant=5e-324), "invalid grid"),
    (lambda h: h.update(grid_constant=1e-300), "support points, over the"),
    (lambda h: h.update(image_size=[512]), "image_size"),
    (lambda h: h.update(image_size=[1 << 20, 1 << 20]), "support points, over the"),
    (lambda h: h["fields"][0].__setitem__(1, "<f4"), "expects"),
    (lambda h: h["fields"][3].__setitem__(2, [3, 4]), "expects"),
], ids=["n-points", "grid-constant", "nan-grid", "tiny-grid", "fine-grid", "image-size", "huge-grid", "dtype", "shape"])
def test_version_2_header_is_validated_with_the_files_name(tmp_path, edit, message):
    path = tmp_path / "kb.json"
    raw = journal_file(path)[-1]
    hlen = storage._PRELUDE.unpack_from(raw, 0)[2]
    header = json.loads(raw[storage._HEADER_OFFSET:storage._HEADER_OFFSET + hlen])
    edit(header)
    path.write_bytes(reseal(raw, header))
    with pytest.raises(KnowledgeBaseFileError, match=message) as err:
        KnowledgeBase.load(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("edit, message", [
    (lambda p: p["arrays"]["control"].update(dtype="<f4"), "'control' is '<f4'"),
    (lambda p: p["arrays"]["jacobian"].update(shape=[6561, 3, 4]), "'jacobian' is '<f8' of shape"),
    (lambda p: p.update(grid_constant=60), "invalid grid"),
    (lambda p: p.update(n_events=-3), "n_events"),
    (lambda p: p.update(update_rule="sometimes"), "sometimes"),
    (lambda p: p["arrays"].pop("inits"), "no array 'inits'"),
], ids=["dtype", "shape", "grid", "events", "rule", "missing"])
def test_version_1_contents_are_validated_with_the_files_name(tmp_path, edit, message):
    doc = replayed(3).to_dict()
    edit(doc["payload"])
    doc["sha256"] = storage.v1_digest(doc["payload"])
    path = tmp_path / "kb.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(KnowledgeBaseFileError, match=message) as err:
        KnowledgeBase.load(path)
    assert str(path) in str(err.value)


def test_an_oversize_file_is_refused_before_it_is_read(tmp_path, monkeypatch):
    path = tmp_path / "kb.json"
    with open(path, "wb") as fh:  # sparse: no disk space, and reading it would take a while
        fh.write(storage.MAGIC)
        fh.truncate(storage.MAX_FILE_BYTES + 1)
    t = time.perf_counter()
    with pytest.raises(KnowledgeBaseFileError, match="over the cap"):
        KnowledgeBase.load(path)
    assert time.perf_counter() - t < 0.05
    with pytest.raises(KnowledgeBaseFileError, match="over the cap"):
        KnowledgeBase.open(path, lock=True)
    assert path.stat().st_size == storage.MAX_FILE_BYTES + 1
    small = tmp_path / "small.json"
    replayed(3).save(small)
    monkeypatch.setattr(storage, "MAX_FILE_BYTES", small.stat().st_size - 1)
    with pytest.raises(KnowledgeBaseFileError, match="over the cap"):
        KnowledgeBase.load(small)


# -- crashes -------------------------------------------------------------------------------
def test_a_crash_at_any_byte_of_a_save_leaves_the_previous_or_the_new_state(tmp_path):
    """Power cut during an append: the record written up to any byte and no slot yet, or
    the record whole and the slot torn at any byte. Every such file reads as one of the
    two committed states, never as an error."""
    path = tmp_path / "kb.json"
    before, after = journal_file(path, grasps=9, saves_from=8)
    old, new = replayed(8), replayed(9)
    end_before = len(before)
    assert after[storage._HEADER_OFFSET:end_before] == before[storage._HEADER_OFFSET:]  # appends only append
    slot_at = storage._SLOT_OFFSETS[(len(records(after)) - 1) % 2]
    for cut in range(end_before, len(after), 97):  # the record partly written, the slot not yet
        torn = bytearray(after[:cut])
        torn[:storage._HEADER_OFFSET] = before[:storage._HEADER_OFFSET]
        path.write_bytes(bytes(torn))
        got = KnowledgeBase.load(path)
        assert same_state(got, old) and got.file.state.ignored_bytes == cut - end_before
    slot_len = storage._SLOT.size + storage._HASH
    for cut in range(slot_len + 1):  # the record whole, the slot written up to ``cut``
        torn = bytearray(after)
        torn[slot_at + cut:slot_at + slot_len] = before[slot_at + cut:slot_at + slot_len]
        path.write_bytes(bytes(torn))
        got = KnowledgeBase.load(path)
        assert same_state(got, new if cut == slot_len else old), cut


CHILD = textwrap.dedent("""
    import sys
    from pathlib import Path
    from kb import storage
    from kb.knowledge_base import KnowledgeBase
    from tests.test_kb_storage import learn_step
    storage.JOURNAL_MIN_BYTES = 30_000  # compactions often, so that kills land in them too
    path = Path(sys.argv[1])
    kb = KnowledgeBase.open(path, lock=True)
    print("ready", kb.n_events, flush=True)
    while True:
        learn_step(kb, kb.n_events)
        kb.save()
        print(kb.n_events, kb.file.last_write, flush=True)
""")


def _child(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", *args], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_a_writer_killed_mid_save_leaves_a_readable_base_that_resumes(tmp_path):
    path = tmp_path / "kb.json"
    rng = np.random.default_rng(5)
    acknowledged = 0
    kinds = set()
    for _ in range(8):
        proc = _child(CHILD, str(path))
        assert proc.stdout is not None
        first = proc.stdout.readline().split()
        assert first[0] == "ready" and int(first[1]) >= acknowledged
        time.sleep(rng.uniform(0.05, 0.4))
        proc.send_signal(signal.SIGKILL)
        out = proc.stdout.read().split("\n")[:-1]  # whole lines only
        proc.wait()
        lines = [line.split() for line in out]
        if lines:
            acknowledged = int(lines[-1][0])
            kinds |= {k for _, k in lines}
        got = KnowledgeBase.load(path)  # never an error
        assert got.n_events in (acknowledged, acknowledged + 1)  # every save that returned is there
        assert same_state(got, replayed(got.n_events))  # and exactly what was learned
        acknowledged = got.n_events
    assert acknowledged > 20 and kinds == {"append", "compact"}
    leftovers = sorted(p.name for p in tmp_path.iterdir() if p.name not in ("kb.json", "kb.json.lock"))
    assert all(name.endswith(".tmp") for name in leftovers)  # at most a compaction's temporary
    with KnowledgeBase.open(path, lock=True):  # the dead writer's lock went with it
        pass


# -- one writer ----------------------------------------------------------------------------
HOLDER = textwrap.dedent("""
    import sys, time
    from kb.knowledge_base import KnowledgeBase
    kb = KnowledgeBase.open(sys.argv[1], lock=True)
    print("ready", flush=True)
    time.sleep(60)
""")


def test_a_second_writer_is_refused_with_the_file_and_the_holders_pid(tmp_path):
    path = tmp_path / "kb.json"
    replayed(4).save(path)
    proc = _child(HOLDER, str(path))
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        with pytest.raises(KnowledgeBaseLockedError, match=f"kb.json is being written by another writer \\(pid {proc.pid};"):
            KnowledgeBase.open(path, lock=True)
        reader = KnowledgeBase.load(path)  # readers need no lock
        assert same_state(reader, replayed(4))
        learn_step(reader, 4)
        with pytest.raises(KnowledgeBaseLockedError, match=f"pid {proc.pid}"):
            reader.save(path)  # a save without the lock takes it for its duration
        with pytest.raises(KnowledgeBaseLockedError):
            replayed(2).save(path)
    finally:
        proc.kill()
        proc.wait()
    with KnowledgeBase.open(path, lock=True) as kb:  # the holder died: its lock with it
        assert same_state(kb, replayed(4))


def test_one_writer_in_one_process_too_and_close_releases(tmp_path):
    path = tmp_path / "kb.json"
    first = KnowledgeBase.open(path, lock=True)
    with pytest.raises(KnowledgeBaseLockedError, match=f"pid {os.getpid()}, this process"):
        KnowledgeBase.open(path, lock=True)
    learn_step(first, 0)
    first.save()
    first.close()
    with KnowledgeBase.open(path, lock=True) as second:
        assert second.n_events == 1
        with pytest.raises(KnowledgeBaseLockedError):
            first.save()  # no longer the writer: a save takes the lock, which is taken
    first.save()  # free again; nothing changed since it last wrote
    assert not (tmp_path / "kb.json.lock").exists()


def test_an_abandoned_writer_does_not_block_the_next(tmp_path):
    path = tmp_path / "kb.json"
    gc.disable()  # so that only the next writer's open can collect the abandoned one
    try:
        kb = KnowledgeBase.open(path, lock=True)
        kb.cycle = kb  # garbage only the cycle collector frees
        abandoned = weakref.ref(kb)
        del kb
        assert abandoned() is not None  # unreachable, and still holding the lock
        with KnowledgeBase.open(path, lock=True) as writer:
            assert abandoned() is None and writer.file.lock.held  # collected, and the lock is the new writer's
            with pytest.raises(KnowledgeBaseLockedError, match=f"pid {os.getpid()}"):
                KnowledgeBase.open(path, lock=True)  # a live writer is not collected away
            learn_step(writer, 0)
            writer.save()
    finally:
        gc.enable()
    assert KnowledgeBase.load(path).n_events == 1


def test_a_save_refuses_a_file_another_writer_changed_since_it_was_read(tmp_path):
    path = tmp_path / "kb.json"
    replayed(2).save(path)
    a, b = KnowledgeBase.load(path), KnowledgeBase.load(path)
    learn_step(a, 2)
    a.save(path)
    learn_step(b, 2)
    with pytest.raises(KnowledgeBaseLockedError, match="changed by another writer since this process read it"):
        b.save(path)
    assert same_state(KnowledgeBase.load(path), a)
    fresh = KnowledgeBase.open(tmp_path / "new.json")  # absent when opened, then written by another
    replayed(1).save(tmp_path / "new.json")
    with pytest.raises(KnowledgeBaseLockedError):
        fresh.save()


def test_a_child_forked_from_the_writer_cannot_write_and_leaves_the_lock(tmp_path):
    path = tmp_path / "kb.json"
    kb = writer_after_one_grasp(path)
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        code = 1
        try:
            kb.save()
        except KnowledgeBaseLockedError:
            code = 0
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    with pytest.raises(KnowledgeBaseLockedError):  # still the parent's after the child's exit
        KnowledgeBase.open(path, lock=True)
    learn_step(kb, 1)
    kb.save()
    kb.close()
    assert KnowledgeBase.load(path).n_events == 2


def test_a_grasp_session_is_the_bases_one_writer(tmp_path):
    from kb.session import GraspSession
    from tests.kb_fakes import FakeArm, PinholeTurretCameras

    path = tmp_path / "kb.json"
    arm = FakeArm()
    with GraspSession(arm, PinholeTurretCameras(arm), speed=5, kb_path=path) as session:
        other = FakeArm()
        with pytest.raises(KnowledgeBaseLockedError, match="kb.json"):
            GraspSession(other, PinholeTurretCameras(other), speed=5, kb_path=path)
        session.start()
        assert session.grasp().final_error_px is not None
        assert KnowledgeBase.load(path).n_events == 1  # saved by the session, read without a lock
    again = GraspSession(arm, PinholeTurretCameras(arm), speed=5, kb_path=path)  # released on close
    assert again.memory is not None and again.memory.stats()["grasps_learned"] == 1
    again.close()
