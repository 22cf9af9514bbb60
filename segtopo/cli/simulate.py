"""``segtopo simulate growing|t1``: the paper's vertex-model experiments.

``segtopo simulate growing --cells N --seed S -o OUTDIR`` grows a tissue from one
cell to N cells; ``segtopo simulate t1 --cells N --steps K --seed S -o OUTDIR``
runs a non-dividing sheet of >= N hexagons for K steps with line-tension noise.
Both write ``tracks.csv``, ``divisions.csv``, ``t1.csv``, ``sigma.csv``,
``sigma_fit.json``, ``a_n.csv``, ``cedh.csv``, the event logs, ``config.json``
``frames/maskTTT.tif`` (label = track id) and ``summary.png``, with progress on stderr.
"""

from __future__ import annotations

import sys
from pathlib import Path

from segtopo._validate import InputError


def register(subparsers):
    """Add the ``simulate`` subcommand (experiments ``growing`` and ``t1``)."""
    p = subparsers.add_parser(
        "simulate", help="run a vertex-model experiment (growing tissue, T1-only tissue)",
        description="Vertex-model simulations whose frames go through the same tables and "
        "statistics as images: CEDH, sigma_n with its exponential fit, a_n^+/a_n^-.")
    sub = p.add_subparsers(dest="experiment", metavar="EXPERIMENT", parser_class=type(p))
    g = sub.add_parser("growing", help="grow a tissue from one cell",
                       description="Grow a tissue from a single cell until it has N cells.")
    g.add_argument("--cells", type=int, default=1000, metavar="N",
                   help="stop at the first frame with >= N cells (default 1000)")
    g.add_argument("--cycle-time", type=float, default=20.0, help="mean cell cycle (default 20)")
    g.add_argument("--division-axis", default="long", choices=("long", "random"),
                   help="division line perpendicular to the long axis, or random (default long)")
    g.add_argument("--dt", type=float, default=0.03, help="time step (default 0.03)")
    g.add_argument("--frame-every", type=int, default=60, metavar="K",
                   help="steps between frames (default 60)")
    g.add_argument("--min-sides", type=int, default=3, choices=(3, 4),
                   help="T1s may make triangles, small ones are extruded (3, default), or "
                   "T1s never make triangles and no cell is lost (4)")
    _common(g)
    g.set_defaults(func=run_simulate)

    t = sub.add_parser("t1", help="non-dividing hexagonal sheet with T1 transitions",
                       description="A sheet of >= N regular hexagons that never divides and "
                       "rearranges through active line-tension noise.")
    t.add_argument("--cells", type=int, default=100, metavar="N",
                   help="minimum number of hexagons (default 100)")
    t.add_argument("--steps", type=int, default=20000, metavar="K",
                   help="number of time steps (default 20000)")
    t.add_argument("--noise", type=float, default=0.1,
                   help="line-tension fluctuation amplitude (default 0.1)")
    t.add_argument("--persistence", type=float, default=2.0,
                   help="correlation time of the fluctuations (default 2)")
    t.add_argument("--dt", type=float, default=0.02, help="time step (default 0.02)")
    t.add_argument("--frame-every", type=int, default=100, metavar="K",
                   help="steps between frames (default 100)")
    t.add_argument("--min-sides", type=int, default=4, choices=(3, 4),
                   help="T1s never make triangles and no cell is lost (4, default), or they "
                   "may and small triangles are extruded (3)")
    _common(t)
    t.set_defaults(func=run_simulate)
    p.set_defaults(func=lambda args: _missing(p))


def _missing(p) -> int:
    p.print_help(sys.stderr)
    return 2


def _common(p):
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder")
    p.add_argument("--pixel-size", type=float, default=0.08,
                   help="simulation length units per pixel of the frames (default 0.08)")
    p.add_argument("--no-frames", action="store_true", help="do not write frames/*.tif")
    p.add_argument("--no-figures", action="store_true", help="do not write summary.png")
    p.add_argument("--check", default="frame", choices=("op", "step", "frame", "never"),
                   help="when to verify the topological invariants (default frame)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run_simulate(args) -> int:
    """Run the experiment, write its outputs, print a summary; return the exit code."""
    from segtopo.vertex.experiments import grow, t1_tissue
    from segtopo.vertex.tables import PUBLISHED_CEDH, cedh_last, l1_distance, write_outputs

    if args.cells < 1:
        raise InputError(f"--cells must be >= 1, got {args.cells}")
    common = dict(seed=args.seed, dt=args.dt, frame_every=args.frame_every, check=args.check,
                  min_sides=args.min_sides)
    if args.experiment == "growing":
        result = grow(args.cells, cycle_time=args.cycle_time, division_axis=args.division_axis,
                      progress=not args.quiet, **common)
    else:
        result = t1_tissue(args.cells, n_steps=args.steps, noise_amplitude=args.noise,
                           noise_persistence=args.persistence, progress=not args.quiet,
                           **common)

    def bar(done, total):
        if not args.quiet:
            print(f"\rframes: {done}/{total}", end="" if done < total else "\n",
                  file=sys.stderr, flush=True)

    tables = write_outputs(result, args.output, pixel_size=args.pixel_size,
                           frames=not args.no_frames, progress=bar)
    if not args.no_figures:
        from segtopo._atomic import save_figure
        from segtopo.figures.vertex import plot_simulation

        save_figure(Path(args.output) / "summary.png",
                    plot_simulation(tables, title=f"vertex model: {args.experiment}, "
                                    f"seed {args.seed}"))
    fit = tables["sigma_fit"]
    last = cedh_last(tables["cedh"])
    print(f"{result.message}; {len(result.division_events)} divisions, "
          f"{len(result.t1_events)} T1 transitions, {len(result.t2_events)} extrusions")
    print("final CEDH (interior cells): " + ", ".join(
        f"{n}: {f:.3f}" for n, f in last.items() if f > 0) +
        f"; L1 to the published pooled CEDH {l1_distance(last, PUBLISHED_CEDH):.3f}")
    if args.experiment == "growing":
        print(f"sigma_n fit: lambda = {fit['lambda']:.3g} "
              f"[{fit['lambda_ci_low']:.3g}, {fit['lambda_ci_high']:.3g}] ({fit['message']})")
    print(f"outputs in {args.output}")
    return 0 if result.success else 1
