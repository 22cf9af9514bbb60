"""Topological operations on a sheet: T1 transitions, cell division, boundary vertex merge.

Each operation edits the half-edge arrays in place, keeps V - E + F and the
"two half-edges per edge" structure, and refuses (returns ``None``, sheet
unchanged) when its result would be invalid: a cell with fewer than three
sides, two cells or a cell and the outside meeting along two edges, or an
inverted / self-intersecting polygon. Operations are rare events, so they are
plain Python over a handful of half-edges; only the searches are vectorised.
"""

from __future__ import annotations

import numpy as np

from segtopo.vertex.mesh import OUTSIDE, Mesh, cross, self_intersecting

_ARRAYS = ("srce", "trgt", "face", "noise")
_CELL_ARRAYS = ("target_area", "track_id", "parent_track_id", "birth_time", "cycle_time", "phase")


def _snapshot(mesh: Mesh) -> dict:
    return {k: getattr(mesh, k).copy() for k in _ARRAYS} | {"pos": mesh.pos.copy()}


def _restore(mesh: Mesh, saved: dict) -> None:
    for k, v in saved.items():
        setattr(mesh, k, v)
    mesh.touch()


def _geometry_ok(mesh: Mesh, cells) -> bool:
    cells = np.array([c for c in set(cells) if c != OUTSIDE], dtype=np.int64)
    if cells.size == 0:
        return True
    if np.any(mesh.areas()[cells] <= 0):
        return False
    return self_intersecting(mesh, cells).size == 0


class Index:
    """Half-edges leaving each vertex and half-edges of each face (CSR lookups).

    Built once and reused by many T1s in a step, for all vertices or only for
    ``vertices`` and the faces around them (then the cost is a few O(H) masks
    plus sorts of the selection). An operation only makes the entries of the
    vertices and faces it touched stale; the caller skips later operations on
    those (see :func:`t1`).
    """

    def __init__(self, mesh: Mesh, vertices=None):
        nv, nf = len(mesh.pos), mesh.n_cells
        if vertices is None:  # everything
            hv = np.arange(len(mesh.srce))
            hf = hv
        else:  # only the given vertices and the faces around them: O(H) masks, small sorts
            vmask = np.zeros(nv, dtype=bool)
            vmask[np.asarray(vertices, dtype=np.int64)] = True
            hv = np.flatnonzero(vmask[mesh.srce])
            fmask = np.zeros(nf + 1, dtype=bool)
            fmask[mesh.face[hv] + 1] = True
            hf = np.flatnonzero(fmask[mesh.face + 1])
        self.by_vertex = hv[np.argsort(mesh.srce[hv], kind="stable")]
        self.v_start = np.searchsorted(mesh.srce[self.by_vertex], np.arange(nv + 1))
        self.by_face = hf[np.argsort(mesh.face[hf], kind="stable")]
        self.f_start = np.searchsorted(mesh.face[self.by_face], np.arange(-1, nf + 1))

    def out(self, v: int) -> np.ndarray:
        """Half-edges leaving vertex ``v``."""
        return self.by_vertex[self.v_start[v]:self.v_start[v + 1]]

    def of_face(self, f: int) -> np.ndarray:
        """Half-edges of face ``f`` (``OUTSIDE`` allowed)."""
        return self.by_face[self.f_start[f + 1]:self.f_start[f + 2]]


def _polygon_ok(mesh: Mesh, hes: np.ndarray) -> bool:
    """True if the half-edges ``hes`` of one cell enclose a positive, simple polygon."""
    ps, pt = mesh.pos[mesh.srce[hes]], mesh.pos[mesh.trgt[hes]]
    if np.sum(cross(ps, pt)) <= 0:
        return False
    i, j = np.triu_indices(len(hes), k=1)
    s, t = mesh.srce[hes], mesh.trgt[hes]
    apart = (s[i] != s[j]) & (s[i] != t[j]) & (t[i] != s[j]) & (t[i] != t[j])
    i, j = i[apart], j[apart]
    d1 = cross(pt[i] - ps[i], ps[j] - ps[i])
    d2 = cross(pt[i] - ps[i], pt[j] - ps[i])
    d3 = cross(pt[j] - ps[j], ps[i] - ps[j])
    d4 = cross(pt[j] - ps[j], pt[i] - ps[j])
    return not np.any((d1 * d2 < 0) & (d3 * d4 < 0))


