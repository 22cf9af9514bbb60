"""The paper's two vertex-model experiments: a growing tissue and a T1-only tissue.

:func:`simulate` is the loop both share: active noise, growth of target areas,
an Euler step, T1 transitions on short edges, divisions of cells whose cycle
is over, and one *snapshot* (a "frame") every ``frame_every`` steps. Every
division and T1 is logged as it happens, with the polygon classes involved.
:func:`grow` starts from one hexagonal cell and runs until the sheet has
``n_cells`` cells; :func:`t1_tissue` starts from at least ``n_cells`` regular
hexagons that never divide and keep rearranging through line-tension noise.
"""

from __future__ import annotations

import sys
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd

from segtopo._validate import InputError, check_choice, check_positive
from segtopo.vertex.dynamics import (
    check_dt,
    euler_step,
    resolve_short_edges,
    update_noise,
)
from segtopo.vertex.energy import VertexParams
from segtopo.vertex.mesh import Mesh, check_mesh, hexagonal_sheet, single_cell, topology_problems
from segtopo.vertex.topology_ops import divide, division_direction, remove_triangle

CHECKS = ("op", "step", "frame", "never")
"""When :func:`simulate` verifies the invariants: after every operation, every step,
every frame, or never."""


@dataclass
class Snapshot:
    """The sheet at one recorded frame (arrays copied)."""

    frame: int
    step: int
    time: float
    pos: np.ndarray
    srce: np.ndarray
    trgt: np.ndarray
    face: np.ndarray
    track_id: np.ndarray
    parent_track_id: np.ndarray


@dataclass
class SimulationResult:
    """What :func:`simulate` returns (the one result object of this stage).

    Attributes
    ----------
    mesh : Mesh
        The final sheet.
    snapshots : list of Snapshot
        One per frame, frames 0, 1, 2, ...
    division_events : DataFrame
        One row per division as it happened: ``step``, ``time``, ``frame`` (first frame
        of the daughters), ``parent_track_id``, ``daughter_a``, ``daughter_b``,
        ``n_neighbors`` and ``n_sides`` of the mother at the division, ``n_a``, ``n_b``
        (daughters' neighbour counts just after it), ``y``, ``x``.
    t1_events : DataFrame
        One row per T1 as it happened: ``step``, ``time``, ``frame`` (first frame after
        it), ``lost_a``, ``lost_b`` (track ids of the cells that stopped touching,
        0 = the outside), ``gained_a``, ``gained_b``, and their neighbour counts before
        the T1: ``n_lost_a``, ``n_lost_b``, ``n_gained_a``, ``n_gained_b`` (-1 for the
        outside).
    t2_events : DataFrame
        One row per extruded triangle: ``step``, ``time``, ``frame``, ``track_id``.
    config : dict
        The resolved settings of the run.
    success : bool
    message : str
    """

    mesh: Mesh
    snapshots: list = field(default_factory=list)
    division_events: pd.DataFrame | None = None
    t1_events: pd.DataFrame | None = None
    t2_events: pd.DataFrame | None = None
    config: dict = field(default_factory=dict)
    success: bool = True
    message: str = ""


def _snapshot(mesh: Mesh, frame: int, step: int) -> Snapshot:
    return Snapshot(frame, step, mesh.time, mesh.pos.copy(), mesh.srce.copy(),
                    mesh.trgt.copy(), mesh.face.copy(), mesh.track_id.copy(),
                    mesh.parent_track_id.copy())


class _Progress:
    """A one-line progress report on stderr (only when asked for)."""

    def __init__(self, enabled: bool, label: str):
        self.enabled, self.label, self.last = enabled, label, -1

    def update(self, done: float, text: str) -> None:
        pct = int(100 * min(done, 1.0))
        if self.enabled and pct != self.last:
            self.last = pct
            print(f"\r{self.label}: {pct:3d}% {text}", end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr, flush=True)


