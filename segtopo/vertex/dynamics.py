"""Overdamped vertex dynamics: explicit Euler steps with a checked stable time step.

``eta dr/dt = F(r)`` is integrated with forward Euler. Two things limit dt: the
stiffest vertex mode (area elasticity on the largest cell, perimeter
contractility on edges of typical length) and the rule that no edge may shrink
past the T1 threshold within one step (line tension pulling the two ends of an
edge as short as the threshold together). :func:`max_stable_dt` is the
reciprocal of the sum of those stiffnesses; time steps above it are refused.
Measured on a 300-cell grown sheet with the default parameters, steps up to
about 10 x that limit stay valid; with Lambda = 1 the limit is within 10 % of
the largest valid step. Active line-tension noise is an Ornstein-Uhlenbeck
process per half-edge, advanced with its exact discretisation (stable for any dt).
"""

from __future__ import annotations

import numpy as np

from segtopo._validate import InputError, check_positive
from segtopo.vertex.energy import VertexParams, forces
from segtopo.vertex.mesh import Mesh
from segtopo.vertex.topology_ops import Index, merge_vertex, n_neighbors_of, t1


def max_stable_dt(
    params: VertexParams, *, max_area: float, min_length: float, noise_amplitude: float = 0.0
) -> float:
    """Return the largest accepted time step for these parameters.

    Parameters
    ----------
    params : VertexParams
    max_area : float
        Largest target area a cell reaches.
    min_length : float
        Shortest edge the dynamics keeps (the T1 threshold).
    noise_amplitude : float
        Standard deviation of the line-tension fluctuations (3 sigma are allowed for).
    """
    perim = 1.5 * 2 * np.sqrt(2 * np.sqrt(3) * max_area)  # 1.5 x a regular hexagon's
    tension = max(abs(params.line_tension), abs(params.boundary)) + 3 * noise_amplitude
    k_max = (
        2 * params.area_elasticity * max_area
        + params.contractility * (12 + 2 * perim / (4 * min_length))
        + 4 * tension / min_length
    )
    return params.friction / k_max


def check_dt(dt, params: VertexParams, **limits) -> float:
    """Return ``dt`` as float; raise InputError if it is not positive or not stable."""
    dt = check_positive(dt, name="dt")
    limit = max_stable_dt(params, **limits)
    if dt > limit:
        raise InputError(
            f"dt={dt:g} is above the stable time step {limit:.3g} for these parameters "
            f"(K={params.area_elasticity:g}, Lambda={params.line_tension:g}, "
            f"Gamma={params.contractility:g}, eta={params.friction:g}, "
            f"max area {limits.get('max_area')}, T1 threshold {limits.get('min_length')}); "
            f"use dt <= {limit:.3g}"
        )
    return dt


def euler_step(mesh: Mesh, params: VertexParams, dt: float) -> np.ndarray:
    """Advance vertex positions by one explicit Euler step (in place); return the forces."""
    f = forces(mesh, params)
    mesh.pos += (dt / params.friction) * f
    mesh.time += dt
    return f


def update_noise(
    mesh: Mesh, dt: float, *, amplitude: float, persistence: float, rng: np.random.Generator
) -> None:
    """Advance the line-tension fluctuations (Ornstein-Uhlenbeck, exact update, in place)."""
    if amplitude <= 0:
        return
    decay = np.exp(-dt / persistence)
    kick = amplitude * np.sqrt(1 - decay**2)
    inner = mesh.face >= 0
    mesh.noise = np.where(inner, mesh.noise * decay + kick * rng.standard_normal(len(inner)), 0.0)


def resolve_short_edges(
    mesh: Mesh, *, threshold: float, new_length: float, min_sides: int = 3, after_op=None
) -> list[tuple[tuple[int, int, int, int], tuple[int, int, int, int]]]:
    """Apply T1 transitions (or boundary vertex merges) to edges shorter than ``threshold``.

    Edges are visited shortest first. An edge between two three-fold vertices
    undergoes a T1; an edge with a two-fold (boundary) end loses that vertex. An
    edge where neither is allowed (an edge of a triangle, or one whose T1 would
    make two cells meet twice) is stretched back to ``threshold`` so that it
    cannot collapse. T1s never leave a cell with fewer than ``min_sides`` sides.
    One lookup index serves all T1s of a call: an edge touching a vertex or face
    already changed in this call waits for the next call, which keeps the cost
    per T1 independent of the sheet size. ``after_op(mesh, kind)`` is called
    after every operation (invariant checks).

    Returns
    -------
    list of ((P, Q, R, S), (nP, nQ, nR, nS))
        For every T1 performed: the faces that lost (P, Q) and gained (R, S) a
        neighbour, and their numbers of neighbours just before (-1 for the outside).
    """
    _, length = mesh.edge_vectors()
    cand = np.flatnonzero((length < threshold) & (mesh.srce < mesh.trgt))
    if cand.size == 0:
        return []
    cand = cand[np.argsort(length[cand], kind="stable")]
    index = Index(mesh, vertices=np.concatenate([mesh.srce[cand], mesh.trgt[cand]]))
    busy_v, busy_f = set(), set()
    done = []
    for h in cand.tolist():
        a, b = int(mesh.srce[h]), int(mesh.trgt[h])
        out_a, out_b = index.out(a), index.out(b)
        around = set(mesh.face[out_a].tolist()) | set(mesh.face[out_b].tolist())
        if a in busy_v or b in busy_v or around & busy_f:
            continue  # touched by an earlier operation of this call: next time
        d = mesh.pos[b] - mesh.pos[a]
        ok = False
        if len(out_a) == 3 and len(out_b) == 3:
            before = {f: (n_neighbors_of(mesh, index, f) if f >= 0 else -1) for f in around}
            faces = t1(mesh, h, new_length=new_length, min_sides=min_sides, index=index)
            if faces is not None:
                ok = True
                done.append((faces, tuple(before[f] for f in faces)))
                busy_v |= {a, b}
                busy_f |= set(faces)
                if after_op is not None:
                    after_op(mesh, "t1")
        else:
            v = a if len(out_a) == 2 else b if len(out_b) == 2 else -1
            ok = v >= 0 and merge_vertex(mesh, v)
            if ok:
                if after_op is not None:
                    after_op(mesh, "merge")
                break  # arrays were compacted: the remaining edges wait for the next call
        if not ok:  # blocked edge (e.g. of a triangle): keep it from collapsing
            mid = 0.5 * (mesh.pos[a] + mesh.pos[b])
            unit = d / max(np.hypot(*d), 1e-12)
            mesh.pos[a], mesh.pos[b] = mid - 0.5 * threshold * unit, mid + 0.5 * threshold * unit
    return done