def n_neighbors_of(mesh: Mesh, index: Index, f: int) -> int:
    """Number of distinct neighbouring cells of face ``f`` (from the index)."""
    nb = mesh.face[mesh.twin[index.of_face(f)]]
    return len(set(nb[nb >= 0].tolist()))


def t1(mesh: Mesh, h: int, *, new_length: float, min_sides: int = 3, index: Index | None = None
       ) -> tuple[int, int, int, int] | None:
    """Perform a T1 transition on the edge of half-edge ``h`` (in place).

    The edge a-b between faces P (left of ``a -> b``) and Q is replaced by an
    edge of length ``new_length`` between R (the third face at a) and S (the
    third face at b), perpendicular to the old one through its midpoint. Faces
    may be the outside (then a boundary cell leaves or joins the boundary). The
    twin pairing of half-edges is unchanged, so no array is re-sorted.

    Parameters
    ----------
    mesh : Mesh
    h : int
        A half-edge of the edge.
    new_length : float
    min_sides : int
        Refuse when P or Q would be left with fewer sides.
    index : Index, optional
        Lookup tables (built if not given); they must be current for the vertices
        a, b and the faces around them. After the T1 the entries of a, b and of
        P, Q, R, S are stale.

    Returns
    -------
    (P, Q, R, S) or None
        Faces that lost (P, Q) and gained (R, S) a side; None when the T1 is not
        allowed (vertex not three-fold, a cell would be left with fewer than
        ``min_sides`` sides, R and S already adjacent, or the new polygons would be
        invalid); the sheet is then unchanged.
    """
    index = Index(mesh) if index is None else index
    twin, face = mesh.twin, mesh.face
    a, b = int(mesh.srce[h]), int(mesh.trgt[h])
    hba = int(twin[h])
    p, q = int(face[h]), int(face[hba])
    out_a, out_b = index.out(a), index.out(b)
    if len(out_a) != 3 or len(out_b) != 3:
        return None
    fa, fb = face[out_a], face[out_b]
    fta, ftb = face[twin[out_a]], face[twin[out_b]]
    try:
        h_aq = int(out_a[fa == q][0])
        h_pa = int(twin[out_a[fta == p][0]])
        h_bp = int(out_b[fb == p][0])
        h_qb = int(twin[out_b[ftb == q][0]])
    except IndexError:
        return None
    r, s = int(face[twin[h_pa]]), int(face[twin[h_bp]])
    if r != face[twin[h_aq]] or s != face[twin[h_qb]] or len({p, q, r, s}) < 4:
        return None
    floor = max(int(min_sides), 3)
    faces_p, faces_q = index.of_face(p), index.of_face(q)
    faces_r, faces_s = index.of_face(r), index.of_face(s)
    if len(faces_p) <= floor or len(faces_q) <= floor:
        return None
    if np.any(face[twin[faces_r]] == s):  # R and S already meet: they would meet twice
        return None
    t_bp, t_aq = int(twin[h_bp]), int(twin[h_aq])
    undo = (mesh.pos[[a, b]].copy(), mesh.noise[[h, hba]].copy())
    mid = 0.5 * (mesh.pos[a] + mesh.pos[b])
    d = mesh.pos[b] - mesh.pos[a]
    d = d / max(np.hypot(*d), 1e-300)
    left = np.array([d[1], -d[0]])  # 90 degrees counter-clockwise in (y, x) storage
    mesh.pos[a] = mid + 0.5 * new_length * left
    mesh.pos[b] = mid - 0.5 * new_length * left
    face[h], face[hba] = s, r
    mesh.srce[h_bp], mesh.trgt[t_bp] = a, a
    mesh.srce[h_aq], mesh.trgt[t_aq] = b, b
    mesh.noise[[h, hba]] = 0.0
    new_sets = {p: faces_p[faces_p != h], q: faces_q[faces_q != hba],
                r: np.append(faces_r, hba), s: np.append(faces_s, h)}
    if all(_polygon_ok(mesh, hes) for f, hes in new_sets.items() if f >= 0):
        return p, q, r, s
    mesh.pos[[a, b]], mesh.noise[[h, hba]] = undo
    face[h], face[hba] = p, q
    mesh.srce[h_bp], mesh.trgt[t_bp] = b, b
    mesh.srce[h_aq], mesh.trgt[t_aq] = a, a
    return None


