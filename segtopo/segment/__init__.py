"""Seeded watershed segmentation of membrane images, with manual corrections.

The convention is a bright membrane (junction) marker on darker cells; pass
``invert=True`` for dark membranes on bright cells. :func:`segment` returns an
``int32`` label image: 0 is membrane / background, every cell is one positive
integer. By default cells touch each other directly (as in hand-made label
images such as the embryo ground truth); ``watershed_line=True`` separates them
by 1-pixel membrane lines of label 0 instead. ``segtopo.topology`` counts
neighbours in both layouts; measured on the embryo ground truth, direct contact
reproduces the manual neighbour counts better (watershed lines break some
contacts at four-cell vertices).

The algorithm; every scale derives from the expected cell diameter ``D``
(estimated from the image when not given, :func:`estimate_cell_diameter`):

1. *Background and contrast flattening*: subtract a Gaussian background of
   scale ``D`` and divide by the local root-mean-square contrast at the same
   scale, so dim and bright parts of the tissue carry the same membrane
   contrast; ``h`` and ``merge_threshold`` are in these units.
2. *Coarse pass* on a grid where cells are 10-20 pixels across (blocks of
   ``k = D // 10`` pixels, 1 <= k <= 4): Gaussian smoothing of
   ``sigma = D / 12`` on clean images and ``D / 10`` on noisy ones (linear in
   the measured contrast-to-noise ratio between 6 and 10; the embryo frames read
   14, synthetic images of SNR 2-4 read 5-6); bright puncta are then cut down to
   their surroundings (``puncta``, on in :func:`segment`, off in
   :func:`segment_stack`: the maximum over 8 directions of grey openings by a line of
   ``0.3 D``, which keeps membranes, lines longer than that; family ``puncta`` F1
   0.806 -> 0.837); seeds = the h-minima (one per
   connected blob) or the user's seed image; watershed
   (``skimage.segmentation.watershed``). Measured on the imaging-condition
   family (``benchmarks/bench_segment_family.py``): SNR 2 F1 0.943 -> 0.982,
   10-px cells 0.942 -> 0.967, with the embryo frames unchanged. A wide membrane
   caps the smoothing (``sigma**2 + width**2 <= (D / 6.44)**2``: the two add up, and
   would fill small cells); on noisy images (contrast-to-noise ratio 6 and below, linear
   up to 10) only the width beyond the 1.6 px a sharp membrane reads counts, against
   ``(D / 7.75)**2``: noise needs the smoothing more than a blur does (noisy 14-px cells
   with membranes varying along their length, family ``notum_real_like`` /
   ``notum_real_snr_4``: the cap left 0.5-0.8 px and noise split cells, F1 0.614 / 0.594
   -> 0.927 / 0.950; the embryo frames and the wing discs are clean, as before).
3. *Clean-up*: neighbouring regions whose shared boundary is brighter than
   the mean of their two interior levels (each the mean of its darker half) by
   less than ``merge_threshold`` x
   the image's median boundary contrast are merged (a cell split by noise)
   when the two regions make a convex union (``merge_shape``, on in
   :func:`segment`, off in :func:`segment_stack`): two halves of one cell do,
   two cells meeting at three-fold vertices make a union pinched where their
   membrane ends, so a dim stretch of membrane keeps its cells (foreign-like
   F1 0.891 -> 0.958). Each region merges with one partner per round, up to
   3 rounds; then regions smaller than ``min_area`` join the neighbour across
   their weakest boundary.
   *Dim membranes*: when the dimmest tenth of these boundaries reads under 0.58 x
   their median contrast (membranes falling to a fraction of their brightness along
   stretches; 0.59-0.74 on every other family condition, the 21 embryo frames and the
   wing-disc movies), steps 2-3 run again with less smoothing (down to 0.7 coarse px at
   0.52 and below) and a merge threshold down to 2/3 of ``merge_threshold``: the
   smoothing that suits the typical membrane erases the dim ones, and the merge joins
   their cells (family ``foreign_like`` F1 0.977 -> 0.992; only with the default
   ``smoothing``). The rule scales with the same cleanness (off at a contrast-to-noise
   ratio of 6 and below): in noise the dimmest boundaries read dim whatever the
   membranes, and less smoothing and merging split cells (``uneven_snr_3``, 20-px cells
   at SNR 3 with uneven membranes: F1 0.412 -> 0.951).
4. *Manual corrections* (optional), applied to the coarse cells.
5. *Fine pass* at full resolution: every cell is eroded to a core
   (``D / 24`` px, plus ``k // 2``) and only the band between cores is flooded
   again on a ridge map, which puts the boundaries, and so the four-cell
   vertices, on the membrane centrelines. The ridge map is a scale-matched
   difference of Gaussians: the flattened image smoothed at ``D / 18`` minus its
   surround at ``D / 7``. The surround removes the different cytoplasm levels of
   neighbouring cells and the halo of bright vertices, which otherwise push a
   boundary off the centreline towards the darker cell (measured on synthetic
   tissues at ``D = 20``, edge fragments kept: qualifying interior cells with a
   wrong class drop from 6.8 % to 5.7 %; on the embryo frames the CEDH L1
   drops from 0.057 / 0.041 to 0.041 / 0.034). A membrane whose measured width
   (Gaussian sigma of its profile) exceeds 1.6 px widens the centre to
   ``sqrt(width**2 - 1.6**2)`` and the surround in proportion (PSF sigma 3 px on 20-px
   cells: F1 0.984 -> 0.991; the embryo's 1.85 px leaves its map as it was).
   Then a boundary with no membrane under it (its mean on the ridge map, about 0 off
   membranes, below 0.15 x the median boundary's) merges its two cells when their union
   is as convex as a cell (solidity >= 0.92; with ``merge_shape``, so not in
   :func:`segment_stack`): a noise split the coarse merge kept (embryo frame 1 F1
   0.949 -> 0.951, ``blur_3.0`` 0.991 -> 0.993).
6. *Edge slivers*: a cell whose centre lies outside the field of view shows as a strip
   2 px to ``D / 4`` deep between a membrane and the image edge, too thin for a seed, so
   step 2 gives it to the cell across the membrane. Where the ridge map has a ridge in
   front of an edge pixel, that pixel seeds a sliver; the border cells are flooded again
   near the edge from their cores and these seeds, and a piece becomes a cell of its own
   when the boundary found is a membrane (mean ridge >= 0.5 x the median membrane ridge
   near that edge), it is 2 px to ``D / 4`` deep and at most half of what is left of its
   cell. Measured on synthetic tissues (``D = 20``, default noise): 17 of 20 true slivers
   2-4 px deep get their own cell (5 of 20 without this step), 20 of 21 slivers made are
   true cells; qualifying interior cells with their exact class 94.0 % -> 94.3 %; division
   F1 of tracking from noisy synthetic movies 0.833 -> 0.884, because a cell no longer
   covers a true sliver too (the CTC measures then map it to two true cells). On the
   embryo frames, where the annotator drew those slivers as outside, F1 0.947 / 0.945 ->
   0.939 / 0.940 and CEDH L1 0.047 / 0.044 -> 0.054 / 0.037. Off with
   ``edge_slivers=False``, and never with user seeds or in cells a correction touches.
7. *Edge fragments*: cells cut by the image edge, smaller than
   ``edge_fragments`` x the median cell area and at least 5 px thick, become
   background 0 (pieces of cells mostly outside the field of view; a 0-region
   that thick reads as outside in ``segtopo.topology``, so their neighbours
   become border cells, as in manual annotations; thinner slivers stay cells so
   that no interior cell loses a side). Each dropped fragment takes one side
   from an interior neighbour (which becomes a border cell): on synthetic
   tissues at ``D = 20`` 0.5 costs 4.5 % of the qualifying interior
   cells their class, the default 0.2 only 0.4 %. 0.2 also follows the embryo annotation
   more closely (14 of our 17 edge cells below 0.2 x the median area lie mostly
   in the annotator's outside region, most between 0.2 and 0.5 are cells there;
   F1 0.947 / 0.945 instead of 0.941 / 0.938, CEDH L1 0.047 / 0.044) and raises
   the division F1 of tracking from noisy synthetic movies from 0.837 to 0.859
   (TRA 0.890 -> 0.951; these figures were measured before step 6 existed). Its
   cost: more edge cells flicker in time-lapses, so
   ``segtopo.track`` reports more divisions of border mothers (which sigma_n
   leaves out). The tissue mask
   (optional) sets its outside to 0.
8. *Four-cell vertices* (optional, ``resolve_vertices=True``; applied before step 7).
   Where four cells meet within a pixel or two, the pixel grid decides almost by
   chance which opposite pair (A-B or C-D) touches, and a 1-pixel contact gives two
   cells a side each. For every pair touching by 1-2 pixel contacts next to two cells
   that touch both, the four edges around the vertex are fitted as sub-pixel ridge
   lines of the fine-pass ridge map (up to ``0.6 D`` from the vertex); their offsets
   give the signed length of the short edge. If the image shows no A-B edge, A and B
   stop touching: C and D are made to touch when their edge is resolved (offset >
   0.5 px), otherwise the vertex is left four-fold, as annotators draw unresolved
   vertices. Only the 1-4 contact pixels change. Measured on synthetic Voronoi
   tissues (``D = 20``, 400 x 480 px, default noise, 6 seeds): qualifying interior
   cells with their exact class 94.3 % -> 95.9 %; on the embryo frames F1 is
   unchanged (0.939 / 0.940) and the CEDH L1 moves from 0.054 / 0.037 to 0.063 /
   0.050 (before step 6 existed: 0.047 / 0.044 to 0.054 / 0.057, per-cell agreement
   of interior classes with the manual labels 0.831 -> 0.828). At the default SNR of
   4 the sub-pixel evidence is weak (edges
   shorter than about 0.3 px are not resolved), so this is off by default.
   Without changing the labels, ``return_vertices=True`` fits the same four edges on the
   lightly smoothed raw image for every candidate vertex and says which ones the image
   resolves as drawn (the A-B edge at least 3 standard errors long); ``topology.cell_table``
   then flags only the others (``segtopo segment`` stores this in the label TIFF).

Manual-correction masks
-----------------------
An integer image of the same shape as the raw image (any integer dtype, e.g. an
8-bit TIFF or PNG painted in any editor or in napari as a labels layer):

====== ===============================================================
value  meaning
====== ===============================================================
0      no change
1      paint membrane: forces a boundary. A stroke drawn across a cell
       from membrane to membrane splits it into the pieces the stroke
       cuts it into; the stroke pixels become membrane (label 0).
2      erase membrane: every connected stroke merges all the cells it
       touches into one cell.
3      seed: every connected blob becomes exactly one cell. A blob
       replaces the cells it touches (so a blob over two cells merges
       them); paint one blob per wanted cell to add or re-draw cells.
====== ===============================================================

Marks are applied in the order seed, erase, paint. A hand-corrected skeleton
(Tissue Analyzer ``handCorrection.tif``: 8-bit, membrane = 255, cells =
4-connected regions of 0) is authoritative: :func:`segtopo.io.labels_from_skeleton`
turns it into labels without any recomputation (``segtopo.io.read_tissue_analyzer``
reads the folder).
"""

