"""Neighbour pairs within a cutoff radius: dense for small swarms, a Verlet list for large ones.

Every law term is computed from one undirected pair list ``(i, j, diff = p_i - p_j, d)``.
For large N the pair list is built with ``cKDTree.query_pairs`` at ``cutoff + skin`` and
reused across ticks until some vehicle has moved more than ``skin / 2`` since the build
(then no pair can have crossed the cutoff unseen), so most ticks only re-measure the
cached candidates instead of searching again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass
class Pairs:
    """Undirected pairs (i < j) closer than the cutoff, with ``diff = p[i] - p[j]``."""

    i: IntArray
    j: IntArray
    diff: Array  # (M, 3)
    d: Array  # (M,)

    def __len__(self) -> int:
        return int(self.i.shape[0])


def _measure(p: Array, ci: IntArray, cj: IntArray, cutoff: float) -> Pairs:
    diff = p[ci] - p[cj]
    d2 = np.einsum("ij,ij->i", diff, diff)
    keep = d2 < cutoff * cutoff
    return Pairs(ci[keep], cj[keep], diff[keep], np.sqrt(d2[keep]))


def dense_pairs(p: Array, cutoff: float, block: int = 512) -> Pairs:
    """All pairs below ``cutoff`` by brute force, in row blocks to bound memory."""
    n = p.shape[0]
    out_i: list[IntArray] = []
    out_j: list[IntArray] = []
    c2 = cutoff * cutoff
    for start in range(0, n, block):
        stop = min(n, start + block)
        sub = p[start:stop]
        d2 = ((sub[:, None, :] - p[None, :, :]) ** 2).sum(axis=2)
        rows, cols = np.nonzero(d2 < c2)
        rows = rows + start
        upper = cols > rows
        out_i.append(rows[upper])
        out_j.append(cols[upper])
    ci = np.concatenate(out_i) if out_i else np.zeros(0, np.intp)
    cj = np.concatenate(out_j) if out_j else np.zeros(0, np.intp)
    return _measure(p, ci.astype(np.intp), cj.astype(np.intp), cutoff)


class NeighborSearch:
    """Stateful pair finder; ``mode`` is 'auto' (by N), 'dense' or 'kdtree'."""

    def __init__(self, cutoff: float, skin: float, threshold: int, mode: str = "auto") -> None:
        if mode not in ("auto", "dense", "kdtree"):
            raise ValueError(f"unknown neighbour search mode {mode!r}")
        self.cutoff = float(cutoff)
        self.skin = float(skin)
        self.threshold = int(threshold)
        self.mode = mode
        self._ref: Array | None = None
        self._ci: IntArray = np.zeros(0, np.intp)
        self._cj: IntArray = np.zeros(0, np.intp)
        self.rebuilds = 0

    def pairs(self, p: Array) -> Pairs:
        """Pairs of rows of ``p`` (N, 3) closer than the cutoff. Rows must be finite."""
        n = p.shape[0]
        use_tree = self.mode == "kdtree" or (self.mode == "auto" and n > self.threshold)
        if not use_tree:
            return dense_pairs(p, self.cutoff)
        ref = self._ref
        if ref is None or ref.shape != p.shape:
            self._rebuild(p)
        else:
            moved2 = np.einsum("ij,ij->i", p - ref, p - ref).max(initial=0.0)
            if 4.0 * moved2 > self.skin * self.skin:
                self._rebuild(p)
        return _measure(p, self._ci, self._cj, self.cutoff)

    def _rebuild(self, p: Array) -> None:
        tree = cKDTree(p, balanced_tree=False, compact_nodes=False)
        cand = tree.query_pairs(self.cutoff + self.skin, output_type="ndarray")
        self._ci = np.ascontiguousarray(cand[:, 0], dtype=np.intp)
        self._cj = np.ascontiguousarray(cand[:, 1], dtype=np.intp)
        self._ref = p.copy()
        self.rebuilds += 1