def simulate(
    mesh: Mesh,
    *,
    params: VertexParams | None = None,
    dt: float = 0.02,
    n_steps: int | None = None,
    max_cells: int | None = None,
    frame_every: int = 50,
    t1_threshold: float = 0.05,
    t1_length: float | None = None,
    t2_area: float = 0.01,
    min_sides: int = 4,
    noise_amplitude: float = 0.0,
    noise_persistence: float = 1.0,
    grow: bool = False,
    newborn_area: float = 1.0,
    cycle_time: float = 20.0,
    cycle_cv: float = 0.2,
    stall_ratio: float = 0.35,
    division_axis: str = "long",
    seed: int = 0,
    check: str = "frame",
    max_steps: int = 10_000_000,
    progress: bool = False,
) -> SimulationResult:
    """Run the vertex model from ``mesh`` (the input is not modified).

    Parameters
    ----------
    mesh : Mesh
        Starting sheet; its invariants are checked first.
    params : VertexParams, optional
        Mechanics (default: Farhadifar 2007 case I).
    dt : float
        Time step; refused above :func:`~segtopo.vertex.dynamics.max_stable_dt`.
    n_steps : int, optional
        Number of steps (required unless ``max_cells`` is given).
    max_cells : int, optional
        Stop at the first frame with at least this many cells.
    frame_every : int
        Steps between recorded frames.
    t1_threshold, t1_length : float
        Edges shorter than ``t1_threshold`` undergo a T1; the new edge is
        ``t1_length`` long (default 1.5 x threshold).
    t2_area : float
        Triangular cells smaller than this are extruded (T2: collapsed to a vertex;
        their track ends without daughters).
    min_sides : int
        T1 transitions and divisions never make cells with fewer sides (3 or 4; with
        4, no triangles arise and no cell is ever extruded).
    noise_amplitude, noise_persistence : float
        Standard deviation and correlation time of the line-tension fluctuations.
    grow : bool
        Cells grow (target area rising linearly from ``newborn_area`` to twice that
        over their cycle) and divide at the end of it.
    newborn_area, cycle_time, cycle_cv : float
        Growth law; cycle durations are normal (mean ``cycle_time``, coefficient of
        variation ``cycle_cv``) clipped to [0.5, 1.5] x the mean.
    stall_ratio : float
        Contact inhibition: a cell's cycle (and growth) pauses while its area is below
        ``stall_ratio`` x its target area, so that the crowded centre of a growing
        sheet stops growing instead of being crushed.
    division_axis : {"long", "random"}
        Division line perpendicular to the long axis, or of random orientation.
    seed : int
        Seed of ``np.random.default_rng``; results are deterministic given it.
    check : {"op", "step", "frame", "never"}
        When to verify the topological invariants (a violation raises RuntimeError).
    max_steps : int
        Safety cap on the number of steps when running to ``max_cells``.
    progress : bool
        Print a progress line on stderr.

    Returns
    -------
    SimulationResult
    """
    params = VertexParams() if params is None else params
    (dt, n_steps, frame_every, t1_threshold, t1_length, noise_amplitude, noise_persistence,
     newborn_area, cycle_time, cycle_cv, stall_ratio) = _check_simulation_options(
        mesh, params, dt=dt, n_steps=n_steps, max_cells=max_cells, frame_every=frame_every,
        t1_threshold=t1_threshold, t1_length=t1_length, min_sides=min_sides,
        noise_amplitude=noise_amplitude, noise_persistence=noise_persistence, grow=grow,
        newborn_area=newborn_area, cycle_time=cycle_time, cycle_cv=cycle_cv,
        stall_ratio=stall_ratio, division_axis=division_axis, check=check)
    rng = np.random.default_rng(seed)
    mesh = mesh.copy()
    config = {
        "params": params.as_dict(), "dt": dt, "n_steps": n_steps, "max_cells": max_cells,
        "frame_every": frame_every, "t1_threshold": t1_threshold, "t1_length": t1_length,
        "t2_area": t2_area,
        "min_sides": min_sides,
        "noise_amplitude": noise_amplitude, "noise_persistence": noise_persistence,
        "grow": grow, "newborn_area": newborn_area, "cycle_time": cycle_time,
        "cycle_cv": cycle_cv, "stall_ratio": stall_ratio, "division_axis": division_axis,
        "seed": seed, "check": check,
    }

    def draw_cycles(k):
        c = cycle_time * (1 + cycle_cv * rng.standard_normal(k))
        return np.clip(c, 0.5 * cycle_time, 1.5 * cycle_time)

    if grow:
        mesh.cycle_time = draw_cycles(mesh.n_cells)
        # start at a random phase so that the first cells do not divide in lockstep
        mesh.phase = rng.uniform(0, 0.5, mesh.n_cells)
    if noise_amplitude > 0:
        mesh.noise = np.where(mesh.face >= 0, noise_amplitude * rng.standard_normal(
            len(mesh.face)), 0.0)

    def after_op(m, kind):
        if check == "op":
            check_mesh(m, context=f"after {kind} at t={m.time:.4g}")

    snapshots = [_snapshot(mesh, 0, 0)]
    div_rows, t1_rows, t2_rows = [], [], []
    next_track = int(mesh.track_id.max()) + 1
    bar = _Progress(progress, "simulate")
    step = 0
    stop_steps = n_steps if n_steps is not None else max_steps
    while step < stop_steps:
        step += 1
        update_noise(mesh, dt, amplitude=noise_amplitude, persistence=noise_persistence,
                     rng=rng)
        if grow:
            _advance_cycles(mesh, dt, stall_ratio=stall_ratio, newborn_area=newborn_area)
        euler_step(mesh, params, dt)
        frame_next = len(snapshots)
        _t1_and_t2(mesh, step, frame_next, t1_rows, t2_rows, t1_threshold=t1_threshold,
                   t1_length=t1_length, t2_area=t2_area, min_sides=min_sides, after_op=after_op)
        if grow:
            next_track = _divide_ready(mesh, rng, step, frame_next, div_rows, next_track,
                                       division_axis=division_axis, newborn_area=newborn_area,
                                       draw_cycles=draw_cycles, after_op=after_op)
        if check == "step":
            check_mesh(mesh, context=f"step {step}")
        done = max_cells is not None and mesh.n_cells >= max_cells
        if step % frame_every == 0 or done or step == stop_steps:
            if check == "frame":
                check_mesh(mesh, context=f"frame {len(snapshots)}")
            snapshots.append(_snapshot(mesh, len(snapshots), step))
        if done:
            break
        frac = step / n_steps if n_steps is not None else mesh.n_cells / max_cells
        bar.update(frac, f"step {step}, {mesh.n_cells} cells")
    bar.close()
    return _simulation_result(mesh, snapshots, div_rows, t1_rows, t2_rows, config, step,
                              max_cells)


