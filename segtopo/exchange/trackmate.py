"""TrackMate XML (Fiji) for segtopo's tracks: every cell a spot, every lineage a track.

Open it in Fiji with Plugins > Tracking > Load a TrackMate file.

Layout (that of the files TrackMate 7 saves, ``fiji.plugin.trackmate.io.TmXmlWriter``):

* ``Model`` with ``spatialunits`` (``µm`` when the pixel size is known, else ``pixel``) and
  ``timeunits`` (``sec`` when the frame interval is known, else ``frame``);
* ``FeatureDeclarations`` of every spot, edge and track feature written;
* ``AllSpots``: one ``SpotsInFrame`` per frame, one ``Spot`` per cell and frame with ``ID``,
  ``name``, ``POSITION_X`` / ``POSITION_Y`` (the centroid's column / row in calibrated
  units; ``POSITION_Z`` = 0), ``POSITION_T``, ``FRAME``, ``AREA``, ``PERIMETER``,
  ``RADIUS`` (of the disc of the cell's area), ``QUALITY`` (1), ``VISIBILITY`` (1) and
  segtopo's ``N_NEIGHBORS``, ``IS_BORDER``, ``LABEL``, ``SEGTOPO_TRACK_ID``, and, when the
  label images are at hand, the cell's outline as the spot's ROI (``ROI_N_POINTS``);
* ``AllTracks``: one ``Track`` per lineage (a founder cell and all its descendants, i.e. a
  connected component of the graph, as TrackMate defines tracks) with its ``Edge``
  elements (``SPOT_SOURCE_ID`` -> ``SPOT_TARGET_ID``; a division is a split: the mother's
  last spot has two edges), and the branching / duration / location track features;
* ``FilteredTracks`` listing every track; ``Settings`` with the ``ImageData`` calibration
  (width, height, frames, pixel size, frame interval) and the manual detector and tracker,
  so TrackMate neither detects nor tracks again.

A lineage of a single spot (a cell seen in one frame only) has no edge and, as in
TrackMate, belongs to no track.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd

from segtopo import _columns as C
from segtopo._atomic import write_bytes
from segtopo.exchange._graph import tracks_to_graph_arrays

__all__ = ["write_trackmate", "trackmate_xml", "cell_outlines"]

TRACKMATE_VERSION = "7.11.1"

_SPOT_FEATURES = (  # feature, name, shortname, dimension, isint
    ("QUALITY", "Quality", "Quality", "QUALITY", False),
    ("POSITION_X", "X", "X", "POSITION", False),
    ("POSITION_Y", "Y", "Y", "POSITION", False),
    ("POSITION_Z", "Z", "Z", "POSITION", False),
    ("POSITION_T", "T", "T", "TIME", False),
    ("FRAME", "Frame", "Frame", "NONE", True),
    ("RADIUS", "Radius", "R", "LENGTH", False),
    ("VISIBILITY", "Visibility", "Visibility", "NONE", True),
    ("AREA", "Area", "Area", "AREA", False),
    ("PERIMETER", "Perimeter", "Perim.", "LENGTH", False),
    ("N_NEIGHBORS", "Number of neighbours", "N neighbours", "NONE", True),
    ("IS_BORDER", "Border cell", "Border", "NONE", True),
    ("LABEL", "Label in the label image", "Label", "NONE", True),
    ("SEGTOPO_TRACK_ID", "segtopo track id", "segtopo track", "NONE", True),
)
_EDGE_FEATURES = (
    ("SPOT_SOURCE_ID", "Source spot ID", "Source ID", "NONE", True),
    ("SPOT_TARGET_ID", "Target spot ID", "Target ID", "NONE", True),
    ("LINK_COST", "Edge cost", "Cost", "COST", False),
    ("EDGE_TIME", "Edge time", "Edge T", "TIME", False),
    ("EDGE_X_LOCATION", "Edge X", "Edge X", "POSITION", False),
    ("EDGE_Y_LOCATION", "Edge Y", "Edge Y", "POSITION", False),
    ("EDGE_Z_LOCATION", "Edge Z", "Edge Z", "POSITION", False),
    ("DIVISION", "Mother-to-daughter link", "Division", "NONE", True),
)
_TRACK_FEATURES = (
    ("TRACK_INDEX", "Track index", "Index", "NONE", True),
    ("TRACK_ID", "Track ID", "ID", "NONE", True),
    ("NUMBER_SPOTS", "Number of spots in track", "N spots", "NONE", True),
    ("NUMBER_GAPS", "Number of gaps", "N gaps", "NONE", True),
    ("NUMBER_SPLITS", "Number of split events", "N splits", "NONE", True),
    ("NUMBER_MERGES", "Number of merge events", "N merges", "NONE", True),
    ("NUMBER_COMPLEX", "Number of complex points", "N complex", "NONE", True),
    ("LONGEST_GAP", "Longest gap", "Lgst gap", "NONE", True),
    ("TRACK_DURATION", "Track duration", "Duration", "TIME", False),
    ("TRACK_START", "Track start", "Track start", "TIME", False),
    ("TRACK_STOP", "Track stop", "Track stop", "TIME", False),
    ("TRACK_X_LOCATION", "Track mean X", "Track X", "POSITION", False),
    ("TRACK_Y_LOCATION", "Track mean Y", "Track Y", "POSITION", False),
    ("TRACK_Z_LOCATION", "Track mean Z", "Track Z", "POSITION", False),
    ("SEGTOPO_FOUNDER_TRACK_ID", "segtopo track id of the founder", "Founder", "NONE", True),
)


def cell_outlines(label_frames, tracks: pd.DataFrame, *, column: str = "ctc_label",
                  tolerance: float = 0.75) -> list:
    """The outline of every row of ``tracks``, for TrackMate's spot ROIs.

    Parameters
    ----------
    label_frames : iterable of (M, N) ndarray of int
        The label images in frame order (streamed), e.g. a track folder's CTC masks.
    tracks : DataFrame
        ``frame``, ``y``, ``x`` and ``column`` (the value of each cell in its frame).
    column : str
        Column holding the label values of ``label_frames`` (``ctc_label`` for the CTC
        masks of ``segtopo track``, ``label`` for per-frame label images).
    tolerance : float
        Douglas-Peucker tolerance (pixels) of the polygon simplification.

    Returns
    -------
    list of (K, 2) ndarray or None
        Per row: polygon vertices (x, y) in pixels relative to the row's centroid, or None
        when the cell is not found in its frame.
    """
    from skimage.measure import approximate_polygon, find_contours, regionprops

    out = [None] * len(tracks)
    rows = {int(f): g for f, g in tracks.groupby(C.FRAME)}
    for t, labels in enumerate(label_frames):
        g = rows.get(t)
        if g is None:
            continue
        where = dict(zip(g[column].astype(np.int64).tolist(), range(len(g)), strict=True))
        pos = g.index.to_numpy()
        for region in regionprops(np.asarray(labels)):
            k = where.get(int(region.label))
            if k is None:
                continue
            r0, c0 = region.bbox[:2]
            contours = find_contours(np.pad(region.image, 1).astype(np.uint8), 0.5)
            if not contours:
                continue
            contour = max(contours, key=len)
            ring = approximate_polygon(contour, tolerance=tolerance)[:-1]
            if len(ring) < 3:  # a cell of a few pixels: keep every contour point
                ring = contour[:-1]
            if len(ring) < 3:
                continue
            row = tracks.loc[pos[k]]
            out[tracks.index.get_loc(pos[k])] = np.column_stack(
                [ring[:, 1] + c0 - 1 - row[C.X], ring[:, 0] + r0 - 1 - row[C.Y]])
    return out


def _num(v) -> str:
    """A number as TrackMate writes it (repr-exact floats, plain integers)."""
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    return repr(v) if np.isfinite(v) else "NaN"


def _declarations(parent, tag: str, features) -> None:
    el = ET.SubElement(parent, tag)
    for feat, name, short, dim, isint in features:
        ET.SubElement(el, "Feature", feature=feat, name=name, shortname=short, dimension=dim,
                      isint="true" if isint else "false")


def trackmate_xml(tracks: pd.DataFrame, *, pixel_size: float | None = None,
                  frame_interval: float | None = None, shape: tuple[int, int] | None = None,
                  n_frames: int | None = None, image_name: str = "",
                  outlines: list | None = None) -> ET.ElementTree:
    """Build the TrackMate XML document of a ``tracks`` table.

    Parameters
    ----------
    tracks : DataFrame
        segtopo's ``tracks`` table (``frame``, ``label``, ``track_id``, ``parent_track_id``,
        ``y``, ``x``, ``area``, ...). Spot ``ID`` i is row i.
    pixel_size : float, optional
        Microns per pixel (positions, radii and areas are written in microns).
    frame_interval : float, optional
        Seconds per frame (``POSITION_T`` in seconds).
    shape : (int, int), optional
        (Y, X) of the frames, for ``ImageData`` (default: the extent of the centroids).
    n_frames : int, optional
        Number of frames (default: one more than the last frame of ``tracks``).
    image_name : str
        ``ImageData filename``; TrackMate opens a blank image of that size when the file is
        not beside the XML.
    outlines : list of (K, 2) ndarray or None, optional
        Per row, the cell's polygon (x, y) in pixels relative to its centroid
        (:func:`cell_outlines`): written as the spot's ROI (``ROI_N_POINTS`` and the
        calibrated coordinates as text), so TrackMate draws the cells' shapes.

    Returns
    -------
    xml.etree.ElementTree.ElementTree

    Examples
    --------
    >>> import pandas as pd
    >>> t = pd.DataFrame({"frame": [0, 1, 1], "label": [4, 2, 3], "track_id": [1, 2, 3],
    ...                   "parent_track_id": [0, 1, 1], "y": [5., 3., 7.], "x": [5., 5., 5.],
    ...                   "area": [40, 20, 20]})
    >>> root = trackmate_xml(t).getroot()
    >>> len(root.findall(".//Spot")), len(root.findall(".//Track")), len(root.findall(".//Edge"))
    (3, 1, 2)
    """
    node_ids, edges, division, _, lineage = tracks_to_graph_arrays(tracks)
    dx = float(pixel_size) if pixel_size else 1.0
    dt = float(frame_interval) if frame_interval else 1.0
    frame = tracks[C.FRAME].to_numpy(np.int64)
    px = tracks[C.X].to_numpy(float) * dx
    py = tracks[C.Y].to_numpy(float) * dx
    area_px = (tracks[C.AREA].to_numpy(float) if C.AREA in tracks.columns
               else np.full(len(tracks), np.pi))
    area = area_px * dx * dx
    radius = np.sqrt(area_px / np.pi) * dx
    n_frames = int(n_frames if n_frames is not None else (frame.max() + 1 if len(frame) else 0))
    if shape is None:
        shape = (int(np.ceil(tracks[C.Y].max() + 1)) if len(tracks) else 1,
                 int(np.ceil(tracks[C.X].max() + 1)) if len(tracks) else 1)

    root = ET.Element("TrackMate", version=TRACKMATE_VERSION)
    ET.SubElement(root, "Log").text = (
        "Written by segtopo: one spot per segmented cell and frame, one track per lineage "
        "(divisions are splits). Detector and tracker are manual: nothing is re-detected.")
    model = ET.SubElement(root, "Model", spatialunits="µm" if pixel_size else "pixel",
                          timeunits="sec" if frame_interval else "frame")
    decl = ET.SubElement(model, "FeatureDeclarations")
    _declarations(decl, "SpotFeatures", _SPOT_FEATURES)
    _declarations(decl, "EdgeFeatures", _EDGE_FEATURES)
    _declarations(decl, "TrackFeatures", _TRACK_FEATURES)

    cols = {
        "QUALITY": np.ones(len(tracks)), "POSITION_X": px, "POSITION_Y": py,
        "POSITION_Z": np.zeros(len(tracks)), "POSITION_T": frame * dt, "FRAME": frame,
        "RADIUS": radius, "VISIBILITY": np.ones(len(tracks), np.int64), "AREA": area,
    }
    if C.PERIMETER in tracks.columns:
        cols["PERIMETER"] = tracks[C.PERIMETER].to_numpy(float) * dx
    for feat, col in (("N_NEIGHBORS", C.N_NEIGHBORS), ("IS_BORDER", C.IS_BORDER),
                      ("LABEL", C.LABEL), ("SEGTOPO_TRACK_ID", C.TRACK_ID)):
        if col in tracks.columns:
            cols[feat] = tracks[col].to_numpy()
    text = {k: [_num(v) for v in vals.tolist()] for k, vals in cols.items()}
    all_spots = ET.SubElement(model, "AllSpots", nspots=str(len(tracks)))
    order = np.argsort(frame, kind="stable")
    for f in range(n_frames):
        in_frame = ET.SubElement(all_spots, "SpotsInFrame", frame=str(f))
        lo, hi = np.searchsorted(frame[order], [f, f + 1])
        for i in order[lo:hi].tolist():
            attrs = {"ID": str(i), "name": f"ID{i}"}
            attrs.update({k: v[i] for k, v in text.items()})
            spot = ET.SubElement(in_frame, "Spot", attrs)
            ring = None if outlines is None else outlines[i]
            if ring is not None and len(ring) >= 3:
                spot.set("ROI_N_POINTS", str(len(ring)))
                spot.text = " ".join(_num(v) for v in (np.asarray(ring, float) * dx).ravel())

    all_tracks = ET.SubElement(model, "AllTracks")
    filtered = []
    src, dst = edges[:, 0], edges[:, 1]
    founders = np.unique(lineage[src]) if len(edges) else np.array([], np.int64)
    edge_order = np.argsort(lineage[src], kind="stable")
    edge_lineage = lineage[src][edge_order]
    out_deg = np.bincount(src, minlength=len(tracks))
    for index, founder in enumerate(founders.tolist()):
        lo, hi = np.searchsorted(edge_lineage, [founder, founder + 1])
        es = edge_order[lo:hi]
        spots = np.flatnonzero(lineage == founder)
        fr = frame[spots]
        gaps = frame[dst[es]] - frame[src[es]]
        attrs = {
            "name": f"Track_{index}", "TRACK_ID": str(index), "TRACK_INDEX": str(index),
            "NUMBER_SPOTS": str(len(spots)), "NUMBER_GAPS": str(int((gaps > 1).sum())),
            "NUMBER_SPLITS": str(int((out_deg[spots] > 1).sum())), "NUMBER_MERGES": "0",
            "NUMBER_COMPLEX": "0", "LONGEST_GAP": str(int(max(gaps.max() - 1, 0))),
            "TRACK_DURATION": _num((fr.max() - fr.min()) * dt),
            "TRACK_START": _num(fr.min() * dt), "TRACK_STOP": _num(fr.max() * dt),
            "TRACK_X_LOCATION": _num(px[spots].mean()), "TRACK_Y_LOCATION": _num(py[spots].mean()),
            "TRACK_Z_LOCATION": "0.0", "SEGTOPO_FOUNDER_TRACK_ID": str(founder),
        }
        track = ET.SubElement(all_tracks, "Track", attrs)
        for e in es.tolist():
            a, b = int(src[e]), int(dst[e])
            ET.SubElement(track, "Edge", {
                "SPOT_SOURCE_ID": str(a), "SPOT_TARGET_ID": str(b), "LINK_COST": "0.0",
                "EDGE_TIME": _num(0.5 * (frame[a] + frame[b]) * dt),
                "EDGE_X_LOCATION": _num(0.5 * (px[a] + px[b])),
                "EDGE_Y_LOCATION": _num(0.5 * (py[a] + py[b])), "EDGE_Z_LOCATION": "0.0",
                "DIVISION": "1" if division[e] else "0"})
        filtered.append(index)
    ft = ET.SubElement(model, "FilteredTracks")
    for index in filtered:
        ET.SubElement(ft, "TrackID", TRACK_ID=str(index))

    settings = ET.SubElement(root, "Settings")
    h, w = int(shape[0]), int(shape[1])
    ET.SubElement(settings, "ImageData", filename=image_name, folder="", width=str(w),
                  height=str(h), nslices="1", nframes=str(n_frames), pixelwidth=_num(dx),
                  pixelheight=_num(dx), voxeldepth="1.0", timeinterval=_num(dt))
    ET.SubElement(settings, "BasicSettings", xstart="0", xend=str(w - 1), ystart="0",
                  yend=str(h - 1), zstart="0", zend="0", tstart="0",
                  tend=str(max(n_frames - 1, 0)))
    mean_radius = float(np.nanmean(radius)) if len(radius) else 1.0
    ET.SubElement(settings, "DetectorSettings", DETECTOR_NAME="MANUAL_DETECTOR",
                  RADIUS=_num(mean_radius))
    ET.SubElement(settings, "InitialSpotFilter", feature="QUALITY", value="0.0", isabove="true")
    ET.SubElement(settings, "SpotFilterCollection")
    ET.SubElement(settings, "TrackerSettings", TRACKER_NAME="MANUAL_TRACKER")
    ET.SubElement(settings, "TrackFilterCollection")
    analyzers = ET.SubElement(settings, "AnalyzerCollection")
    ET.SubElement(analyzers, "SpotAnalyzers")
    edge_an = ET.SubElement(analyzers, "EdgeAnalyzers")
    for key in ("Edge target", "Edge location"):
        ET.SubElement(edge_an, "Analyzer", key=key)
    track_an = ET.SubElement(analyzers, "TrackAnalyzers")
    for key in ("Branching analyzer", "Track duration", "Track index", "Track location"):
        ET.SubElement(track_an, "Analyzer", key=key)
    ET.SubElement(root, "GUIState", state="ConfigureViews")
    ET.indent(root, space="  ")
    return ET.ElementTree(root)


def write_trackmate(path, tracks: pd.DataFrame, **kwargs) -> Path:
    """Write a ``tracks`` table as a TrackMate XML file (atomically).

    Parameters
    ----------
    path : str or Path
        The ``.xml`` file to write.
    tracks : DataFrame
        segtopo's ``tracks`` table.
    **kwargs
        ``pixel_size``, ``frame_interval``, ``shape``, ``n_frames``, ``image_name``,
        ``outlines`` of :func:`trackmate_xml`.

    Returns
    -------
    Path
    """
    tree = trackmate_xml(tracks, **kwargs)
    data = ET.tostring(tree.getroot(), encoding="UTF-8", xml_declaration=True)
    return write_bytes(path, data + b"\n")