def merge_vertex(mesh: Mesh, v: int) -> bool:
    """Remove a two-fold boundary vertex ``v``, joining its two edges (in place).

    Returns False (sheet unchanged) when ``v`` is not two-fold or its cell would
    be left with fewer than three sides. The vertex row stays, unused.
    """
    out = np.flatnonzero(mesh.srce == v)
    if len(out) != 2:
        return False
    inn = np.flatnonzero(mesh.trgt == v)
    cell = [int(mesh.face[i]) for i in out if mesh.face[i] >= 0]
    if len(cell) != 1 or np.count_nonzero(mesh.face == cell[0]) <= 3:
        return False
    saved = _snapshot(mesh)
    # each incoming half-edge p -> v continues, in its face, as v -> n: make it p -> n
    for i in inn:
        nxt = out[mesh.face[out] == mesh.face[i]][0]
        mesh.trgt[i] = mesh.trgt[nxt]
    keep = np.ones(len(mesh.srce), dtype=bool)
    keep[out] = False
    for k in _ARRAYS:
        setattr(mesh, k, getattr(mesh, k)[keep])
    mesh.touch()
    if not _geometry_ok(mesh, cell):
        _restore(mesh, saved)
        return False
    return True


def division_direction(mesh: Mesh, cell: int, *, axis: str, rng: np.random.Generator):
    """Return the unit (y, x) direction of the division line of ``cell``.

    ``axis="long"``: the line is perpendicular to the cell's long axis (Hertwig's
    rule, from the polygon's second moments); ``"random"``: uniform angle.
    """
    if axis == "random":
        ang = rng.uniform(0, np.pi)
        return np.array([np.sin(ang), np.cos(ang)])
    cyc = mesh.cycle(cell)
    p = mesh.pos[mesh.srce[cyc]]
    p = p - p.mean(axis=0)
    cov = p.T @ p
    w, v = np.linalg.eigh(cov)
    return v[:, 0]  # smallest spread = perpendicular to the long axis