def _check_simulation_options(mesh, params, *, dt, n_steps, max_cells, frame_every,
                              t1_threshold, t1_length, min_sides, noise_amplitude,
                              noise_persistence, grow, newborn_area, cycle_time, cycle_cv,
                              stall_ratio, division_axis, check):
    """The options of :func:`simulate`, checked and converted, and the starting sheet checked.

    Returns ``(dt, n_steps, frame_every, t1_threshold, t1_length, noise_amplitude,
    noise_persistence, newborn_area, cycle_time, cycle_cv, stall_ratio)``.
    """
    check_choice(check, CHECKS, name="check")
    check_choice(division_axis, ("long", "random"), name="division_axis")
    t1_threshold = check_positive(t1_threshold, name="t1_threshold")
    t1_length = 1.5 * t1_threshold if t1_length is None else check_positive(
        t1_length, name="t1_length")
    if t1_length <= t1_threshold:
        raise InputError(
            f"t1_length={t1_length:g} must exceed t1_threshold={t1_threshold:g}, otherwise new "
            "edges are immediately flipped back; use e.g. 1.5 x the threshold"
        )
    noise_amplitude = check_positive(noise_amplitude, name="noise_amplitude", allow_zero=True)
    noise_persistence = check_positive(noise_persistence, name="noise_persistence")
    frame_every = int(check_positive(frame_every, name="frame_every"))
    check_choice(min_sides, (3, 4), name="min_sides")
    if n_steps is None and max_cells is None:
        raise InputError("give n_steps or max_cells (when to stop)")
    if n_steps is not None:
        n_steps = int(check_positive(n_steps, name="n_steps"))
    if grow:
        newborn_area = check_positive(newborn_area, name="newborn_area")
        cycle_time = check_positive(cycle_time, name="cycle_time")
        cycle_cv = check_positive(cycle_cv, name="cycle_cv", allow_zero=True)
        stall_ratio = check_positive(stall_ratio, name="stall_ratio", allow_zero=True)
        if 0.5 * cycle_time <= frame_every * dt:
            raise InputError(
                f"frames are {frame_every * dt:g} time units apart but cells may divide "
                f"{0.5 * cycle_time:g} after birth; lower frame_every or raise cycle_time so "
                "that every cell is seen in at least one frame"
            )
    max_area = 2 * newborn_area if grow else float(np.max(mesh.target_area, initial=1.0))
    dt = check_dt(dt, params, max_area=max_area, min_length=t1_threshold,
                  noise_amplitude=noise_amplitude)
    problems = topology_problems(mesh)
    if problems:
        raise InputError(f"the starting tissue has broken topology: {problems[0]}")
    if np.any(mesh.target_area <= 0):
        raise InputError("target areas must be > 0; check the starting tissue")
    return (dt, n_steps, frame_every, t1_threshold, t1_length, noise_amplitude,
            noise_persistence, newborn_area, cycle_time, cycle_cv, stall_ratio)


