"""``local-linear``: a topology-preserving map with a local linear map per node.

Source: H. Ritter, T. Martinetz and K. Schulten, "Topology-conserving maps for learning
visuo-motor-coordination", Neural Networks 2 (1989) 159-168, and their book "Neural
Computation and Self-Organizing Maps" (1992), ch. 11-12: a Kohonen lattice whose nodes
learn where in the two cameras' 4-D image space they sit (``w_r``), and, per node, the
output there and its local linear map (``theta_r``, ``A_r``), so that an input ``u``
gives ``theta_s + A_s (u - w_s)`` at the winning node ``s``. Trained online from the
same grasps as every other strategy: one lesson, one learning step.

Here the lattice is 2-D (``lattice``, default 8x8 = 64 nodes: objects on the table
fill a 2-D set of index points; RMS's arm reached through 3-D and used a 3-D lattice),
the output is ``y = (c, v)`` (control words and the goal's vertical, :mod:`._common`)
and the recall is the soft-max blend over nodes of Martinetz, Ritter and Schulten
(IEEE Trans. Neural Networks 1, 1990) rather than the winner alone.

**What it stores.** Per node: ``w_r`` (4), ``theta_r`` (7), ``A_r`` (7x4), the servo's
Jacobian (4x3, for the recall) and a count: 52 numbers, 416 bytes a node, 26.6 KB for
64 nodes, whatever the number of grasps.

**Learning** (RMS's rules with the servo's result as the target): the winner ``s``
and its lattice neighbours (``h_rs = exp(-|r - s|^2 / 2 sigma^2)``) move toward the
input, ``dw_r = eps h_rs (u - w_r)``, each carrying its output along its own map
(``theta_r += A_r dw_r``, so that a move does not by itself change what the node
says about the input space); their outputs and maps by the error-correction
rule ``d theta_r = eps' h_rs (y - theta_r - A_r (u - w_r))`` and
``dA_r = eps' h_rs (y - theta_r - A_r (u - w_r)) (u - w_r)^T / |u - w_r|^2``. ``eps``,
``eps'`` and ``sigma`` fall geometrically over the first ``anneal`` lessons and then
stay (so that the map keeps adapting). The lattice starts as a flat sheet, ``spacing``
px a step, through the first lesson along the images' two common directions (both
cameras' u, both cameras' v); its first ``nodes`` lessons each also pull the nearest
untaught node onto themselves, so the sheet is spread over the data from the start.

**Its name.** It was ``llm`` (for local linear maps) until that read as a language
model; ``llm`` is still accepted wherever a strategy is named (with a logged note), and
its memory files are read (the next save names the new strategy).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..memory import N_CONTROL, N_IMAGE, Recall, Recalled
from ._common import N_OUT, FileMemory, RateLimit, Reading, as_point, check_arrays, slope_prior

_NODE_FIELDS: dict[str, tuple[int, ...]] = {"w": (N_IMAGE,), "theta": (N_OUT,), "a": (N_OUT, N_IMAGE),
                                            "jacobian": (N_IMAGE, N_CONTROL), "count": ()}


class LocalLinearMemory(FileMemory):
    """Ritter, Martinetz and Schulten's local linear maps on a self-organizing lattice."""

    name = "local-linear"
    #: It was ``llm`` (local linear maps), which reads as a language model.
    former_names = ("llm",)
    source = ("Ritter, Martinetz and Schulten, Neural Networks 2 (1989) 159-168: topology-conserving maps with "
              "a local linear map per node for visuo-motor coordination with two cameras")

    def __init__(self, image_size: tuple[int, int] = (512, 512), *, lattice: tuple[int, int] = (8, 8), spacing_px: float = 40.0,
                 eps: tuple[float, float] = (0.7, 0.1), eps_out: tuple[float, float] = (0.9, 0.5),
                 sigma: tuple[float, float] = (2.5, 0.6), anneal: int = 150, blend_px: float = 30.0,
                 **lesson_options: float) -> None:
        super().__init__(**lesson_options)
        self.lattice = (int(lattice[0]), int(lattice[1]))
        if min(self.lattice) < 2:
            raise ValueError("a lattice needs at least 2x2 nodes")
        self.spacing, self.eps, self.eps_out, self.sigma = float(spacing_px), tuple(eps), tuple(eps_out), tuple(sigma)
        self.anneal, self.blend_px = int(anneal), float(blend_px)
        ij = np.array([(i, j) for i in range(self.lattice[0]) for j in range(self.lattice[1])], dtype=float)
        self.grid = ij  # lattice coordinates of each node
        self.limit = RateLimit()
        self.forget()

    @property
    def n_nodes(self) -> int:
        return len(self.grid)

    def forget(self) -> None:
        super().forget()  # the descents every memory keeps (kb.memory)
        n = self.n_nodes
        self.nodes = {k: np.zeros((n, *s), dtype=np.int64 if k == "count" else float) for k, s in _NODE_FIELDS.items()}
        self.lessons = 0
        self.limit.clear()

    # -- file ------------------------------------------------------------------------------
    def _state(self) -> tuple[dict, dict[str, np.ndarray]]:
        return {"lessons": self.lessons, "lattice": list(self.lattice)}, {**self.nodes, **self.limit.arrays()}

    def _restore(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        if list(meta["lattice"]) != list(self.lattice):
            raise ValueError(f"a lattice of {meta['lattice']} nodes, not {list(self.lattice)}")
        check_arrays(arrays, {k: (self.n_nodes, *s) for k, s in _NODE_FIELDS.items()})
        self.nodes = {k: arrays[k] for k in _NODE_FIELDS}
        self.lessons = int(meta["lessons"])
        self.limit.restore(arrays)

    def stats(self) -> dict[str, Any]:
        return {"items": int((self.nodes["count"] > 0).sum()) if self.lessons else 0, "nodes": self.n_nodes,
                "memory_bytes": self.memory_bytes(), "lessons": self.lessons}

    # -- the map -----------------------------------------------------------------------------
    def _rates(self) -> tuple[float, float, float]:
        t = min(self.lessons / max(self.anneal, 1), 1.0)
        return tuple(float(a * (b / a) ** t) for a, b in (self.eps, self.eps_out, self.sigma))  # type: ignore[return-value]

    def _start(self, u: np.ndarray, y: np.ndarray, jac: np.ndarray | None) -> None:
        """The lattice as a flat sheet through the first lesson."""
        e1 = np.array([1.0, 0.0, 1.0, 0.0]) / np.sqrt(2.0)
        e2 = np.array([0.0, 1.0, 0.0, 1.0]) / np.sqrt(2.0)
        c = (np.array(self.lattice, dtype=float) - 1.0) / 2.0
        nd = self.nodes
        nd["w"][:] = u + self.spacing * ((self.grid[:, :1] - c[0]) * e1 + (self.grid[:, 1:] - c[1]) * e2)
        slope = slope_prior(jac)
        nd["theta"][:] = y + (nd["w"] - u) @ slope.T
        nd["a"][:] = slope
        if jac is not None:
            nd["jacobian"][:] = jac

    def recall(self, target: Sequence[float]) -> Recalled | None:
        u = as_point(target)
        if u is None or self.lessons == 0:
            return None
        nd = self.nodes
        d = np.linalg.norm(nd["w"] - u, axis=1)
        g = np.exp(-0.5 * ((d - d.min()) / self.blend_px) ** 2) * (nd["count"] > 0)
        if g.sum() <= 0:
            g = (d == d.min()).astype(float)
        g /= g.sum()
        outs = nd["theta"] + np.einsum("kij,kj->ki", nd["a"], u - nd["w"])
        y = g @ outs
        jac = np.tensordot(g, nd["jacobian"], axes=1)
        return Recall(self.limit.clip(u, y[:N_CONTROL]), jac, y[N_CONTROL:], winner=int(np.argmin(d)))

    def _learn(self, lesson: Reading) -> int:
        u, y = lesson.target, lesson.y
        nd = self.nodes
        if self.lessons == 0:
            self._start(u, y, lesson.jacobian)
        eps, eps_out, sigma = self._rates()
        d = np.linalg.norm(nd["w"] - u, axis=1)
        s = int(np.argmin(d))
        if self.lessons < self.n_nodes:  # spread the sheet: the nearest untaught node comes onto the lesson
            fresh = np.flatnonzero(nd["count"] == 0)
            if fresh.size and self.lessons:
                s = int(fresh[np.argmin(d[fresh])])
                nd["w"][s] = u
        h = np.exp(-0.5 * np.sum((self.grid - self.grid[s]) ** 2, axis=1) / sigma**2) * lesson.weight(self.close_trust)
        dw = (eps * h)[:, None] * (u - nd["w"])
        nd["theta"] += np.einsum("kij,kj->ki", nd["a"], dw)  # a node's output moves with it along its map
        nd["w"] += dw
        cols = slice(None) if lesson.vertical is not None else slice(0, N_CONTROL)
        off = u - nd["w"]
        miss = (y - nd["theta"] - np.einsum("kij,kj->ki", nd["a"], off))[:, cols]
        nd["theta"][:, cols] += (eps_out * h)[:, None] * miss
        norm = np.maximum(np.sum(off**2, axis=1), 1.0)
        nd["a"][:, cols, :] += (eps_out * h / norm)[:, None, None] * np.einsum("ki,kj->kij", miss, off)
        if lesson.jacobian is not None:
            nd["jacobian"] += (eps_out * h)[:, None, None] * (lesson.jacobian - nd["jacobian"])
        nd["count"][h > 0.1] += 1
        self.limit.learn(u, lesson.control)
        self.lessons += 1
        return int((h > 0.1).sum())
