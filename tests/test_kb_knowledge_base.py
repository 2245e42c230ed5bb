"""The knowledge base against the paper's equations (1)-(6) and its file format."""

from __future__ import annotations

import json
import math
from itertools import product

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kb.knowledge_base import Grid, KnowledgeBase, KnowledgeBaseFileError

GRID = Grid()
coord = st.floats(min_value=0.0, max_value=512.0, allow_nan=False)
point4 = st.tuples(coord, coord, coord, coord)


def literal_corners(p, grid=GRID):
    """Eq. (1) and (4) written out the slow way."""
    base = [min(int(math.floor(x / grid.grid_constant)), 9 - 2) for x in p]
    out = {}
    for off in product((0, 1), repeat=4):
        i, j, k, l = (b + o for b, o in zip(base, off))
        ps = (64 * i, 64 * j, 64 * k, 64 * l)
        n = l + 9 * (k + 9 * (j + 9 * i))
        out[n] = 1 - math.dist(p, ps) / 128
    return out


def test_paper_grid_has_6561_points_and_eq1_indexing():
    assert GRID.shape == (9, 9, 9, 9) and GRID.size == 6561 and GRID.d_max == 128
    assert GRID.index(0, 0, 0, 0) == 0 and GRID.index(8, 8, 8, 8) == 6560
    assert GRID.index(1, 2, 3, 4) == 4 + 9 * (3 + 9 * (2 + 9 * 1))
    assert np.allclose(GRID.coordinates(GRID.index(1, 2, 3, 4)), [64, 128, 192, 256])


def test_grid_parameters_are_parameters():
    g = Grid(32, (256, 192))
    assert g.shape == (9, 7, 9, 7) and g.d_max == 64
    with pytest.raises(ValueError):
        Grid(60, (512, 512))


@settings(max_examples=200, deadline=None)
@given(point4)
def test_corners_and_weights_match_eq4(p):
    idx, w = GRID.corners(p)
    ref = literal_corners(p)
    assert set(idx.tolist()) == set(ref)
    for n, weight in zip(idx.tolist(), w.tolist()):
        # cell_weights expands |f - o|^2 = |f|^2 - 2 o.f + |o|^2 (units of g): next to a
        # corner the cancellation leaves ~1e-15 in d^2, i.e. ~2e-8 in sqrt(d^2) / 2.
        assert weight == pytest.approx(max(ref[n], 0.0), abs=1e-7)
        assert 0.0 <= weight <= 1.0


def test_outside_or_empty_gives_no_recall():
    kb = KnowledgeBase()
    assert kb.recall((100, 100, 100, 100)) is None  # empty
    kb.learn((100, 100, 100, 100), (1, 2, 3))
    assert kb.recall((-1, 100, 100, 100)) is None
    assert kb.recall((100, 100, 100, 513)) is None
    assert kb.recall((float("nan"), 100, 100, 100)) is None
    assert kb.recall((400, 400, 400, 400)) is None  # another cell, no data


def test_initialisation_fills_all_16_corners_then_recall_returns_the_vector():
    kb = KnowledgeBase()
    changed = kb.learn((100, 150, 300, 20), (5.0, 40.0, -80.0))
    assert changed == 16 and kb.n_filled == 16
    r = kb.recall((110, 140, 290, 30))  # same cell
    assert r is not None and r.n_used == 16
    assert np.allclose(r.control, (5.0, 40.0, -80.0))


@settings(max_examples=100, deadline=None)
@given(point4, st.lists(st.tuples(st.floats(-50, 50), st.floats(-30, 100), st.floats(-120, 0)), min_size=16, max_size=16))
def test_recall_is_eq5_weighted_mean(p, vectors):
    kb = KnowledgeBase()
    idx, w = GRID.corners(p)
    for n, v in zip(idx, vectors):
        kb.control[n] = v
        kb.valid[n] = True
    kb.valid[idx[::3]] = False  # some corners without data
    r = kb.recall(p)
    ref = literal_corners(p)
    num = np.zeros(3)
    den = 0.0
    for n, v in zip(idx.tolist(), vectors):
        if kb.valid[n] and ref[n] > 0:
            num += ref[n] * np.array(v)
            den += ref[n]
    if den == 0:
        assert r is None
    else:
        assert np.allclose(r.control, num / den)