def _advance_cycles(mesh, dt, *, stall_ratio, newborn_area):
    """Growth: cells not squeezed below ``stall_ratio`` x their target area advance."""
    free = mesh.areas() >= stall_ratio * mesh.target_area
    mesh.phase = np.where(free, mesh.phase + dt / mesh.cycle_time, mesh.phase)
    mesh.target_area = newborn_area * (1 + np.minimum(mesh.phase, 1.0))


def _t1_and_t2(mesh, step, frame_next, t1_rows, t2_rows, *, t1_threshold, t1_length, t2_area,
               min_sides, after_op):
    """One step's T1 transitions on short edges and T2 extrusions of small triangles, logged."""
    # T1 transitions: classes before the operations
    events = resolve_short_edges(mesh, threshold=t1_threshold, new_length=t1_length,
                                 min_sides=min_sides, after_op=after_op)
    for faces, classes in events:
        tracks = [int(mesh.track_id[f]) if f >= 0 else 0 for f in faces]
        t1_rows.append([step, mesh.time, frame_next, *tracks, *classes])
    small = np.flatnonzero((mesh.n_sides() == 3) & (mesh.areas() < t2_area))
    for c in small[::-1].tolist():  # highest id first: lower ids do not shift
        tid = int(mesh.track_id[c])
        if remove_triangle(mesh, c):
            t2_rows.append([step, mesh.time, frame_next, tid])
            after_op(mesh, "T2")


def _divide_ready(mesh, rng, step, frame_next, div_rows, next_track, *, division_axis,
                  newborn_area, draw_cycles, after_op) -> int:
    """Divide the cells whose cycle is over, logged; returns the next free track id."""
    ready = np.flatnonzero(mesh.phase >= 1.0)
    if ready.size:
        n_now = mesh.n_neighbors()
        n_sides = mesh.n_sides()
        centre = mesh.centroids()
    for c in ready.tolist():
        new = None
        for attempt in range(4):  # the chosen axis, then random ones
            axis = division_axis if attempt == 0 else "random"
            new = divide(mesh, c, division_direction(mesh, c, axis=axis, rng=rng))
            if new is not None:
                break
        if new is None:
            mesh.phase[c] -= 0.02  # retry a little later (random axis next time)
            continue
        mother = int(mesh.track_id[c])
        mesh.track_id[[c, new]] = [next_track, next_track + 1]
        mesh.parent_track_id[[c, new]] = mother
        mesh.birth_time[[c, new]] = mesh.time
        mesh.cycle_time[[c, new]] = draw_cycles(2)
        mesh.phase[[c, new]] = 0.0
        mesh.target_area[[c, new]] = newborn_area
        nn_after = mesh.n_neighbors()
        div_rows.append([step, mesh.time, frame_next, mother, next_track,
                         next_track + 1, int(n_now[c]), int(n_sides[c]),
                         int(nn_after[c]), int(nn_after[new]), *centre[c]])
        next_track += 2
        after_op(mesh, "division")
    return next_track


def _simulation_result(mesh, snapshots, div_rows, t1_rows, t2_rows, config, step,
                       max_cells) -> SimulationResult:
    """The :class:`SimulationResult` of a finished run (its event tables and verdict)."""
    success, message = True, f"{step} steps, {mesh.n_cells} cells, {len(snapshots)} frames"
    if max_cells is not None and mesh.n_cells < max_cells:
        success = False
        message = f"stopped after {step} steps with {mesh.n_cells} < {max_cells} cells"
    div_cols = ["step", "time", "frame", "parent_track_id", "daughter_a", "daughter_b",
                "n_neighbors", "n_sides", "n_a", "n_b", "y", "x"]
    t1_cols = ["step", "time", "frame", "lost_a", "lost_b", "gained_a", "gained_b",
               "n_lost_a", "n_lost_b", "n_gained_a", "n_gained_b"]
    return SimulationResult(
        mesh=mesh,
        snapshots=snapshots,
        division_events=pd.DataFrame(div_rows, columns=div_cols),
        t1_events=pd.DataFrame(t1_rows, columns=t1_cols),
        t2_events=pd.DataFrame(t2_rows, columns=["step", "time", "frame", "track_id"]),
        config=config,
        success=success,
        message=message,
    )


