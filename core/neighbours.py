"""One spatial index for every stage: a uniform grid over sorted cell keys (numpy only).

Queries gather the candidates of the cells around each query point as flat arrays, so a
chunk of queries is answered with a handful of vectorised numpy calls and no Python loop
per point. Results come back as CSR arrays (ptr, idx), which keeps memory linear in N.
"""

from __future__ import annotations

import numpy as np

_CHUNK = 4096  # queries per vectorised batch: bounds the temporary candidate arrays


class Grid:
    """Points bucketed into cubic cells of side `cell`."""

    def __init__(self, points: np.ndarray, cell: float):
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.cell = float(cell)
        self.origin = self.points.min(axis=0) - self.cell
        ijk = self._cell_of(self.points)
        self.dims = ijk.max(axis=0) + 2
        keys = self._key(ijk)
        self.order = np.argsort(keys, kind="stable")
        sorted_keys = keys[self.order]
        self.keys, self.starts, self.counts = np.unique(
            sorted_keys, return_index=True, return_counts=True
        )
        self._coarser: dict[int, Grid] = {}

    def _for_radius(self, radius: float) -> Grid:
        """This grid, or a coarser one over the same points when a query would scan many
        (mostly empty) cells: indices stay valid since the points are the same."""
        factor = 1
        while radius / (self.cell * factor) > 2.0:
            factor *= 2
        if factor == 1:
            return self
        if factor not in self._coarser:
            self._coarser[factor] = Grid(self.points, self.cell * factor)
        return self._coarser[factor]

    def _cell_of(self, p: np.ndarray) -> np.ndarray:
        return np.floor((p - self.origin) / self.cell).astype(np.int64)

    def _key(self, ijk: np.ndarray) -> np.ndarray:
        d = self.dims
        return (ijk[..., 0] * d[1] + ijk[..., 1]) * d[2] + ijk[..., 2]

    def _candidates(self, q: np.ndarray, reach: int) -> tuple[np.ndarray, np.ndarray]:
        """Flat (query row, point index) pairs for every point in the cells within `reach`."""
        r = np.arange(-reach, reach + 1)
        offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
        cells = self._cell_of(q)
        # keys are linear in the cell, so a query's neighbour cells are its key plus fixed
        # offsets, except where the cube crosses the grid's edge: those cells are -1 (none)
        keys = self._key(cells)[:, None] + self._key(offsets)[None, :]
        edge = np.flatnonzero(np.any((cells < reach) | (cells >= self.dims - reach), axis=1))
        if len(edge):
            # per axis, which of the 2 reach + 1 offsets stay inside; a cell is inside when
            # all three do (offsets run over i, then j, then k, as meshgrid "ij" made them)
            at = cells[edge][:, :, None] + r[None, None, :]  # (E,3,2r+1)
            ok = (at >= 0) & (at < self.dims[None, :, None])
            inside = ok[:, 0, :, None, None] & ok[:, 1, None, :, None] & ok[:, 2, None, None, :]
            keys[edge] = np.where(inside.reshape(len(edge), -1), keys[edge], -1)
        pos = np.searchsorted(self.keys, keys)
        pos = np.minimum(pos, len(self.keys) - 1)
        found = self.keys[pos] == keys
        counts = np.where(found, self.counts[pos], 0).ravel()
        starts = np.where(found, self.starts[pos], 0).ravel()
        rows = np.repeat(np.repeat(np.arange(len(q)), offsets.shape[0]), counts)
        return rows, self.order[run_positions(starts, counts)]

    def radius(self, queries: np.ndarray, radius: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """All points within `radius` (scalar or per query) of each query, as CSR (ptr, idx)."""
        queries = np.asarray(queries, dtype=np.float64)
        rad = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(queries),))
        if len(rad) and rad.max() > 2.0 * self.cell:
            return self._for_radius(float(rad.max()))._radius(queries, rad)
        return self._radius(queries, rad)

    def _radius(self, queries: np.ndarray, rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ptr_parts, idx_parts = [np.zeros(1, np.int64)], []
        offset = 0
        reach = int(np.ceil(rad.max() / self.cell)) if len(rad) else 0
        # candidates per query ~ cells scanned x points per cell: keep a batch near 4M
        per_query = (2 * reach + 1) ** 3 * max(1.0, len(self.points) / len(self.keys))
        chunk = int(max(1, min(_CHUNK, 4_000_000 // per_query)))
        for lo in range(0, len(queries), chunk):
            q = queries[lo : lo + chunk]
            rq = rad[lo : lo + chunk]
            rows, idx = self._candidates(q, reach)
            diff = self.points[idx]
            diff -= q[rows]
            d2 = np.einsum("ij,ij->i", diff, diff)
            keep = d2 <= rq[rows] ** 2
            rows, idx = rows[keep], idx[keep]
            counts = np.bincount(rows, minlength=len(q))
            ptr_parts.append(offset + np.cumsum(counts))
            offset += int(counts.sum())
            idx_parts.append(idx)
        idx = np.concatenate(idx_parts) if idx_parts else np.zeros(0, np.int64)
        return np.concatenate(ptr_parts), idx

    def knn(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest points of each query (sorted, the query itself included when it is
        one of the points): indices (Q,k) and distances (Q,k)."""
        queries = np.asarray(queries, dtype=np.float64)
        k = min(k, len(self.points))
        out_i = np.empty((len(queries), k), np.int64)
        out_d = np.empty((len(queries), k), np.float64)
        start = self.cell  # half-width of the first scanned cube, doubled until answered
        for lo in range(0, len(queries), _CHUNK):
            q = queries[lo : lo + _CHUNK]
            todo = np.arange(len(q))
            scan, answered = start, []
            while len(todo):
                # far queries scan a coarser grid over the same points (same indices)
                grid = self._for_radius(scan) if scan > 2.0 * self.cell else self
                reach = int(np.ceil(scan / grid.cell - 1e-9))
                rows, idx = grid._candidates(q[todo], reach)
                counts = np.bincount(rows, minlength=len(todo))
                diff = self.points[idx]
                diff -= q[todo][rows]
                d2 = np.einsum("ij,ij->i", diff, diff)
                width = int(counts.max()) if len(counts) else 0
                pad = np.full((len(todo), max(width, k)), np.inf)
                col = np.arange(len(rows)) - np.repeat(np.cumsum(counts) - counts, counts)
                pad[rows, col] = d2
                padi = np.zeros(pad.shape, np.int64)
                padi[rows, col] = idx
                part = np.argpartition(pad, k - 1, axis=1)[:, :k]
                pd = np.take_along_axis(pad, part, axis=1)
                order = np.argsort(pd, axis=1)
                part = np.take_along_axis(part, order, axis=1)
                pd = np.take_along_axis(pd, order, axis=1)
                # answered once the k-th distance is inside the scanned cube of cells
                cell_lo = grid.origin + (grid._cell_of(q[todo]) - reach) * grid.cell
                cell_hi = cell_lo + (2 * reach + 1) * grid.cell
                margin = np.minimum(q[todo] - cell_lo, cell_hi - q[todo]).min(axis=1)
                ok = (pd[:, -1] <= margin**2) | (counts >= len(self.points))
                rows_ok = todo[ok]
                out_i[lo + rows_ok] = np.take_along_axis(padi, part, axis=1)[ok]
                out_d[lo + rows_ok] = np.sqrt(pd[ok])
                answered.append((scan, len(rows_ok)))
                todo = todo[~ok]
                scan *= 2.0
            # the next chunk starts with the cube that answered most of this one: where the
            # cells are small for k (few points each), the first scans answer nobody
            done = np.cumsum([n for _, n in answered])
            start = answered[int(np.searchsorted(done, 0.5 * len(q)))][0]
        return out_i, out_d


def csr_rows(ptr: np.ndarray) -> np.ndarray:
    """Row index of every entry of a CSR structure."""
    return np.repeat(np.arange(len(ptr) - 1), np.diff(ptr))


def run_positions(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """starts[0], starts[0]+1, ..., starts[0]+counts[0]-1, starts[1], ...: the positions
    of consecutive runs, built on a single int64 buffer (steps of 1, a jump at the start
    of each run, summed up) instead of arange, repeat and their sum."""
    starts, counts = np.asarray(starts, np.int64), np.asarray(counts, np.int64)
    run = counts > 0
    starts, counts = starts[run], counts[run]
    total = int(counts.sum())
    step = np.ones(total, np.int64)
    if total:
        step[np.cumsum(counts) - counts] = starts - np.concatenate([[1], starts[:-1] + counts[:-1]]) + 1
        np.cumsum(step, out=step)
    return step
