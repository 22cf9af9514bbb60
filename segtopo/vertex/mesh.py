"""Half-edge data model of a 2D vertex-model sheet and its topological invariants.

A sheet is a set of polygonal cells sharing vertices and edges, forming one
topological disc with a free boundary. Every edge is stored as two opposite
half-edges ``srce -> trgt``; a cell's half-edges run counter-clockwise (positive
signed area, x to the right and y up), and the half-edges on the far side of
boundary edges belong to the *outside*, face ``-1``. Positions are stored in
array order, column 0 = y, column 1 = x.

Everything geometric (areas, perimeters, neighbour counts, forces) is computed
from the flat half-edge arrays with ``np.bincount``, without ordering the
polygons and without Python loops over cells or vertices.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from segtopo._validate import InputError

OUTSIDE = -1
"""Face id of the outside of the sheet (the far side of boundary edges)."""


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return the z component of ``a x b`` for (..., 2) arrays in (y, x) order."""
    return a[..., 1] * b[..., 0] - a[..., 0] * b[..., 1]


@dataclass
class Mesh:
    """A vertex-model sheet: vertex positions, half-edges and per-cell state.

    Attributes
    ----------
    pos : (V, 2) ndarray of float
        Vertex positions, columns (y, x). Rows no half-edge refers to are unused.
    srce, trgt, face : (H,) ndarray of int64
        Half-edge source vertex, target vertex and face (cell id ``0..F-1`` or
        ``OUTSIDE``).
    target_area : (F,) ndarray of float
        Preferred area of each cell.
    track_id, parent_track_id : (F,) ndarray of int64
        Lineage ids (CTC convention: daughters get new ids, parent = mother's id).
    birth_time, cycle_time, phase : (F,) ndarray of float
        Time of birth, cell-cycle duration and progress through the cycle (0..1)
        of each cell (growing tissues).
    noise : (H,) ndarray of float
        Active line-tension fluctuation of each half-edge (0 for the outside).
    time : float
        Simulated time.
    """

    pos: np.ndarray
    srce: np.ndarray
    trgt: np.ndarray
    face: np.ndarray
    target_area: np.ndarray
    track_id: np.ndarray
    parent_track_id: np.ndarray
    birth_time: np.ndarray
    cycle_time: np.ndarray
    phase: np.ndarray
    noise: np.ndarray
    time: float = 0.0
    _twin: np.ndarray | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_polygons(cls, vertices, cells, *, target_area=None, check: bool = True) -> Mesh:
        """Build a sheet from vertex coordinates and polygons given as vertex indices.

        Parameters
        ----------
        vertices : (V, 2) array_like of float
            Vertex positions, columns (y, x).
        cells : sequence of sequences of int
            Each cell's vertex indices in order (either orientation; clockwise
            cells are reversed so that every cell runs counter-clockwise).
        target_area : float or (F,) array_like, optional
            Preferred cell areas (default: the initial areas).
        check : bool
            Verify the invariants (one disc, edges shared by at most two cells,
            simple non-inverted polygons) and raise InputError if broken.

        Returns
        -------
        Mesh
        """
        pos = np.array(vertices, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2 or not np.all(np.isfinite(pos)):
            raise InputError(
                f"vertices must be a finite (V, 2) array of (y, x) positions, got shape "
                f"{pos.shape}"
            )
        cells = [np.asarray(c, dtype=np.int64).ravel() for c in cells]
        if not cells:
            raise InputError("cells is empty; give at least one polygon")
        if any(len(c) < 3 for c in cells):
            bad = next(i for i, c in enumerate(cells) if len(c) < 3)
            raise InputError(f"cell {bad} has {len(cells[bad])} vertices; polygons need >= 3")
        flat = np.concatenate(cells)
        if flat.min() < 0 or flat.max() >= len(pos):
            bad = int(flat.max()) if flat.max() >= len(pos) else int(flat.min())
            raise InputError(
                f"cells refer to vertex {bad} but there are {len(pos)} vertices "
                f"(valid indices 0..{len(pos) - 1})"
            )
        n_sides = np.array([len(c) for c in cells])
        face = np.repeat(np.arange(len(cells)), n_sides)
        nxt = np.concatenate([np.roll(c, -1) for c in cells])
        signed = np.bincount(face, weights=cross(pos[flat], pos[nxt]), minlength=len(cells))
        flip = np.repeat(signed < 0, n_sides)
        srce = np.where(flip, nxt, flat)
        trgt = np.where(flip, flat, nxt)
        # outside half-edges: the twins no cell holds
        key = srce * len(pos) + trgt
        rkey = trgt * len(pos) + srce
        missing = ~np.isin(rkey, key)
        srce, trgt = np.concatenate([srce, trgt[missing]]), np.concatenate([trgt, srce[missing]])
        face = np.concatenate([face, np.full(int(missing.sum()), OUTSIDE)])
        n_faces = len(cells)
        areas = np.abs(signed)
        if target_area is None:
            a0 = areas.copy()
        else:
            a0 = np.broadcast_to(np.asarray(target_area, dtype=float), (n_faces,)).copy()
        mesh = cls(
            pos=pos,
            srce=srce.astype(np.int64),
            trgt=trgt.astype(np.int64),
            face=face.astype(np.int64),
            target_area=a0,
            track_id=np.arange(1, n_faces + 1, dtype=np.int64),
            parent_track_id=np.zeros(n_faces, dtype=np.int64),
            birth_time=np.zeros(n_faces),
            cycle_time=np.full(n_faces, np.inf),
            phase=np.zeros(n_faces),
            noise=np.zeros(len(srce)),
        )
        if check:
            problems = topology_problems(mesh)
            if problems:
                raise InputError(f"the starting tissue has broken topology: {problems[0]}")
        return mesh

    def copy(self) -> Mesh:
        """Return a deep copy (arrays copied)."""
        return Mesh(
            **{
                k: (v.copy() if isinstance(v, np.ndarray) else v)
                for k, v in self.__dict__.items()
            }
        )

    # ------------------------------------------------------------------ derived quantities
    @property
    def n_cells(self) -> int:
        """Number of cells F."""
        return len(self.target_area)

    @property
    def twin(self) -> np.ndarray:
        """(H,) int64: index of the opposite half-edge (-1 if missing; cached)."""
        if self._twin is None or len(self._twin) != len(self.srce):
            self._twin = _twins(self.srce, self.trgt, len(self.pos))
        return self._twin

    def touch(self) -> None:
        """Invalidate cached derived arrays after an in-place topology change."""
        self._twin = None

    def edge_vectors(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (H, 2) half-edge vectors ``pos[trgt] - pos[srce]`` and (H,) lengths."""
        d = self.pos[self.trgt] - self.pos[self.srce]
        return d, np.sqrt(np.einsum("ij,ij->i", d, d))

    def areas(self) -> np.ndarray:
        """(F,) float: signed cell areas (positive for counter-clockwise cells)."""
        cell = self.face >= 0
        w = cross(self.pos[self.srce[cell]], self.pos[self.trgt[cell]])
        return 0.5 * np.bincount(self.face[cell], weights=w, minlength=self.n_cells)

    def perimeters(self) -> np.ndarray:
        """(F,) float: cell perimeters."""
        _, length = self.edge_vectors()
        cell = self.face >= 0
        return np.bincount(self.face[cell], weights=length[cell], minlength=self.n_cells)

    def centroids(self) -> np.ndarray:
        """(F, 2) float: polygon centroids (y, x)."""
        cell = self.face >= 0
        ps, pt = self.pos[self.srce[cell]], self.pos[self.trgt[cell]]
        c = cross(ps, pt)
        f = self.face[cell]
        a6 = 3.0 * np.bincount(f, weights=c, minlength=self.n_cells)
        cy = np.bincount(f, weights=(ps[:, 0] + pt[:, 0]) * c, minlength=self.n_cells)
        cx = np.bincount(f, weights=(ps[:, 1] + pt[:, 1]) * c, minlength=self.n_cells)
        return np.column_stack([cy / a6, cx / a6])

    def n_sides(self) -> np.ndarray:
        """(F,) int: number of edges (vertices) of each cell."""
        cell = self.face >= 0
        return np.bincount(self.face[cell], minlength=self.n_cells)

    def neighbor_pairs(self) -> np.ndarray:
        """(P, 2) int: unique pairs of neighbouring cells ``(a, b)`` with ``a < b``."""
        fa, fb = self.face, self.face[self.twin]
        ok = (fa >= 0) & (fb >= 0) & (fa < fb)
        pairs = np.unique(fa[ok] * self.n_cells + fb[ok])
        return np.column_stack([pairs // self.n_cells, pairs % self.n_cells])

    def n_neighbors(self) -> np.ndarray:
        """(F,) int: number of distinct neighbouring cells (the outside not counted)."""
        p = self.neighbor_pairs()
        return np.bincount(p.ravel(), minlength=self.n_cells)

    def is_border(self) -> np.ndarray:
        """(F,) bool: cells with an edge on the free boundary of the sheet."""
        out = self.face[self.twin] == OUTSIDE
        border = np.zeros(self.n_cells, dtype=bool)
        border[self.face[out & (self.face >= 0)]] = True
        return border

    def vertex_degree(self) -> np.ndarray:
        """(V,) int: number of edges at each vertex (0 for unused rows)."""
        return np.bincount(self.srce, minlength=len(self.pos))

    def cycle(self, cell: int) -> np.ndarray:
        """Return the half-edge indices of ``cell`` in counter-clockwise order."""
        idx = np.flatnonzero(self.face == cell)
        by_srce = dict(zip(self.srce[idx].tolist(), idx.tolist(), strict=True))
        out = [int(idx[0])]
        for _ in range(len(idx) - 1):
            out.append(by_srce[int(self.trgt[out[-1]])])
        return np.array(out, dtype=np.int64)


def _twins(srce: np.ndarray, trgt: np.ndarray, n_vertices: int) -> np.ndarray:
    key = srce * n_vertices + trgt
    order = np.argsort(key, kind="stable")
    skey = key[order]
    rkey = trgt * n_vertices + srce
    pos = np.searchsorted(skey, rkey)
    pos = np.minimum(pos, len(skey) - 1)
    found = skey[pos] == rkey
    return np.where(found, order[pos], -1)


def _next_half_edges(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Return (next, ok): for each half-edge the one leaving its target in the same face."""
    nv = len(mesh.pos)
    fkey = (mesh.face + 1) * nv
    key = fkey + mesh.srce
    order = np.argsort(key, kind="stable")
    skey = key[order]
    want = fkey + mesh.trgt
    pos = np.minimum(np.searchsorted(skey, want), len(skey) - 1)
    ok = skey[pos] == want
    return np.where(ok, order[pos], -1), ok


def _segments_cross(p1, p2, q1, q2) -> np.ndarray:
    """Proper intersection test of segments p1-p2 and q1-q2 ((K, 2) arrays)."""
    d1 = cross(p2 - p1, q1 - p1)
    d2 = cross(p2 - p1, q2 - p1)
    d3 = cross(q2 - q1, p1 - q1)
    d4 = cross(q2 - q1, p2 - q1)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def self_intersecting(mesh: Mesh, cells=None) -> np.ndarray:
    """Return the ids of cells (of ``cells``, default all) whose boundary crosses itself.

    Non-adjacent edges of each polygon are tested pairwise, all cells at once.
    """
    sel = mesh.face >= 0 if cells is None else np.isin(mesh.face, np.asarray(cells))
    idx = np.flatnonzero(sel)
    if idx.size == 0:
        return np.zeros(0, dtype=np.int64)
    f = mesh.face[idx]
    order = np.argsort(f, kind="stable")
    idx, f = idx[order], f[order]
    starts = np.r_[0, np.flatnonzero(np.diff(f)) + 1]
    counts = np.diff(np.r_[starts, len(f)])
    rank = np.arange(len(f)) - np.repeat(starts, counts)
    nmax = int(counts.max())
    table = np.full((len(starts), nmax), -1, dtype=np.int64)
    table[np.repeat(np.arange(len(starts)), counts), rank] = idx
    ii, jj = np.triu_indices(nmax, k=1)
    ha, hb = table[:, ii].ravel(), table[:, jj].ravel()
    owner = np.repeat(f[starts], len(ii))
    valid = (ha >= 0) & (hb >= 0)
    ha, hb, owner = ha[valid], hb[valid], owner[valid]
    s, t = mesh.srce, mesh.trgt
    apart = (s[ha] != s[hb]) & (s[ha] != t[hb]) & (t[ha] != s[hb]) & (t[ha] != t[hb])
    ha, hb, owner = ha[apart], hb[apart], owner[apart]
    p = mesh.pos
    hit = _segments_cross(p[s[ha]], p[t[ha]], p[s[hb]], p[t[hb]])
    return np.unique(owner[hit])


def topology_problems(mesh: Mesh, *, geometry: bool = True) -> list[str]:
    """Return a list of violated invariants (empty when the sheet is valid).

    Checks: every half-edge has exactly one twin and no edge is stored twice (so
    an edge is shared by at most two cells); no zero-length loops; every face,
    the outside included, is one simple cycle (no vertex repeated: no pinched
    cells or boundary); exactly one boundary loop and Euler characteristic
    V - E + F = 1 (a disc); with ``geometry``, all cell areas positive (no
    inverted cells) and no self-intersecting cells.
    """
    problems: list[str] = []
    s, t, f = mesh.srce, mesh.trgt, mesh.face
    nv = len(mesh.pos)
    if np.any(s == t):
        problems.append(f"{int(np.sum(s == t))} half-edge(s) start and end at the same vertex")
    if f.min(initial=0) < OUTSIDE or f.max(initial=-1) >= mesh.n_cells:
        problems.append("half-edges refer to faces that do not exist")
        return problems
    key = s * nv + t
    if len(np.unique(key)) != len(key):
        problems.append("an edge is shared by more than two cells (duplicate half-edges)")
        return problems
    twin = _twins(s, t, nv)
    if np.any(twin < 0):
        problems.append(f"{int(np.sum(twin < 0))} half-edge(s) have no opposite half-edge")
        return problems
    if np.any(f == f[twin]):
        problems.append("an edge has the same face on both sides")
    nxt, ok = _next_half_edges(mesh)
    fkey = (f + 1) * nv + s
    if len(np.unique(fkey)) != len(fkey) or not np.all(ok):
        problems.append("a cell or the boundary passes twice through a vertex (pinched polygon)")
        return problems
    # each face one cycle: walk all faces at once
    groups = f + 1
    n_per = np.bincount(groups, minlength=mesh.n_cells + 1)
    first = np.full(mesh.n_cells + 1, -1, dtype=np.int64)
    first[groups[::-1]] = np.arange(len(f))[::-1]
    present = np.flatnonzero(first >= 0)
    start = first[present]
    cur = start.copy()
    back = np.zeros(len(start), dtype=np.int64)
    for k in range(1, int(n_per.max()) + 1):
        cur = nxt[cur]
        back[(cur == start) & (back == 0)] = k
    split = present[back != n_per[present]] - 1
    if split.size:
        what = "the boundary" if split[0] == OUTSIDE else f"cell {int(split[0])}"
        problems.append(f"{what} is not a single closed polygon")
    if n_per[0] == 0:
        problems.append("the sheet has no free boundary")
    missing = np.flatnonzero(n_per[1:] < 3)
    if missing.size:
        problems.append(f"cell {int(missing[0])} has {int(n_per[missing[0] + 1])} edges (< 3)")
    n_v = len(np.unique(s))
    euler = n_v - len(s) // 2 + mesh.n_cells
    if euler != 1:
        problems.append(
            f"Euler characteristic V - E + F = {euler}, not 1 (the sheet is not a disc)")
    if geometry and not problems:
        a = mesh.areas()
        if np.any(a <= 0):
            bad = int(np.flatnonzero(a <= 0)[0])
            problems.append(f"cell {bad} is inverted or degenerate (area {a[bad]:.3g} <= 0)")
        crossing = self_intersecting(mesh)
        if crossing.size:
            problems.append(f"cell {int(crossing[0])} is self-intersecting")
    return problems


def check_mesh(mesh: Mesh, *, context: str = "mesh") -> None:
    """Raise RuntimeError naming the first violated invariant (an internal error)."""
    problems = topology_problems(mesh)
    if problems:
        raise RuntimeError(f"{context}: invariant violated: {problems[0]}")


def hexagonal_sheet(n_cells: int, *, area: float = 1.0) -> Mesh:
    """Return a roughly square patch of at least ``n_cells`` regular hexagons.

    Parameters
    ----------
    n_cells : int
        Minimum number of cells (rows x columns is the smallest near-square fit).
    area : float
        Area of each hexagon (also its target area).

    Returns
    -------
    Mesh
    """
    n_cells = int(n_cells)
    if n_cells < 1:
        raise InputError(f"n_cells must be >= 1, got {n_cells}")
    side = np.sqrt(2.0 * area / (3.0 * np.sqrt(3.0)))
    w = np.sqrt(3.0) * side
    n_cols = max(1, int(np.ceil(np.sqrt(n_cells * 2 / np.sqrt(3.0)))))
    n_rows = int(np.ceil(n_cells / n_cols))
    r, c = np.divmod(np.arange(n_rows * n_cols), n_cols)
    cy = r * 1.5 * side
    cx = c * w + (r % 2) * w / 2
    ang = np.pi / 2 + np.arange(6) * np.pi / 3  # pointy-top hexagon, counter-clockwise
    vy = cy[:, None] + side * np.sin(ang)[None, :]
    vx = cx[:, None] + side * np.cos(ang)[None, :]
    coords = np.round(np.column_stack([vy.ravel(), vx.ravel()]) / side * 1e6).astype(np.int64)
    uniq, inv = np.unique(coords, axis=0, return_inverse=True)
    verts = uniq * side / 1e6
    verts = verts - verts.mean(axis=0)
    cells = inv.reshape(-1, 6)
    return Mesh.from_polygons(verts, cells, target_area=area)


def single_cell(*, area: float = 1.0, n_sides: int = 6) -> Mesh:
    """Return a sheet made of one regular polygon of the given area centred at 0."""
    ang = np.arange(n_sides) * 2 * np.pi / n_sides
    radius = np.sqrt(2 * area / (n_sides * np.sin(2 * np.pi / n_sides)))
    verts = np.column_stack([radius * np.sin(ang), radius * np.cos(ang)])
    return Mesh.from_polygons(verts, [np.arange(n_sides)], target_area=area)
