"""Track exchange formats of the field: GEFF, TrackMate XML and EpiCure output folders.

* :mod:`segtopo.exchange.geff` writes and reads GEFF (Graph Exchange File Format, a zarr
  group read and written by motile-tracker, ultrack, laptrack, trackastra and TrackMate's
  exporter) through the ``geff`` package;
* :mod:`segtopo.exchange.trackmate` writes TrackMate XML that Fiji's TrackMate opens;
* :mod:`segtopo.exchange.epicure` reads the output folder of EpiCure (napari), never its
  pickle.

All of them start from, or give back, segtopo's ``tracks`` / ``divisions`` tables (the
Cell Tracking Challenge convention: daughters get new track ids whose parent is the
mother). :func:`read_trackdir` reads one stack's output folder of ``segtopo track`` or
``segtopo run``.
"""

from segtopo.exchange._trackdir import TrackDir, read_trackdir

__all__ = ["TrackDir", "read_trackdir"]
