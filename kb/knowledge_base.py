"""The 4-D knowledge base of the paper (section 3 and 4): support points on a regular
grid over the combined image space of both cameras, holding joint control words.

* Grid (eq. 1): support point ``n = l + N(k + N(j + N*i))`` at ``(g*i, g*j, g*k, g*l)``
  for a grid constant ``g`` (64 px) over 512x512 images, so N = 9 and 9^4 = 6,561 points.
* Recall (4.1, eqs. 3-5): the 16 corners of the grid cell that holds the target P,
  weights ``w = 1 - d(P, P_S) / d_max`` with ``d_max = 2g`` (128 px, the cell's long
  diagonal), the weighted mean of the corners that hold data.
* Relearning (4.2, eq. 6): ``C_new = C_old + w * (C - C_old)`` for the corners that
  hold data, when the recalled motion alone did not reach the target.
* Initialisation (4.3): corners without data take the control-word vector that finally
  reached the target.

The stored vector is ``(C0', C1, C2)``: the waist increment from the azimuth at which
the target was seen, and the absolute shoulder and elbow angles (degrees). Beside it a
support point may hold a 4x3 image Jacobian of the gripper-minus-target difference with
respect to those three control words (an extension the paper's section 3.1 proposes:
"if the derivatives ... are recorded in the knowledge base ... the target may be
directly approached"), blended with the same weights.

Everything here is pure computation on arrays except :meth:`KnowledgeBase.save`,
:meth:`KnowledgeBase.load` and :meth:`KnowledgeBase.open`, whose file format lives in
:mod:`kb.storage`: a checksummed snapshot and journal in one file, one small appended
record per save, one writer at a time (an advisory lock), no pickle. About 500 lines:
the grid, its recall, its relearning and its file round trip are one object's state.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import product
from pathlib import Path

import numpy as np

from . import storage
from .errors import KnowledgeBaseFileError
from .errors import KnowledgeBaseLockedError as KnowledgeBaseLockedError  # re-exported
from .filelock import WriterLock

log = logging.getLogger(__name__)

#: The paper's grid constant and image size (section 3.2).
PAPER_GRID_CONSTANT_PX = 64.0
PAPER_IMAGE_SIZE_PX = (512, 512)
#: Control words per support point: C0' (waist increment), C1 (shoulder), C2 (elbow).
N_CONTROL = 3
#: Dimensions of the image space: (u1, v1, u2, v2).
N_IMAGE = 4
FILE_FORMAT = storage.FORMAT
FILE_VERSION = storage.VERSION
#: When to apply the relearning of eq. 6: the paper's rule, or after every grasp.
UPDATE_RULES = ("paper", "always")
#: The 16 corner offsets of a 4-D grid cell (0/1 per axis).
_CORNER_OFFSETS = np.array(list(product((0, 1), repeat=N_IMAGE)))
_CORNER_F = _CORNER_OFFSETS.astype(float)
_CORNER_SQ = (_CORNER_F**2).sum(axis=1)  # |o|^2 of each corner offset
#: The arrays of a base file: (attribute, little-endian dtype, shape per support point).
FILE_FIELDS: storage.Schema = (
    ("control", "<f8", (N_CONTROL,)),
    ("valid", "|u1", ()),
    ("anchor", "<f8", (N_IMAGE,)),
    ("jacobian", "<f8", (N_IMAGE, N_CONTROL)),
    ("has_jacobian", "|u1", ()),
    ("vertical", "<f8", (N_IMAGE,)),
    ("has_vertical", "|u1", ()),
    ("updates", "<i8", ()),
    ("inits", "<i8", ()),
)


@dataclass(frozen=True)
class Grid:
    """The regular grid of support points over the 4-D image space."""

    grid_constant: float = PAPER_GRID_CONSTANT_PX
    image_size: tuple[int, int] = PAPER_IMAGE_SIZE_PX  # (width, height) of each camera

    def __post_init__(self) -> None:
        if self.grid_constant <= 0:
            raise ValueError("the grid constant must be positive")
        for extent in self.image_size:
            if extent <= 0 or abs(extent / self.grid_constant - round(extent / self.grid_constant)) > 1e-9:
                raise ValueError(f"image size {self.image_size} is not a multiple of the grid constant {self.grid_constant}")

    @functools.cached_property
    def extent(self) -> np.ndarray:
        """Upper bound of each image coordinate (u1, v1, u2, v2)."""
        w, h = self.image_size
        return np.array([w, h, w, h], dtype=float)

    @functools.cached_property
    def shape(self) -> tuple[int, int, int, int]:
        """Support points per axis: 9 per axis for the paper's 512 px / 64 px."""
        return tuple(int(round(e / self.grid_constant)) + 1 for e in self.extent)  # type: ignore[return-value]

    @functools.cached_property
    def size(self) -> int:
        """Number of support points (6,561 for the paper's grid)."""
        return int(np.prod(self.shape))

    @property
    def d_max(self) -> float:
        """The maximal distance between two corners of a cell: twice the grid constant in 4-D."""
        return 2.0 * self.grid_constant

    def index(self, i: int, j: int, k: int, l: int) -> int:
        """Eq. (1): n = l + N3(k + N2(j + N1*i)) (all N = 9 in the paper)."""
        _, n1, n2, n3 = self.shape
        return l + n3 * (k + n2 * (j + n1 * i))

    def coordinates(self, n: int) -> np.ndarray:
        """The image-space point (u1, v1, u2, v2) of support point ``n``."""
        ijkl = np.unravel_index(n, self.shape)
        return np.array(ijkl, dtype=float) * self.grid_constant

    def contains(self, point: Sequence[float]) -> bool:
        p = np.asarray(point, dtype=float)
        return bool(p.shape == (N_IMAGE,) and np.all(np.isfinite(p)) and np.all(p >= 0.0) and np.all(p <= self.extent))

    def cell(self, point: Sequence[float]) -> tuple[int, tuple[float, float, float, float]] | None:
        """(flat index of the cell's lowest corner, position inside the cell in units of
        the grid constant), or None outside the grid. A point on the upper border belongs
        to the last cell. Plain Python: it runs once per recall and per update, where
        numpy's per-call overhead on 4 numbers would dominate."""
        try:
            p = [float(x) for x in point]
        except (TypeError, ValueError):
            return None
        if len(p) != N_IMAGE:
            return None
        g = self.grid_constant
        base = 0
        frac = []
        for x, ext, n in zip(p, self.extent_tuple, self.shape):
            if not (0.0 <= x <= ext):  # also False for NaN
                return None
            c = min(int(x // g), n - 2)
            base = base * n + c
            frac.append(x / g - c)
        return base, tuple(frac)  # type: ignore[return-value]

    def cell_weights(self, frac: Sequence[float]) -> np.ndarray:
        """Eq. (4) for the 16 corners of a cell, from the position inside it (one matrix
        product: |f - o|^2 = |f|^2 - 2 o.f + |o|^2)."""
        f = np.array(frac)
        d2 = _CORNER_SQ - 2.0 * (_CORNER_F @ f) + float(f @ f)
        w = 1.0 - (self.grid_constant / self.d_max) * np.sqrt(np.abs(d2))
        return np.maximum(w, 0.0, out=w)

    def corners(self, point: Sequence[float]) -> tuple[np.ndarray, np.ndarray] | None:
        """The 16 corners of the cell holding ``point`` and their eq. (4) weights, as
        arrays (indices, weights); None if the point lies outside the grid."""
        cell = self.cell(point)
        if cell is None:
            return None
        base, frac = cell
        return base + self.corner_index_offsets, self.cell_weights(frac)

    @functools.cached_property
    def extent_tuple(self) -> tuple[float, float, float, float]:
        return tuple(float(e) for e in self.extent)  # type: ignore[return-value]

    @functools.cached_property
    def corner_index_offsets(self) -> np.ndarray:
        """Flat-index offsets of the 16 corners from a cell's lowest corner (eq. 1 strides)."""
        return np.ravel_multi_index(_CORNER_OFFSETS.T, self.shape).astype(np.int64)


class Recall:
    """The result of a recall: the control words and where they came from.

    The corners' indices, weights and use, and the recalled Jacobian and vertical image
    velocity (blended from the same corners with the same weights), are computed when
    first asked for: most callers want only the control words.
    """

    def __init__(self, kb: KnowledgeBase, control: np.ndarray, base: int, weights: np.ndarray, valid: np.ndarray) -> None:
        self.control = control  # (C0', C1, C2)
        self._base, self._valid = base, valid
        self.weights = weights  # eq. (4) of the 16 corners
        self._kb = kb

    @functools.cached_property
    def indices(self) -> np.ndarray:
        """The 16 corners (flat indices, eq. 1)."""
        return self._base + self._kb.grid.corner_index_offsets

    @functools.cached_property
    def used(self) -> np.ndarray:
        """Per corner: held data and contributed."""
        return np.asarray(self._valid, dtype=bool) & (self.weights > 0.0)

    @functools.cached_property
    def jacobian(self) -> np.ndarray | None:
        """4x3 image Jacobian, if any contributing corner holds one."""
        kb = self._kb
        return kb._blend(kb.jacobian, kb.has_jacobian, self.indices, self.weights, self.used)

    @functools.cached_property
    def vertical(self) -> np.ndarray | None:
        """Image velocity of a vertical tool motion (4), if any contributing corner holds one."""
        kb = self._kb
        return kb._blend(kb.vertical, kb.has_vertical, self.indices, self.weights, self.used)

    @property
    def n_used(self) -> int:
        return int(self.used.sum())


class KnowledgeBase:
    """Support points with control words, their optional Jacobians and statistics."""

    def __init__(self, grid: Grid | None = None, *, update_rule: str = "paper") -> None:
        if update_rule not in UPDATE_RULES:
            raise ValueError(f"update rule {update_rule!r} is not one of {UPDATE_RULES}")
        self.grid = grid or Grid()
        self.update_rule = update_rule
        n = self.grid.size
        # Control words and anchors side by side, so that one learning step reads and
        # writes the 16 corners once; ``control`` and ``anchor`` are views of it.
        self._rows = np.zeros((n, N_CONTROL + N_IMAGE))
        self.control = self._rows[:, :N_CONTROL]
        self.valid = np.zeros(n, dtype=bool)
        #: The image point each support point's control words belong to: the target of
        #: 4.3's initialisation, then blended toward each relearned target with eq. (6)'s
        #: weights. Used by :meth:`recall_directed`.
        self.anchor = self._rows[:, N_CONTROL:]
        self.jacobian = np.zeros((n, N_IMAGE, N_CONTROL))
        self.has_jacobian = np.zeros(n, dtype=bool)
        #: The measured image velocity of a vertical tool motion at the support point
        #: (px per mm, both cameras): what the grasp controller's approach goal needs.
        self.vertical = np.zeros((n, N_IMAGE))
        self.has_vertical = np.zeros(n, dtype=bool)
        # Per support point: eq. (6) updates and 4.3 initialisations (views of one array,
        # so a learning step counts both with one read and one write).
        self._counts = np.zeros((n, 2), dtype=np.int64)
        self.updates = self._counts[:, 0]
        self.inits = self._counts[:, 1]
        self.n_events = 0  # grasps recorded with :meth:`learn`
        self._file: storage.BaseFile | None = None  # the file it was read from or saved to

    # -- recall (4.1) -----------------------------------------------------------------
    def recall(self, target: Sequence[float]) -> Recall | None:
        """Eqs. (3)-(5): interpolated control words for target point P, or None.

        None when P lies outside the grid or no corner of its cell holds data (or only
        corners of zero weight do): the caller then falls back to trial and error.
        """
        cell = self.grid.cell(target)
        if cell is None:
            return None
        base, frac = cell
        idx = base + self.grid.corner_index_offsets
        valid = self.valid[idx]
        if not valid.any():
            return None
        w = self.grid.cell_weights(frac)  # eq. (4)
        wu = np.where(valid, w, 0.0)
        den = float(wu.sum())
        if den <= 0.0:
            return None
        control = (wu @ self.control[idx]) / den  # eq. (5)
        return Recall(self, control, base, w, valid)

    @staticmethod
    def _blend(values: np.ndarray, present: np.ndarray, idx: np.ndarray, w: np.ndarray, used: np.ndarray) -> np.ndarray | None:
        sel = used & present[idx]
        if not sel.any():
            return None
        ws = w[sel]
        flat = values[idx[sel]].reshape(ws.size, -1)
        return (ws @ flat).reshape(values.shape[1:]) / ws.sum()

    def recall_directed(self, target: Sequence[float]) -> Recall | None:
        """Eq. (5) over control words first carried to P by each corner's Jacobian.

        Section 3.1's alternative: "if the derivatives ... are recorded in the knowledge
        base ... the target may be directly approached". Each corner's vector is moved
        by ``J+ (P - anchor)``, the first-order change of the control words between the
        image point it belongs to and P, before the weighted mean of eq. (5). Corners
        without a Jacobian contribute their plain vector. None where :meth:`recall` is.
        """
        base = self.recall(target)
        if base is None:
            return None
        p = np.asarray(target, dtype=float)
        idx, w, used = base.indices, base.weights, base.used
        vectors = self.control[idx].copy()
        ks = np.flatnonzero(used & self.has_jacobian[idx])
        if ks.size:
            n = idx[ks]
            pinvs = np.linalg.pinv(self.jacobian[n])  # (k, 3, 4), one stacked call
            vectors[ks] += np.einsum("kij,kj->ki", pinvs, p - self.anchor[n])
        wu = w[used]
        control = (wu[:, None] * vectors[used]).sum(axis=0) / wu.sum()
        return Recall(self, control, base._base, base.weights, base._valid)

    # -- learning (4.2, 4.3) -------------------------------------------------------------
    def learn(
        self,
        target: Sequence[float],
        control: Sequence[float],
        *,
        recalled_was_close: bool = False,
        jacobian: np.ndarray | None = None,
        vertical: np.ndarray | None = None,
    ) -> int:
        """Record that ``control`` brought the gripper to ``target``; the points changed.

        Corners without data are initialised with ``control`` (4.3). Corners with data
        are relearned with eq. (6) unless the recalled motion alone was already close
        enough (``recalled_was_close``) and the update rule is the paper's.
        """
        try:
            c = [float(x) for x in control]
        except (TypeError, ValueError):
            c = []
        if len(c) != N_CONTROL or not all(map(math.isfinite, c)):
            raise ValueError(f"a control-word vector needs {N_CONTROL} finite values, got {control!r}")
        cell = self.grid.cell(target)
        if cell is None:
            log.debug("target %s is outside the grid: nothing learned", target)
            return 0
        base, frac = cell
        relearn = self.update_rule == "always" or not recalled_was_close
        idx = base + self.grid.corner_index_offsets
        w = self.grid.cell_weights(frac)  # eq. (4)
        valid = self.valid[idx]
        # One step for both rules: eq. (6) with weight w where a corner holds data (or 0
        # if it is not to be relearned), 4.3's initialisation (weight 1) where it does not.
        coef = np.where(valid, w if relearn else 0.0, 1.0)
        rows = self._rows[idx]
        rows += coef[:, None] * (np.array(c + [float(x) for x in target]) - rows)
        self._rows[idx] = rows
        self.valid[idx] = True
        counts = np.empty((idx.size, 2), dtype=np.int64)
        counts[:, 0] = valid & (coef > 0.0)  # relearned by eq. (6)
        counts[:, 1] = ~valid  # initialised by 4.3
        self._counts[idx] += counts
        changed = int(counts.sum())
        self._learn_extra(self.jacobian, self.has_jacobian, idx, w, jacobian, (N_IMAGE, N_CONTROL))
        self._learn_extra(self.vertical, self.has_vertical, idx, w, vertical, (N_IMAGE,))
        self.n_events += 1
        return changed

    @staticmethod
    def _learn_extra(values: np.ndarray, present: np.ndarray, idx: np.ndarray, w: np.ndarray, new: np.ndarray | None, shape: tuple[int, ...]) -> None:
        """4.3 and eq. (6) for a per-support-point extra (Jacobian, vertical velocity)."""
        if new is None:
            return
        x = np.asarray(new, dtype=float)
        if x.shape != shape or not np.all(np.isfinite(x)):
            return
        fresh = ~present[idx]
        values[idx[fresh]] = x
        present[idx[fresh]] = True
        blend = ~fresh & (w > 0.0)
        old = values[idx[blend]]
        wb = w[blend].reshape((-1,) + (1,) * len(shape))
        values[idx[blend]] = old + wb * (x - old)

    def forget(self) -> None:
        """Discard everything (the paper's 'complete restart with an empty base'); a file it
        is the writer of stays its file (the next save writes the empty base)."""
        file = self._file
        self.__init__(self.grid, update_rule=self.update_rule)  # type: ignore[misc]
        self._file = file

    # -- statistics -----------------------------------------------------------------
    @property
    def nbytes(self) -> int:
        """Bytes of the arrays the base holds: every support point's control words, anchor,
        Jacobian, vertical, flags and counts (filled or not: the grid is allocated whole)."""
        return int(sum(a.nbytes for a in (self._rows, self.valid, self.jacobian, self.has_jacobian,
                                          self.vertical, self.has_vertical, self._counts)))

    @property
    def n_filled(self) -> int:
        """Support points that hold data."""
        return int(self.valid.sum())

    def stats(self) -> dict:
        """Fill and update counts, for reports and plots."""
        filled = self.valid
        return {
            "support_points": self.grid.size,
            "filled": int(filled.sum()),
            "fill_fraction": float(filled.mean()),
            "with_jacobian": int(self.has_jacobian.sum()),
            "with_vertical": int(self.has_vertical.sum()),
            "updates_total": int(self.updates.sum()),
            "updates_max": int(self.updates.max(initial=0)),
            "updates_mean_filled": float(self.updates[filled].mean()) if filled.any() else 0.0,
            "grasps_learned": self.n_events,
        }

    # -- persistence (the format: kb/storage.py) ---------------------------------------
    def _arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name, _, _ in FILE_FIELDS}

    def _meta(self) -> dict:
        g = self.grid
        return {"grid_constant": g.grid_constant, "image_size": tuple(g.image_size), "n_points": g.size,
                "update_rule": self.update_rule, "n_events": self.n_events}

    def to_dict(self) -> dict:
        """A JSON-able dict of file format version 1 (arrays as base64 little-endian bytes, sha256)."""
        return storage.encode_v1(self._meta(), self._arrays(), FILE_FIELDS)

    @classmethod
    def from_dict(cls, doc: dict, *, origin: str = "<dict>") -> KnowledgeBase:
        """Inverse of :meth:`to_dict`; :class:`KnowledgeBaseFileError` on anything wrong."""
        meta, arrays = storage.decode_v1(doc, origin, FILE_FIELDS, _grid_points)
        return cls._build(meta, arrays, origin)

    @classmethod
    def _build(cls, meta: dict, arrays: dict[str, np.ndarray], origin: str) -> KnowledgeBase:
        try:
            kb = cls(Grid(float(meta["grid_constant"]), meta["image_size"]), update_rule=meta["update_rule"])
        except ValueError as exc:
            raise KnowledgeBaseFileError(f"{origin} is malformed: {exc}") from exc
        kb.n_events = int(meta["n_events"])
        for name, values in arrays.items():
            getattr(kb, name)[...] = values  # in place: control and anchor are views
        return kb

    @property
    def file(self) -> storage.BaseFile | None:
        """The file this base was read from or saved to (its state, its writer's lock), if any."""
        return self._file

    def save(self, path: str | Path | None = None) -> None:
        """Save to ``path`` (default: the file it was opened from or last saved to).

        To that file, a save appends one record of the support points that changed (about
        1 ms); to another path, it writes a whole new file atomically, replacing only a
        knowledge base. Either way the previous state stays readable if the process dies
        mid-save; once it returns, a crash of the process loses nothing and a power cut at
        most this save (its commit is flushed by the next save or :meth:`close`). Without the writer's lock (see
        :meth:`open`) the save takes it for its own duration and refuses
        (:class:`KnowledgeBaseLockedError`) if another writer holds it or has changed
        the file since it was read.
        """
        f = self._file
        if path is None:
            if f is None:
                raise ValueError("this knowledge base has no file yet: save(path)")
            path = f.path
        if f is None or not f.same_path(path):
            f = storage.BaseFile(path, FILE_FIELDS, _grid_points, known=False)
            if self._file is None or self._file.lock is None:
                self._file = f  # the base's file from now on (a writer keeps its own)
        f.write(self._meta(), self._arrays())

    @classmethod
    def load(cls, path: str | Path) -> KnowledgeBase:
        """Read a file written by :meth:`save` (format version 1 or 2); refuses anything else,
        changing nothing. Takes no lock: a writer may be appending meanwhile."""
        path = Path(path)
        got = storage.read_file(path, FILE_FIELDS, _grid_points)
        kb = cls._build(got.meta, got.arrays, str(path))
        kb._file = storage.BaseFile(path, FILE_FIELDS, _grid_points, got.state, shadow=kb._arrays())
        return kb

    @classmethod
    def open(cls, path: str | Path, grid: Grid | None = None, *, update_rule: str = "paper",
             lock: bool = False) -> KnowledgeBase:
        """Resume from ``path`` if it exists (its grid must match ``grid``), else start empty.

        ``lock=True`` (whoever learns into the base) takes the writer's lock first and
        holds it until :meth:`close`, the end of a ``with`` block, or the process's end;
        :class:`KnowledgeBaseLockedError`, naming the holder's pid, if another writer has it.
        """
        if update_rule not in UPDATE_RULES:
            raise ValueError(f"update rule {update_rule!r} is not one of {UPDATE_RULES}")
        path = Path(path)
        held = WriterLock(path).acquire() if lock else None
        try:
            if path.exists():
                kb = cls.load(path)
                if grid is not None and kb.grid != grid:
                    raise KnowledgeBaseFileError(f"{path} holds a grid {kb.grid} but {grid} was asked for")
                kb.update_rule = update_rule
            else:
                kb = cls(grid, update_rule=update_rule)
                kb._file = storage.BaseFile(path, FILE_FIELDS, _grid_points, None)
        except BaseException:
            if held is not None:
                held.release()
            raise
        kb._file.lock = held  # type: ignore[union-attr]
        return kb

    def close(self) -> None:
        """Stop being the file's writer (release the lock); saving later takes it again."""
        if self._file is not None:
            self._file.close()

    def __enter__(self) -> KnowledgeBase:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _grid_points(grid_constant: float, image_size: tuple[int, int]) -> int:
    """Support points of a file's grid (ValueError for an invalid one): for :mod:`kb.storage`."""
    return Grid(grid_constant, image_size).size

