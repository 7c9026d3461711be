"""Facility location over a block-sparse M for large fleets (rules.md#policy-sparse).

The dense path (`workers.allocation.submodular.facility_matrix_T`) builds M (R, N) every
step: N x R memory and N x R x D work (R = robots whose row can be positive). Above
`SparseRule.dense_max_robots` robots the policies split the fleet into cells of similar
robots and keep, for every covered robot i, only the entries M[i, j] of the robots j of
its own cell (itself included, so the violation term on the diagonal is always kept):
at most `SparseRule.k` per row, memory O(R x k) instead of O(R x N). Every other entry is
taken as 0, i.e. as adding nothing above the floor max(0, .). Hence, for every set X,

    f_k(X) <= f(X) <= f_k(X) + sum_i (tau_i - c_i(X))^+ <= f_k(X) + sum_i tau_i^+,

tau_i = max_{j outside i's cell} M[i, j] = U_i x max_{j outside} S(i, j), c_i(X) = row i's
coverage under f_k; the same holds for every outcome C of the links, hence for
F = E_C[f_C] (n-ASA). Cells are formed so that a robot's most similar robots share its
cell, which keeps tau_i below the similarities inside the cell, but tau_i is not
computed (that would need the full M): tests/test_sparse_allocation.py and `fleetpipe
bench allocation --check-exact` measure the loss against the exact dense greedy.

Cells: each robot goes to its most similar centre (a unit direction in the feature space
Z, Z_i . Z_j = S(i, j)); a cell above k robots is cut into chunks of at most k (in
robot-index order). The centres are the mean directions of the previous step's cells (one
Lloyd step per fleet step, so the cells follow the fleet); at the first step, C robots
evenly spaced by index, refined once. With one cell (C = 1, k >= N) M is the dense matrix
and the greedy's picks and gains equal the dense path's bit for bit.

Within a cell M is a small dense block, so the covers of `workers.allocation.coverage`
run on it unchanged; a pick changes only its own cell's gains, which are recomputed
exactly (plain greedy: max gain, lowest index on ties).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workers.allocation.coverage import DeterministicCover, StochasticCover, Workspace


@dataclass(frozen=True)
class SparseRule:
    """When and how the facility policies sparsify M.

    dense_max_robots: fleets of at most this many robots use the exact dense M (the
    paper's N = 100 and every test fleet); k: most candidates kept per row (a larger cell
    is cut into chunks); cells: number of centres (0: about sqrt(N / 2.5), which balances
    assigning N robots to C centres against the blocks' R x N / C products)."""

    dense_max_robots: int = 2000
    k: int = 256
    cells: int = 0

    def sparse_for(self, n_robots: int) -> bool:
        return n_robots > self.dense_max_robots

    def cells_for(self, n_robots: int) -> int:
        if self.cells > 0:
            return min(self.cells, n_robots)
        return max(1, min(n_robots, int(round(math.sqrt(n_robots / 2.5)))))


DEFAULT_RULE = SparseRule()


def stable_order(keys: np.ndarray) -> np.ndarray:
    """np.argsort(keys, kind="stable") for non-negative int keys below 2^32, as one or two
    16-bit radix passes (numpy sorts 16-bit keys by radix: O(n), against O(n log n))."""
    keys = np.asarray(keys)
    if keys.size == 0 or int(keys.max()) < 2**16:
        return np.argsort(keys.astype(np.uint16), kind="stable")
    low = np.argsort((keys & 0xFFFF).astype(np.uint16), kind="stable")
    high = np.argsort((keys[low] >> 16).astype(np.uint16), kind="stable")
    return low[high]


def group(keys: np.ndarray, n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """(order, bounds): the members of group g are order[bounds[g]:bounds[g + 1]], in
    increasing index order."""
    order = stable_order(keys)
    bounds = np.zeros(n_groups + 1, dtype=np.int64)
    np.cumsum(np.bincount(keys, minlength=n_groups), out=bounds[1:])
    return order, bounds


@dataclass(frozen=True)
class Centres:
    """Two-level cell centres: robot i's cell is g x F + f, g its most similar of the G
    coarse centres and f its most similar of group g's F fine centres (fine[g x F + f]),
    so that assigning N robots costs N x (G + F) products instead of N x G x F."""

    coarse: np.ndarray  # (G, D)
    fine: np.ndarray  # (G x F, D)

    @property
    def shape(self) -> tuple[int, int]:
        return self.coarse.shape[0], self.fine.shape[0] // self.coarse.shape[0]

    def assign(self, Z: np.ndarray, workspace: Workspace | None = None) -> np.ndarray:
        """Cell (N,) int64 of every row of Z."""
        G, F = self.shape
        n = Z.shape[0]
        workspace = workspace or Workspace()
        g = _most_similar(Z, self.coarse, workspace)
        if F == 1:
            return g
        order, bounds = group(g, G)
        Zg = np.take(Z, order, axis=0, mode="clip",
                     out=workspace.array("cell_grouped", Z.shape, Z.dtype))
        cell = np.empty(n, dtype=np.int64)
        for c in np.flatnonzero(bounds[1:] > bounds[:-1]):
            a, b = bounds[c], bounds[c + 1]
            cell[order[a:b]] = c * F + _most_similar(Zg[a:b], self.fine[c * F:(c + 1) * F],
                                                     workspace)
        return cell

    def moved(self, fine_sums: np.ndarray) -> Centres:
        """The centres moved to the mean directions of the cells whose feature sums are
        `fine_sums` (G x F, D) (a cell with sum 0 keeps its centre)."""
        G, F = self.shape
        return Centres(coarse=_directions(fine_sums.reshape(G, F, -1).sum(axis=1), self.coarse),
                       fine=_directions(fine_sums, self.fine))


def _most_similar(Z: np.ndarray, centres: np.ndarray, workspace: Workspace) -> np.ndarray:
    """Index (N,) of each row's most similar centre (lowest index on ties)."""
    if centres.shape[0] == 1:
        return np.zeros(Z.shape[0], dtype=np.int64)
    sim = workspace.array("cell_similarity", (Z.shape[0], centres.shape[0]), np.float32)
    np.matmul(Z, centres.T, out=sim)
    return np.argmax(sim, axis=1)


def _directions(sums: np.ndarray, old: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(sums, axis=1)
    out = old.copy()
    ok = norm > 0
    out[ok] = (sums[ok] / norm[ok, None]).astype(old.dtype)
    return out


def _sums(Z: np.ndarray, labels: np.ndarray, n_labels: int) -> np.ndarray:
    order, bounds = group(labels, n_labels)
    full = np.flatnonzero(bounds[1:] > bounds[:-1])
    sums = np.zeros((n_labels, Z.shape[1]))
    sums[full] = np.add.reduceat(Z[order], bounds[full], axis=0, dtype=np.float64)
    return sums


def initial_centres(Z: np.ndarray, n_cells: int) -> Centres:
    """G = F = about sqrt(n_cells): G robots evenly spaced by index as coarse centres,
    refined once to their groups' mean directions; in each group, F of its robots evenly
    spaced as fine centres, refined once likewise."""
    n, d = Z.shape
    G = max(1, int(round(math.sqrt(n_cells))))
    F = max(1, int(round(n_cells / G)))
    ws = Workspace()
    coarse = Z[np.linspace(0, n - 1, G).round().astype(np.int64)]
    coarse = _directions(_sums(Z, _most_similar(Z, coarse, ws), G), coarse)
    g = _most_similar(Z, coarse, ws)
    fine = np.zeros((G * F, d), dtype=Z.dtype)
    for c in range(G):
        members = np.flatnonzero(g == c)
        if members.size == 0:
            fine[c * F:(c + 1) * F] = coarse[c]
            continue
        Zg = Z[members]
        pivots = Zg[np.linspace(0, members.size - 1, F).round().astype(np.int64)]
        fine[c * F:(c + 1) * F] = _directions(_sums(Zg, _most_similar(Zg, pivots, ws), F),
                                              pivots)
    return Centres(coarse=coarse, fine=fine)


class CellFacility:
    """M restricted to blocks of similar robots; a block's values are computed by
    `fill(c)` (`CellGreedy` fills each block just before it reads it, while it is in
    cache; `fill_all()` for everything).

    cell (N,): each robot's block; where (N,): its position in the block; order, edges:
    block c holds the robots order[edges[c]:edges[c + 1]] (members[c], increasing);
    rows[c] (R_c,): its covered robots; MT[c] (W_c, R_c) (float64 for one block, else
    float32): MT[c][a, b] = M[rows[c][b], members[c][a]] (transposed as in `coverage`);
    next_centres: the centres moved to this step's cells (the next step's centres)."""

    def __init__(self, *, cell, where, order, edges, pos, cut, Zs, Zw, extra, flat, flat32,
                 offsets, next_centres, positive) -> None:
        self.cell, self.where, self.order, self.edges = cell, where, order, edges
        self.next_centres = next_centres
        rows_sorted = order[pos]
        self._pos, self._rows_sorted, self._cut, self._Zs, self._Zw = pos, rows_sorted, cut, Zs, Zw
        self._extra, self._flat, self._flat32 = extra, flat, flat32
        self._offsets = offsets
        self._positive = positive
        n_blocks = edges.size - 1
        self.members = [order[edges[c]:edges[c + 1]] for c in range(n_blocks)]
        self.rows = [rows_sorted[cut[c]:cut[c + 1]] for c in range(n_blocks)]
        self.MT = [flat[offsets[c]:offsets[c + 1]].reshape(edges[c + 1] - edges[c],
                                                           cut[c + 1] - cut[c])
                   for c in range(n_blocks)]
        self._out32 = [flat32[offsets[c]:offsets[c + 1]].reshape(self.MT[c].shape)
                       for c in range(n_blocks)]
        self._filled = np.zeros(n_blocks, dtype=bool)

    def fill(self, c: int) -> np.ndarray:
        """Compute block c (once) and return it."""
        MT = self.MT[c]
        if self._filled[c]:
            return MT
        self._filled[c] = True
        a, b, ra, rb = self.edges[c], self.edges[c + 1], self._cut[c], self._cut[c + 1]
        if rb > ra:
            np.matmul(self._Zs[a:b], self._Zw[ra:rb].T, out=self._out32[c])
            if MT is not self._out32[c]:
                np.copyto(MT, self._out32[c])
            # Each covered robot of the block is also its member: the diagonal term.
            MT[self._pos[ra:rb] - a, np.arange(rb - ra)] += self._extra[ra:rb]
        return MT

    def fill_all(self) -> CellFacility:
        """Compute every block: one product per block, then every diagonal term in one
        pass over the flat buffer (the same values as `fill`, block by block)."""
        todo = np.flatnonzero(~self._filled)
        if todo.size == 0:
            return self
        if todo.size < self._filled.size:
            for c in todo:
                self.fill(int(c))
            return self
        self._filled[:] = True
        Zs, Zw, edges, cut = self._Zs, self._Zw, self.edges, self._cut
        for c, out in enumerate(self._out32):
            if out.size:
                np.matmul(Zs[edges[c]:edges[c + 1]], Zw[cut[c]:cut[c + 1]].T, out=out)
        flat = self._flat
        if flat is not self._flat32:
            np.copyto(flat[:self._offsets[-1]], self._flat32[:self._offsets[-1]])
        if self._extra.size:
            flat[self._diagonal_index()] += self._extra
        return self

    def _diagonal_index(self) -> np.ndarray:
        """Flat index of M[rows_sorted[r], rows_sorted[r]] for every covered robot r."""
        n_rows = self._pos.size
        block = np.repeat(np.arange(len(self.MT)), np.diff(self._cut))
        width = np.diff(self._cut)
        return (self._offsets[block] + (self._pos - self.edges[block]) * width[block]
                + np.arange(n_rows) - self._cut[block])

    def row_sums_of_positive(self) -> np.ndarray:
        """sum_b max(0, M[rows[c][b], j]) (N,) for every robot j in block order (position
        s of `order`), after `fill_all`, summed in the blocks' dtype: within its rounding,
        an upper bound on every gain of j."""
        n = self.order.size
        total = int(self._offsets[-1])
        out = np.zeros(n)
        if total == 0:
            return out
        width = np.diff(self._cut)
        block = np.repeat(np.arange(len(self.MT)), np.diff(self.edges))
        starts = self._offsets[block] + (np.arange(n) - self.edges[block]) * width[block]
        nonempty = width[block] > 0
        positive = self._positive[:total]
        np.maximum(self._flat[:total], 0.0, out=positive)
        out[nonempty] = np.add.reduceat(positive, starts[nonempty])
        return out

    @property
    def nbytes(self) -> int:
        """Bytes of the per-step structure (the blocks, their index arrays, the cell
        labels): O(R x k + N)."""
        return (self.cell.nbytes + self.where.nbytes + self.order.nbytes
                + self._rows_sorted.nbytes + self._flat.nbytes
                + (self._flat32.nbytes if self._flat32 is not self._flat else 0))

    @property
    def entries(self) -> int:
        """Entries of M kept."""
        return sum(m.size for m in self.MT)

    def dense(self) -> np.ndarray:
        """The (N, N) matrix it stands for, every left-out entry 0 (tests, small N)."""
        self.fill_all()
        n = self.cell.size
        M = np.zeros((n, n))
        for members, rows, MT in zip(self.members, self.rows, self.MT, strict=True):
            M[np.ix_(rows, members)] = MT.T
        return M


def cell_facility(Z: np.ndarray, U: np.ndarray, rows: np.ndarray, diagonal: np.ndarray,
                  centres: Centres, k: int, workspace: Workspace | None = None
                  ) -> CellFacility:
    """The blocks of M for covered `rows` (with `diagonal` (R,) added on M[rows, rows]),
    robots assigned to cells by `centres`, blocks of at most k (values computed on
    `fill`). Products S(i, j) x U(i) in float32 as the dense path."""
    n = Z.shape[0]
    k = max(1, int(k))
    n_centres = centres.fine.shape[0]
    workspace = workspace or Workspace()
    centre = centres.assign(Z, workspace)
    order, bounds = group(centre, n_centres)
    # mode="clip": the indices are valid, and np.take buffers out= under mode="raise".
    Zs = np.take(Z, order, axis=0, mode="clip",
                 out=workspace.array("cell_features", Z.shape, Z.dtype))
    # The next step's centres: the mean direction of each cell's robots (a sum per cell:
    # faster than one np.add.reduceat or np.cumsum over the rows).
    sums = np.zeros((n_centres, Z.shape[1]))
    for c in np.flatnonzero(bounds[1:] > bounds[:-1]):
        sums[c] = Zs[bounds[c]:bounds[c + 1]].sum(axis=0)
    next_centres = centres.moved(sums)
    # Cut blocks above k robots into chunks of k: a block is a run of `order`.
    sizes = np.diff(bounds)
    full = np.flatnonzero(sizes)
    chunks = -(-sizes[full] // k)
    starts = (np.repeat(bounds[full], chunks)
              + k * (np.arange(chunks.sum()) - np.repeat(np.cumsum(chunks) - chunks, chunks)))
    n_blocks = starts.size
    edges = np.append(starts, n)
    block_of_sorted = np.repeat(np.arange(n_blocks), np.diff(edges))
    cell = np.empty(n, dtype=np.int64)
    cell[order] = block_of_sorted
    where = np.empty(n, dtype=np.int64)
    where[order] = np.arange(n) - starts[block_of_sorted]
    covered = np.zeros(n, dtype=bool)
    covered[rows] = True
    weight = np.zeros(n, dtype=np.float32)
    weight[rows] = U[rows]
    extra = np.zeros(n)
    extra[rows] = diagonal
    pos = np.flatnonzero(covered[order])  # sorted positions of the covered robots
    rows_sorted = order[pos]
    cut = np.searchsorted(pos, edges)
    Zw = np.take(Zs, pos, axis=0, mode="clip",
                 out=workspace.array("cell_rows", (pos.size, Z.shape[1]), Z.dtype))
    Zw *= weight[rows_sorted][:, None]
    offsets = np.zeros(n_blocks + 1, dtype=np.int64)
    np.cumsum(np.diff(edges) * np.diff(cut), out=offsets[1:])
    size = max(int(offsets[-1]), 1)
    # One block is the dense matrix: float64, as the dense path, so that it reproduces it
    # bit for bit. Several blocks are an approximation anyway: float32 (the products'
    # own precision; the 10^4 violation term to ~1e-3) halves what the covers read.
    flat32 = workspace.array("cell_products", (size,), np.float32)
    flat = (workspace.array("cell_blocks", (size,), np.float64) if n_blocks == 1 else flat32)
    return CellFacility(cell=cell, where=where, order=order, edges=edges, pos=pos, cut=cut,
                        Zs=Zs, Zw=Zw,
                        extra=extra[rows_sorted], flat=flat, flat32=flat32, offsets=offsets,
                        next_centres=next_centres,
                        positive=workspace.array("cell_positive", (size,), flat.dtype))


class CellGreedy:
    """Plain greedy on weight_j x gain_j over a `CellFacility`: each block has its own
    cover (`DeterministicCover` or `StochasticCover`, base = the held robots of the
    block). Same interface as `coverage.LazyGreedy` (best, add, remove), and the same
    picks as recomputing a block's gains after every pick in it, but lazily per block:
    a block's scores are upper bounds until the best score falls in it (at first
    weight_j x sum_b max(0, M[b, j]), one pass over every block; after a pick in it, its
    last exact gains, which picks only lower), and only then is its cover built or its
    gains recomputed, exactly. Most blocks are never touched in a step."""

    # Upper bounds are inflated by this factor, above the float32 rounding of any
    # block's sum (at most k terms), so that they stay bounds.
    BOUND_SLACK = 1.0 + 1e-4

    def __init__(self, cf: CellFacility, held: np.ndarray, weight: np.ndarray,
                 candidates: np.ndarray, stochastic: bool,
                 workspace: Workspace | None = None,
                 cell_workspaces: list[Workspace] | None = None) -> None:
        self.cf = cf
        self.weight = np.asarray(weight, dtype=np.float64)
        self.alive = np.zeros(self.weight.shape[0], dtype=bool)
        self.alive[candidates] = True
        self.stochastic = stochastic
        self.workspace = workspace
        # A stochastic cover keeps its state in workspace buffers, so each block gets its
        # own (cell_workspaces: kept by the caller across steps, grown here as needed).
        spaces = [] if cell_workspaces is None else cell_workspaces
        while stochastic and len(spaces) < len(cf.MT):
            spaces.append(Workspace())
        self.spaces = spaces
        self.held_sorted = np.asarray(held, dtype=bool)[cf.order]
        n_blocks = len(cf.MT)
        self.covers: list[DeterministicCover | StochasticCover | None] = [None] * n_blocks
        # 0: scores are the first bounds (no cover yet), 1: exact, 2: stale (a pick since).
        self.state = np.zeros(n_blocks, dtype=np.int8)
        cf.fill_all()
        bound = np.empty_like(self.weight)
        bound[cf.order] = cf.row_sums_of_positive()
        bound *= self.BOUND_SLACK
        self.score = np.where(self.alive, self.weight * bound, -np.inf)

    def _cover(self, c: int) -> DeterministicCover | StochasticCover | None:
        MT = self.cf.MT[c]
        if MT.shape[1] == 0:
            return None  # covers nothing: every gain is 0
        h = self.held_sorted[self.cf.edges[c]:self.cf.edges[c + 1]]
        base = (np.maximum(MT[h].max(axis=0), 0.0) if h.any() else np.zeros(MT.shape[1]))
        return (StochasticCover(MT, base, self.spaces[c]) if self.stochastic
                else DeterministicCover(MT, base, self.workspace))

    def _score(self, c: int) -> None:
        if self.state[c] == 0:
            self.covers[c] = self._cover(c)
        self.state[c] = 1
        members = self.cf.members[c]
        cover = self.covers[c]
        if cover is None:
            gains = np.zeros(members.size)
        else:
            gains = cover.all_gains()
        self.score[members] = np.where(self.alive[members], self.weight[members] * gains,
                                       -np.inf)

    def best(self) -> tuple[int, float] | None:
        """(candidate, exact gain) of the best remaining candidate, or None."""
        while True:
            j = int(self.score.argmax())
            if not self.alive[j]:
                return None
            c = int(self.cf.cell[j])
            if self.state[c] == 1:
                return j, float(self.score[j])
            self._score(c)

    def remove(self, j: int) -> None:
        self.alive[j] = False
        self.score[j] = -np.inf

    def add(self, j: int, p: float = 1.0) -> None:
        c = int(self.cf.cell[j])
        if self.state[c] == 0:
            self._score(c)
        self.remove(j)
        cover = self.covers[c]
        if cover is not None:
            cover.add(int(self.cf.where[j]), p)
            self.state[c] = 2