@dataclass(frozen=True)
class GrowingConfig:
    """Settings of :func:`grow` (its keyword arguments)."""

    n_cells: int = 1000
    seed: int = 0
    dt: float = 0.03
    frame_every: int = 60
    cycle_time: float = 20.0
    cycle_cv: float = 0.2
    stall_ratio: float = 0.35
    division_axis: str = "long"
    t1_threshold: float = 0.05
    min_sides: int = 3
    noise_amplitude: float = 0.0
    check: str = "frame"


@dataclass(frozen=True)
class T1Config:
    """Settings of :func:`t1_tissue` (its keyword arguments)."""

    n_cells: int = 100
    n_steps: int = 20000
    seed: int = 0
    dt: float = 0.02
    frame_every: int = 100
    t1_threshold: float = 0.05
    min_sides: int = 4
    noise_amplitude: float = 0.1
    noise_persistence: float = 2.0
    check: str = "frame"


def grow(n_cells: int = GrowingConfig.n_cells, *, params: VertexParams | None = None,
         progress=False, **options) -> SimulationResult:
    """Grow a tissue from one hexagonal cell until it has ``n_cells`` cells.

    Parameters
    ----------
    n_cells : int
        Stop at the first frame with at least this many cells (>= 2).
    params : VertexParams, optional
    progress : bool
        Print progress on stderr.
    **options
        Any field of :class:`GrowingConfig` (``seed``, ``dt``, ``frame_every``,
        ``cycle_time``, ``cycle_cv``, ``stall_ratio``, ``division_axis``,
        ``t1_threshold``, ``min_sides``, ``noise_amplitude``, ``check``).

    Returns
    -------
    SimulationResult
    """
    n_cells = int(check_positive(n_cells, name="n_cells"))
    if n_cells < 2:
        raise InputError(f"n_cells must be >= 2 for a growing tissue, got {n_cells}")
    cfg = _config(GrowingConfig, dict(options, n_cells=n_cells))
    opts = asdict(cfg)
    opts.pop("n_cells")
    res = simulate(single_cell(area=1.0), params=params, max_cells=n_cells, grow=True,
                   progress=progress, **opts)
    res.config["experiment"] = "growing"
    return res


def t1_tissue(n_cells: int = T1Config.n_cells, *, params: VertexParams | None = None,
              progress=False, **options) -> SimulationResult:
    """Run a non-proliferating sheet of at least ``n_cells`` hexagons with tension noise.

    Parameters
    ----------
    n_cells : int
        Minimum number of hexagons of the starting sheet (a near-square patch).
    params : VertexParams, optional
    progress : bool
    **options
        Any field of :class:`T1Config` (``n_steps``, ``seed``, ``dt``, ``frame_every``,
        ``t1_threshold``, ``min_sides``, ``noise_amplitude``, ``noise_persistence``,
        ``check``).

    Returns
    -------
    SimulationResult
    """
    n_cells = int(check_positive(n_cells, name="n_cells"))
    cfg = _config(T1Config, dict(options, n_cells=n_cells))
    opts = asdict(cfg)
    sheet = hexagonal_sheet(opts.pop("n_cells"), area=1.0)
    res = simulate(sheet, params=params, progress=progress, **opts)
    res.config["experiment"] = "t1"
    return res


def _config(cls, options: dict):
    valid = list(cls.__dataclass_fields__)
    unknown = [k for k in options if k not in valid]
    if unknown:
        raise InputError(
            f"unknown option(s) {', '.join(map(repr, unknown))}; valid options are: "
            f"{', '.join(valid)}"
        )
    return cls(**options)


EXPERIMENTS = {"growing": grow, "t1": t1_tissue}
"""The experiments by name (``segtopo simulate NAME``, scene ``[simulate] experiment``)."""


def run_experiment(name: str, *, params=None, progress: bool = False, **options):
    """Run experiment ``name`` ("growing" or "t1") with the options of its config class.

    Parameters
    ----------
    name : str
        A key of :data:`EXPERIMENTS`.
    params : VertexParams or dict, optional
        Mechanics; a dict takes the fields of :class:`VertexParams`.
    progress : bool
    **options
        Fields of :class:`GrowingConfig` or :class:`T1Config` (``n_cells``, ``seed``, ...).

    Returns
    -------
    SimulationResult
    """
    check_choice(name, EXPERIMENTS, name="experiment")
    if isinstance(params, dict):
        valid = list(VertexParams.__dataclass_fields__)
        unknown = [k for k in params if k not in valid]
        if unknown:
            raise InputError(
                f"unknown vertex parameter(s) {', '.join(map(repr, unknown))}; valid "
                f"parameters are: {', '.join(valid)}"
            )
        params = VertexParams(**params)
    return EXPERIMENTS[name](params=params, progress=progress, **options)