def test_relearning_follows_eq6_and_paper_rule():
    kb = KnowledgeBase()
    p = (100.0, 100.0, 100.0, 100.0)
    kb.learn(p, (0.0, 0.0, 0.0))
    idx, w = GRID.corners(p)
    c = np.array([10.0, 20.0, -30.0])
    # The recalled motion was close enough: the paper's rule leaves the base alone.
    kb.learn(p, c, recalled_was_close=True)
    assert np.allclose(kb.control[idx], 0.0)
    kb.learn(p, c, recalled_was_close=False)
    assert np.allclose(kb.control[idx], w[:, None] * c)  # C_old + w (C - C_old), C_old = 0
    assert kb.updates[idx].tolist() == [1 if x > 0 else 0 for x in w]
    always = KnowledgeBase(update_rule="always")
    always.learn(p, (0.0, 0.0, 0.0))
    always.learn(p, c, recalled_was_close=True)
    assert np.allclose(always.control[idx], w[:, None] * c)


def test_mixed_cell_initialises_empty_and_relearns_filled():
    kb = KnowledgeBase()
    kb.learn((60, 60, 60, 60), (1.0, 1.0, 1.0))  # fills the cell [0,64]^4
    p = (70, 60, 60, 60)  # the next cell along u1 shares 8 corners
    c = (3.0, 3.0, 3.0)
    idx, w = GRID.corners(p)
    before = kb.valid[idx].copy()
    kb.learn(p, c)
    assert before.sum() == 8
    assert np.allclose(kb.control[idx[~before]], c)
    assert np.allclose(kb.control[idx[before]], 1.0 + w[before, None] * 2.0)


def test_jacobian_is_stored_and_recalled():
    kb = KnowledgeBase()
    j = np.arange(12, dtype=float).reshape(4, 3)
    kb.learn((200, 200, 200, 200), (1, 2, 3), jacobian=j)
    r = kb.recall((210, 200, 220, 200))
    assert r.jacobian is not None and np.allclose(r.jacobian, j)


def test_stats_count_fill_and_updates():
    kb = KnowledgeBase()
    kb.learn((10, 10, 10, 10), (1, 1, 1))
    kb.learn((10, 10, 10, 10), (2, 2, 2))
    s = kb.stats()
    assert s["filled"] == 16 and s["grasps_learned"] == 2 and s["updates_total"] > 0
    assert s["fill_fraction"] == pytest.approx(16 / 6561)


def test_bad_control_vector_is_refused():
    kb = KnowledgeBase()
    with pytest.raises(ValueError):
        kb.learn((10, 10, 10, 10), (1, float("nan"), 1))
    with pytest.raises(ValueError):
        kb.learn((10, 10, 10, 10), (1, 2))
    assert kb.n_filled == 0


# -- persistence --------------------------------------------------------------------------
def filled_kb() -> KnowledgeBase:
    kb = KnowledgeBase()
    rng = np.random.default_rng(1)
    for _ in range(20):
        kb.learn(rng.uniform(0, 512, 4), rng.uniform(-50, 50, 3), jacobian=rng.normal(size=(4, 3)))
    return kb


def test_save_load_round_trip(tmp_path):
    kb = filled_kb()
    path = tmp_path / "kb.json"
    kb.save(path)
    back = KnowledgeBase.load(path)
    for name in ("control", "valid", "jacobian", "has_jacobian", "updates", "inits"):
        assert np.array_equal(getattr(back, name), getattr(kb, name)), name
    assert back.grid == kb.grid and back.n_events == kb.n_events
    assert list(tmp_path.iterdir()) == [path]  # no temporary left behind