from __future__ import annotations

from segtopo._package import forward_assignments
from segtopo.segment import (
    _shared,
    corrections,
    diameter,
    frame,
    mitosis,
    slivers,
    stack,
    vertices,
    watershed,
)
from segtopo.segment._shared import _blur as _blur
from segtopo.segment.corrections import CORRECTION_VALUES
from segtopo.segment.corrections import ERASE_MEMBRANE as ERASE_MEMBRANE
from segtopo.segment.corrections import PAINT_MEMBRANE as PAINT_MEMBRANE
from segtopo.segment.corrections import SEED as SEED
from segtopo.segment.diameter import estimate_cell_diameter
from segtopo.segment.frame import _segment_defaults as _segment_defaults
from segtopo.segment.frame import _segment_image as _segment_image
from segtopo.segment.frame import segment
from segtopo.segment.stack import segment_frames, segment_stack, temporal_pass
from segtopo.segment.vertices import _VERTEX_JOIN as _VERTEX_JOIN
from segtopo.segment.vertices import _redraw_vertex as _redraw_vertex
from segtopo.segment.vertices import _resolve_vertices as _resolve_vertices
from segtopo.segment.vertices import _short_contacts as _short_contacts
from segtopo.segment.vertices import _vertex_shift as _vertex_shift
from segtopo.segment.watershed import _auto_seeds as _auto_seeds
from segtopo.segment.watershed import _flatten as _flatten
from segtopo.segment.watershed import _ridge_map as _ridge_map

__all__ = [
    "segment",
    "segment_stack",
    "segment_frames",
    "temporal_pass",
    "estimate_cell_diameter",
    "CORRECTION_VALUES",
]

# tests and benchmarks replace private helpers (``_segment_image``) on the package
forward_assignments(__name__, [
    _shared,
    diameter,
    watershed,
    slivers,
    vertices,
    corrections,
    frame,
    mitosis,
    stack,
])
