"""The column vocabulary of every segtopo table, defined once.

Coordinates are in array order (t, z, y, x). Ids live in columns, never only
in a DataFrame index. Modules import the names from here rather than typing
string literals, so a renamed column is renamed everywhere.
"""

FRAME = "frame"
LABEL = "label"
Y = "y"
X = "x"
AREA = "area"
PERIMETER = "perimeter"
N_NEIGHBORS = "n_neighbors"
IS_BORDER = "is_border"
AMBIGUOUS_VERTEX = "ambiguous_vertex"
N_NEIGHBORS_ALT = "n_neighbors_alt"
TRACK_ID = "track_id"
PARENT_TRACK_ID = "parent_track_id"

# physical-unit companions (present when the pixel size is known)
Y_UM = "y_um"
X_UM = "x_um"
AREA_UM2 = "area_um2"
PERIMETER_UM = "perimeter_um"

# neighbour pairs
LABEL_A = "label_a"
LABEL_B = "label_b"
CONTACT = "contact"

# per-class statistics
CELLS = "cells"
COUNT = "count"
FRACTION = "fraction"
CI_LOW = "ci_low"
CI_HIGH = "ci_high"
AMB_LOW = "amb_low"
AMB_HIGH = "amb_high"
DIVISIONS = "divisions"
GAINS = "gains"
LOSSES = "losses"
A_PLUS = "a_plus"
A_MINUS = "a_minus"

CELL_COLUMNS = (FRAME, LABEL, Y, X, AREA, PERIMETER, N_NEIGHBORS, IS_BORDER)
"""Columns every cell table has, in this order (physical-unit columns follow)."""

AMBIGUITY_COLUMNS = (AMBIGUOUS_VERTEX, N_NEIGHBORS_ALT)
"""Columns a cell table measured from a label image adds after :data:`CELL_COLUMNS`: the
cell is at a four-cell vertex the pixels do not resolve, and its count the other way."""

# four-cell vertex decisions (segment(..., return_vertices=True))
LABEL_C = "label_c"
LABEL_D = "label_d"
SHORT_EDGE = "short_edge"
SHORT_EDGE_SE = "short_edge_se"
AMBIGUOUS = "ambiguous"

VERTEX_COLUMNS = (LABEL_A, LABEL_B, LABEL_C, LABEL_D, CONTACT, SHORT_EDGE, SHORT_EDGE_SE,
                  AMBIGUOUS)
"""Columns of a vertex-decision table: A, B (``label_a < label_b``) touch by ``contact``
pixel contacts where C, D (``label_c < label_d``) touch both; ``short_edge`` (px, > 0: the
image puts the short edge between C and D) with its standard error; ``ambiguous``."""

PAIR_COLUMNS = (LABEL_A, LABEL_B, CONTACT)
"""Columns of a neighbour-pair table (``label_a < label_b``)."""

CEDH_COLUMNS = (FRAME, N_NEIGHBORS, COUNT, FRACTION, CI_LOW, CI_HIGH, AMB_LOW, AMB_HIGH)
"""Columns of a CEDH table; ``frame`` is -1 for the pooled rows."""
