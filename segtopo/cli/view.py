"""``segtopo view``: open an output folder in napari, with the review-and-correct widget."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

from segtopo._validate import InputError


def register(sub) -> None:
    """Add the ``view`` subcommand."""
    p = sub.add_parser(
        "view",
        help="open an output folder in napari to review and correct it",
        description="Open OUTDIR (a stack's folder of 'segtopo run' / 'segtopo track', or a "
        "whole run) in napari: raw image, labels, polygon classes, divisions and T1 points, "
        "and the segtopo dock widget (segment, paint and apply corrections, suspects). "
        "Needs the napari extra: pip install 'segtopo[napari]'.",
    )
    p.add_argument("outdir", type=Path, metavar="OUTDIR", help="output folder")
    p.set_defaults(func=_view)


def open_viewer(outdir, *, show: bool = True):
    """A napari viewer with ``outdir`` opened and the segtopo dock widget; returns it."""
    import napari

    from segtopo.napari_plugin._widget import ReviewWidget

    viewer = napari.Viewer(title=f"segtopo - {outdir}", show=show)
    viewer.open(str(outdir), plugin="segtopo")
    viewer.window.add_dock_widget(ReviewWidget(viewer), name="segtopo", area="right")
    return viewer


def _view(args) -> int:
    from segtopo.napari_plugin._folder import find_stacks

    find_stacks(args.outdir)  # a bad folder is a one-line error before napari starts
    try:
        ok = importlib.util.find_spec("napari") is not None
    except (ImportError, ValueError):  # a broken or blocked installation
        ok = False
    if not ok:
        raise InputError("napari is not installed; install the viewer with "
                         "pip install 'segtopo[napari]'")
    if (sys.platform.startswith("linux") and not os.environ.get("QT_QPA_PLATFORM")
            and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))):
        raise InputError("no display to open a window on (DISPLAY is not set); run segtopo "
                         "view on a desktop, over ssh -X, or under xvfb-run")
    try:
        import napari
    except ImportError as exc:
        raise InputError(f"napari does not import ({exc}); reinstall the viewer with "
                         "pip install 'segtopo[napari]'") from None

    open_viewer(args.outdir)
    napari.run()
    return 0
