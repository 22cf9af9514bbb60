"""A compact, vectorised 2D vertex model (Farhadifar et al. 2007) and the paper's experiments."""

from segtopo.vertex.energy import VertexParams, energy, forces
from segtopo.vertex.experiments import (
    EXPERIMENTS,
    GrowingConfig,
    SimulationResult,
    T1Config,
    grow,
    run_experiment,
    simulate,
    t1_tissue,
)
from segtopo.vertex.mesh import Mesh, hexagonal_sheet, single_cell, topology_problems
from segtopo.vertex.tables import rasterise, simulation_tables, write_outputs

__all__ = [
    "EXPERIMENTS",
    "GrowingConfig",
    "Mesh",
    "SimulationResult",
    "T1Config",
    "VertexParams",
    "energy",
    "forces",
    "grow",
    "hexagonal_sheet",
    "rasterise",
    "run_experiment",
    "simulate",
    "simulation_tables",
    "single_cell",
    "t1_tissue",
    "topology_problems",
    "write_outputs",
]