def divide(mesh: Mesh, cell: int, direction, *, clamp: float = 0.1) -> int | None:
    """Split ``cell`` along the line through its centroid with ``direction`` (in place).

    Two new vertices are placed where the line crosses the polygon (moved at most
    to ``clamp`` of an edge length from its ends, so that no edge is born
    shorter than that); the neighbours across the two cut edges gain a side.
    ``cell`` keeps its id for one daughter; the other is appended as a new face
    whose per-cell values are copied from ``cell`` (the caller sets them).

    Returns
    -------
    int or None
        Id of the new daughter face, or None when the cut is not possible (the line
        misses the polygon, a daughter would be a triangle, or invalid geometry).
    """
    cyc = mesh.cycle(cell)
    n = len(cyc)
    p = mesh.pos[mesh.srce[cyc]]
    centre = mesh.centroids()[cell]
    direction = np.asarray(direction, dtype=float)
    side = cross(direction, p - centre)
    nxt_side = np.roll(side, -1)
    crossing = np.flatnonzero(side * nxt_side < 0)
    if len(crossing) < 2:
        return None
    lam = side[crossing] / (side[crossing] - nxt_side[crossing])
    pts = p[crossing] + lam[:, None] * (np.roll(p, -1, axis=0)[crossing] - p[crossing])
    along = (pts - centre) @ direction
    if not (np.any(along > 0) and np.any(along < 0)):
        return None
    pos_k = crossing[along > 0][np.argmin(along[along > 0])]
    neg_k = crossing[along < 0][np.argmax(along[along < 0])]
    i, j = sorted((int(pos_k), int(neg_k)))
    if j - i < 2 or n - (j - i) < 2:
        return None  # a daughter would be a triangle
    saved = _snapshot(mesh)
    twin = mesh.twin
    new_pts = []
    for k in (i, j):
        lk = float(np.clip(side[k] / (side[k] - nxt_side[k]), clamp, 1 - clamp))
        new_pts.append(p[k] + lk * (p[(k + 1) % n] - p[k]))
    u, w = len(mesh.pos), len(mesh.pos) + 1
    mesh.pos = np.vstack([mesh.pos, new_pts])
    e1, e2 = int(cyc[i]), int(cyc[j])
    t1_, t2_ = int(twin[e1]), int(twin[e2])
    v2, v1 = int(mesh.trgt[e1]), int(mesh.srce[e1])
    v4, v3 = int(mesh.trgt[e2]), int(mesh.srce[e2])
    new = mesh.n_cells
    # new half-edges: u->v2 (cell), u->v1 (across e1), w->v4 (cell), w->v3 (across e2), u->w, w->u
    srce = [u, u, w, w, u, w]
    trgt = [v2, v1, v4, v3, w, u]
    face = [new, mesh.face[t1_], cell, mesh.face[t2_], cell, new]
    mesh.trgt[e1], mesh.trgt[t1_] = u, u
    mesh.trgt[e2], mesh.trgt[t2_] = w, w
    # the daughter (new face) takes the half-edges strictly between e1 and e2, and e2
    mesh.face[cyc[i + 1 : j + 1]] = new
    mesh.srce = np.concatenate([mesh.srce, srce])
    mesh.trgt = np.concatenate([mesh.trgt, trgt])
    mesh.face = np.concatenate([mesh.face, np.asarray(face, dtype=np.int64)])
    mesh.noise = np.concatenate([mesh.noise, np.zeros(6)])
    for name in _CELL_ARRAYS:
        arr = getattr(mesh, name)
        setattr(mesh, name, np.append(arr, arr[cell]))
    mesh.touch()
    if not _geometry_ok(mesh, (cell, new, int(face[1]), int(face[3]))):
        _restore(mesh, saved)
        for name in _CELL_ARRAYS:
            setattr(mesh, name, getattr(mesh, name)[:-1])
        return None
    return new


def remove_triangle(mesh: Mesh, cell: int) -> bool:
    """T2 transition: collapse the triangular ``cell`` into one vertex (in place).

    The cell is removed (face ids above it shift down by one, per-cell arrays
    lose its row); its three neighbours lose a side. Refused (False, sheet
    unchanged) unless the cell is an interior triangle with three-fold vertices
    whose three neighbours are distinct cells with more than three sides.
    """
    hs = np.flatnonzero(mesh.face == cell)
    if len(hs) != 3:
        return False
    twin = mesh.twin
    nb = mesh.face[twin[hs]]
    verts = mesh.srce[hs]
    if np.any(nb < 0) or len(set(nb.tolist())) != 3 or np.any(mesh.vertex_degree()[verts] != 3):
        return False
    if np.any(np.bincount(mesh.face[mesh.face >= 0], minlength=mesh.n_cells)[nb] <= 3):
        return False
    saved = _snapshot(mesh)
    cells_saved = {k: getattr(mesh, k).copy() for k in _CELL_ARRAYS}
    keep_v = int(verts[0])
    mesh.pos[keep_v] = mesh.pos[verts].mean(axis=0)
    keep = np.ones(len(mesh.srce), dtype=bool)
    keep[hs] = False
    keep[twin[hs]] = False
    for k in _ARRAYS:
        setattr(mesh, k, getattr(mesh, k)[keep])
    for k in ("srce", "trgt"):
        arr = getattr(mesh, k)
        arr[np.isin(arr, verts)] = keep_v
    mesh.face = np.where(mesh.face > cell, mesh.face - 1, mesh.face)
    for k in _CELL_ARRAYS:
        setattr(mesh, k, np.delete(getattr(mesh, k), cell))
    mesh.touch()
    moved = np.where(nb > cell, nb - 1, nb)
    if not _geometry_ok(mesh, moved.tolist()):
        _restore(mesh, saved)
        for k, v in cells_saved.items():
            setattr(mesh, k, v)
        return False
    return True
