"""napari plugin of segtopo: open output folders, review suspects, paint and apply corrections.

Installed with the ``napari`` extra (``pip install "segtopo[napari]"``) and registered
through the ``napari.manifest`` entry point (``napari.yaml`` here). The core package never
imports this subpackage; the modules that touch napari or Qt are :mod:`._reader` (layer
tuples only) and :mod:`._widget`. The logic lives in plain numpy / pandas modules:
:mod:`._folder` (an output folder as layer data), :mod:`._suspects` (what to check) and
:mod:`._correct` (local application of a correction mask).
"""

from segtopo.napari_plugin._correct import apply_correction, carry_marks
from segtopo.napari_plugin._folder import find_stacks, layer_data, read_output
from segtopo.napari_plugin._suspects import find_suspects

__all__ = ["find_stacks", "layer_data", "read_output", "find_suspects", "apply_correction",
           "carry_marks"]