@pytest.mark.parametrize(
    "damage",
    [
        lambda raw: raw[: len(raw) // 2],  # truncated
        lambda raw: raw[:-1] + bytes([raw[-1] ^ 0x01]),  # a flipped bit in the last record: checksum fails
        lambda raw: b'{"format": "something-else", "version": 1}',  # foreign JSON
        lambda raw: b"\x89PNG\r\n\x1a\n" + raw[:40],  # foreign binary
        lambda raw: raw[:8] + (99).to_bytes(4, "little") + raw[12:],  # future version
        lambda raw: b"",  # empty
    ],
    ids=["truncated", "edited", "foreign-json", "foreign-binary", "future-version", "empty"],
)
def test_damaged_files_are_refused_and_not_overwritten(tmp_path, damage):
    path = tmp_path / "kb.json"
    filled_kb().save(path)
    bad = damage(path.read_bytes())
    path.write_bytes(bad)
    with pytest.raises(KnowledgeBaseFileError, match="kb.json"):
        KnowledgeBase.load(path)
    with pytest.raises(KnowledgeBaseFileError):
        KnowledgeBase.open(path)
    with pytest.raises(KnowledgeBaseFileError):
        KnowledgeBase.open(path, lock=True)
    with pytest.raises(KnowledgeBaseFileError, match="not overwritten"):
        filled_kb().save(path)  # a save to a path it has not read replaces only a knowledge base
    assert path.read_bytes() == bad


def test_open_resumes_or_starts_empty(tmp_path):
    path = tmp_path / "kb.json"
    assert KnowledgeBase.open(path).n_filled == 0
    kb = filled_kb()
    kb.save(path)
    assert KnowledgeBase.open(path).n_filled == kb.n_filled
    with pytest.raises(KnowledgeBaseFileError):
        KnowledgeBase.open(path, Grid(32, (512, 512)))


def test_file_is_versioned_binary_with_a_json_header_and_no_pickle(tmp_path):
    path = tmp_path / "kb.json"
    filled_kb().save(path)
    raw = path.read_bytes()
    assert raw[:8] == b"\x89RVM2KB\n" and int.from_bytes(raw[8:12], "little") == 2
    header = json.loads(raw[1536:1536 + int.from_bytes(raw[12:16], "little")])
    assert header["format"] == "rvm2-knowledge-base" and header["version"] == 2 and header["n_points"] == 6561
    assert b"\x80\x04" not in raw[:64]  # not a pickle stream


def test_version_1_files_load_and_the_next_save_writes_version_2(tmp_path):
    kb = filled_kb()
    path = tmp_path / "kb.json"
    path.write_text(json.dumps(kb.to_dict()))
    back = KnowledgeBase.load(path)
    assert back.file.state.version == 1 and "version 1" in back.file.state.describe()
    for name in ("control", "valid", "jacobian", "has_jacobian", "updates", "inits"):
        assert np.array_equal(getattr(back, name), getattr(kb, name)), name
    with KnowledgeBase.open(path, lock=True) as writer:
        writer.learn((100, 100, 100, 100), (1.0, 2.0, 3.0))
        writer.save()
        assert path.read_bytes()[:4] == b"\x89RVM" and writer.file.last_write == "compact"
        writer.learn((300, 100, 100, 100), (1.0, 2.0, 3.0))
        writer.save()
        assert writer.file.last_write == "append"
    again = KnowledgeBase.load(path)
    assert again.n_events == kb.n_events + 2 and np.array_equal(again.control, writer.control)


def test_cli_kb_prints_statistics_and_refuses_a_corrupt_file(tmp_path, capsys):
    from tools.cli import main as rvm2

    path = tmp_path / "kb.json"
    filled_kb().save(path)
    assert rvm2(["kb", str(path)]) == 0
    out = capsys.readouterr().out
    assert "6561 support points" in out and "grasps learned: 20" in out
    assert "format version 2" in out and "journal records" in out
    bad = tmp_path / "bad.json"
    bad.write_bytes(path.read_bytes()[:500])
    assert rvm2(["kb", str(bad)]) == 3
    assert "bad.json is truncated" in capsys.readouterr().err
    bad.write_bytes(b'{"format": "other"}')
    assert rvm2(["kb", str(bad)]) == 3
    assert "not a knowledge-base file" in capsys.readouterr().err


# -- the vectorised code agrees with eqs. (1)-(6) written out literally --------------------
class LiteralBase:
    """Eqs. (1) and (3)-(6) and section 4.3, one support point at a time, as printed."""

    def __init__(self, g: float = 64.0, size: int = 512) -> None:
        self.g, self.n = g, int(size // g) + 1
        self.c: dict[int, np.ndarray] = {}

    def corners(self, p):
        cell = [min(int(x // self.g), self.n - 2) for x in p]
        for off in np.ndindex(2, 2, 2, 2):
            i, j, k, l = (c + o for c, o in zip(cell, off))
            ps = np.array([i, j, k, l], dtype=float) * self.g  # eq. (1)
            n = l + self.n * (k + self.n * (j + self.n * i))
            w = 1.0 - np.linalg.norm(np.asarray(p) - ps) / (2 * self.g)  # eq. (4), d_eMAX = 2g
            yield n, max(w, 0.0)

    def recall(self, p):
        pairs = [(self.c[n], w) for n, w in self.corners(p) if n in self.c and w > 0]
        if not pairs:
            return None
        return sum(w * c for c, w in pairs) / sum(w for _, w in pairs)  # eq. (5)

    def learn(self, p, control, relearn):
        control = np.asarray(control, dtype=float)
        for n, w in self.corners(p):
            if n not in self.c:
                self.c[n] = control.copy()  # 4.3
            elif relearn:
                self.c[n] = self.c[n] + w * (control - self.c[n])  # eq. (6)


@pytest.mark.parametrize("rule", ["paper", "always"])
def test_recall_and_learning_follow_the_printed_equations(rule):
    kb, ref = KnowledgeBase(update_rule=rule), LiteralBase()
    rng = np.random.default_rng(21)
    for i in range(300):
        p = rng.uniform(0, 512, 4) if i % 7 else np.array([512.0, 0.0, 256.0, 64.0])  # borders too
        c = rng.uniform(-60, 60, 3)
        close = bool(i % 5 == 0)
        kb.learn(p, c, recalled_was_close=close)
        ref.learn(p, c, relearn=rule == "always" or not close)
    assert kb.n_filled == len(ref.c)
    for n, c in ref.c.items():
        assert np.allclose(kb.control[n], c, atol=1e-9)
    for _ in range(500):
        q = rng.uniform(0, 512, 4)
        a, b = kb.recall(q), ref.recall(q)
        assert (a is None) == (b is None)
        if a is not None:
            assert np.allclose(a.control, b, atol=1e-9)
    assert kb.recall((600, 0, 0, 0)) is None and kb.learn((-1, 0, 0, 0), (1, 2, 3)) == 0


def test_a_loaded_or_forgotten_base_keeps_learning(tmp_path):
    kb = filled_kb()
    path = tmp_path / "kb.json"
    kb.save(path)
    back = KnowledgeBase.load(path)
    p = np.array([100.0, 100.0, 100.0, 100.0])
    back.learn(p, (1.0, 2.0, 3.0))
    assert np.allclose(back.recall(p).control, KnowledgeBase.from_dict(back.to_dict(), origin="x").recall(p).control)
    back.forget()
    assert back.n_filled == 0 and back.recall(p) is None
    back.learn(p, (4.0, 5.0, 6.0))
    assert np.allclose(back.recall(p).control, (4.0, 5.0, 6.0))
