"""Vertex-model energy and forces (Farhadifar et al. 2007 form), vectorised over half-edges.

.. math::

    E = \\sum_c \\frac{K}{2} (A_c - A^0_c)^2 + \\sum_{ij} \\Lambda_{ij} l_{ij}
        + \\sum_c \\frac{\\Gamma}{2} L_c^2

Each edge's line tension is split over its two half-edges: ``line_tension / 2``
plus the half-edge's active fluctuation on the cell side, and
``boundary_tension - line_tension / 2`` on the outside side of boundary edges
(so a boundary edge carries ``boundary_tension`` in total). Forces are the
exact negative gradient, accumulated per vertex with ``np.bincount``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from segtopo._validate import InputError, check_positive
from segtopo.vertex.mesh import Mesh, cross


@dataclass(frozen=True)
class VertexParams:
    """Mechanical parameters (defaults: Farhadifar 2007 case I, units K = A0 = 1).

    Attributes
    ----------
    area_elasticity : float
        K > 0.
    line_tension : float
        Lambda of inner edges (any sign; 0.12 by default).
    contractility : float
        Gamma >= 0 (perimeter contractility; 0.04 by default).
    boundary_tension : float or None
        Total line tension of a boundary edge (default: ``line_tension``).
    friction : float
        eta > 0 in the overdamped equation ``eta dr/dt = F``.
    """

    area_elasticity: float = 1.0
    line_tension: float = 0.12
    contractility: float = 0.04
    boundary_tension: float | None = None
    friction: float = 1.0

    def __post_init__(self):
        check_positive(self.area_elasticity, name="area_elasticity (K)")
        check_positive(self.contractility, name="contractility (Gamma)", allow_zero=True)
        check_positive(self.friction, name="friction (eta)")
        for name in ("line_tension", "boundary_tension"):
            v = getattr(self, name)
            if v is not None and not np.isfinite(float(v)):
                raise InputError(f"{name} must be a finite number, got {v!r}")

    @property
    def boundary(self) -> float:
        """Total line tension of a boundary edge."""
        return self.line_tension if self.boundary_tension is None else self.boundary_tension

    def as_dict(self) -> dict:
        """Return the parameters as a plain dict (for config files)."""
        return asdict(self)


def half_edge_tension(mesh: Mesh, params: VertexParams) -> np.ndarray:
    """(H,) float: line tension carried by each half-edge (fluctuation included)."""
    inner = mesh.face >= 0
    return np.where(
        inner, 0.5 * params.line_tension + mesh.noise, params.boundary - 0.5 * params.line_tension
    )


def energy(mesh: Mesh, params: VertexParams) -> float:
    """Return the total energy of the sheet (active fluctuations included)."""
    _, length = mesh.edge_vectors()
    area = mesh.areas()
    perim = mesh.perimeters()
    e_area = 0.5 * params.area_elasticity * np.sum((area - mesh.target_area) ** 2)
    e_perim = 0.5 * params.contractility * np.sum(perim**2)
    return float(e_area + e_perim + np.sum(half_edge_tension(mesh, params) * length))


def forces(mesh: Mesh, params: VertexParams) -> np.ndarray:
    """Return the (V, 2) forces ``-dE/dr`` on the vertices, columns (y, x).

    One pass over the half-edge arrays; no Python loop over cells or vertices.
    """
    ps, pt = mesh.pos[mesh.srce], mesh.pos[mesh.trgt]
    d = pt - ps
    length = np.sqrt(np.einsum("ij,ij->i", d, d))
    unit = d / length[:, None]
    inner = mesh.face >= 0
    f = np.where(inner, mesh.face, 0)
    nf = mesh.n_cells
    area = 0.5 * np.bincount(f, weights=np.where(inner, cross(ps, pt), 0.0), minlength=nf)
    perim = np.bincount(f, weights=np.where(inner, length, 0.0), minlength=nf)
    w_area = np.where(inner, params.area_elasticity * (area - mesh.target_area)[f], 0.0)
    w_len = half_edge_tension(mesh, params) + np.where(inner, params.contractility * perim[f], 0.0)
    # dE/dr_srce and dE/dr_trgt of each half-edge's terms (area: shoelace term)
    g_s = -w_len[:, None] * unit + 0.5 * w_area[:, None] * np.column_stack([-pt[:, 1], pt[:, 0]])
    g_t = w_len[:, None] * unit + 0.5 * w_area[:, None] * np.column_stack([ps[:, 1], -ps[:, 0]])
    nv = len(mesh.pos)
    grad = np.empty((nv, 2))
    for k in range(2):
        grad[:, k] = np.bincount(mesh.srce, weights=g_s[:, k], minlength=nv) + np.bincount(
            mesh.trgt, weights=g_t[:, k], minlength=nv
        )
    return -grad
