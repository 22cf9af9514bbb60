"""Synthetic epithelia with known answers: lattices, Voronoi tissues, noisy images, movies.

Every function is deterministic given ``seed`` and returns plain arrays and DataFrames
(bundled in a small frozen dataclass, like trackpy's ``artificial`` module). Images are
never square by default, so a swapped axis cannot pass a test unnoticed.

Geometry
--------
A tissue is the Voronoi diagram of a set of *seeds* inside a box that is larger than the
field of view (so the cells in view are not shaped by the box). The box is handled
exactly by mirroring the seeds across its four sides; every region is then a bounded
convex polygon. All per-cell geometry (area, centroid, edges, neighbours) is computed
from the ridges of :class:`scipy.spatial.Voronoi`, vectorised over ridges.

*True polygon class* (``n_neighbors``): the number of Voronoi edges of the cell longer
than ``edge_epsilon`` (default 0.01 px, numerical degeneracy only). For cells cut by the
image edge, only edges that cross the field of view (the box spanned by the pixel
centres) are counted, as an image can show no more. ``min_edge_length`` is the cell's
shortest Voronoi edge in view, *including* edges shorter than ``edge_epsilon`` (so a cell
at a four-fold vertex has ``min_edge_length`` about 0), so a test can select the cells
that a pixel grid can resolve, e.g. ``truth.min_edge_length > 4``.

Rasterisation
-------------
Pixel centres sit at integer coordinates ``(y, x)``. Each pixel takes the label of its
nearest seed (:class:`scipy.spatial.cKDTree`, two nearest seeds, in blocks of rows); it is
membrane (label 0) where ``d2 - d1 < membrane_width``, ``d1 <= d2`` being the distances
to the two nearest seeds. For ``membrane_width=1`` this draws lines about one pixel wide,
8-connected, that always separate the 4-connected regions of different cells (the
Tissue Analyzer convention). ``membrane_width=0`` gives cells that touch directly.
Where the pixel grid cannot draw an edge shorter than about 2 px, the pixels that would
make two non-neighbours touch are redrawn (as membrane, or as a cell that neighbours
both), so a label image never shows a contact that the geometry does not have. Wider
membranes (``membrane_width > 1``) are allowed, but :mod:`segtopo.topology` counts
contacts across one membrane pixel only, so use 0 or 1 where neighbour counts matter.

Rendering
---------
:func:`render_membrane` turns labels into a noisy fluorescence image (PSF blur, uneven
illumination, Poisson and read noise). ``noise`` is 1 / SNR of the membrane at full
illumination; the default :data:`DEFAULT_NOISE` = 0.25 (SNR 4) matches the real embryo
epidermis in ``../shared/data`` by the same measure (3x3 ridge maximum over cytoplasm
noise: 6.4 synthetic vs 6.5 real).

Time-lapses
-----------
:func:`proliferating_timelapse` divides cells by a known law
``sigma_n = min(1, A exp(lambda n))``, moves them (relaxation + motility, so T1
transitions happen) and drifts the tissue under the field of view; it returns the label
stack, noisy frames and the tracks / divisions / T1 tables in the Cell Tracking
Challenge convention.
"""

from __future__ import annotations

from segtopo._package import forward_assignments
from segtopo.synthetic import geometry, render, results, timelapse, tissues
from segtopo.synthetic.render import DEFAULT_NOISE, render_membrane
from segtopo.synthetic.results import DIVISION_COLUMNS as DIVISION_COLUMNS
from segtopo.synthetic.results import MIN_EDGE_LENGTH as MIN_EDGE_LENGTH
from segtopo.synthetic.results import SEED_X as SEED_X
from segtopo.synthetic.results import SEED_Y as SEED_Y
from segtopo.synthetic.results import T1_COLUMNS as T1_COLUMNS
from segtopo.synthetic.results import TRACK_COLUMNS as TRACK_COLUMNS
from segtopo.synthetic.results import TRUTH_COLUMNS as TRUTH_COLUMNS
from segtopo.synthetic.results import SyntheticTimelapse, SyntheticTissue
from segtopo.synthetic.timelapse import proliferating_timelapse
from segtopo.synthetic.tissues import hexagonal_tissue, score_polygon_classes, voronoi_tissue

__all__ = [
    "SyntheticTissue",
    "SyntheticTimelapse",
    "hexagonal_tissue",
    "voronoi_tissue",
    "render_membrane",
    "proliferating_timelapse",
    "score_polygon_classes",
    "DEFAULT_NOISE",
]

forward_assignments(__name__, [
    results,
    geometry,
    tissues,
    render,
    timelapse,
])
