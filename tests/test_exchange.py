"""Exchange formats: GEFF, TrackMate XML, CTC and Tissue Analyzer exports; EpiCure folders.

The fixture is a real ``segtopo track`` run on the shipped sample time-lapse (its true
labels), so every export is checked on the files a user would have.
"""

import pickle
import xml.etree.ElementTree as ET
from pathlib import Path

import geff
import networkx as nx
import numpy as np
import pandas as pd
import pytest
import tifffile
from geff.validate.data import ValidationConfig

from segtopo import io, lineage
from segtopo.cli import main
from segtopo.exchange import epicure, read_trackdir
from segtopo.exchange.geff import read_geff, write_geff

SAMPLE = Path(__file__).resolve().parents[1] / "sample_images" / "timelapse"


@pytest.fixture(scope="module")
def trackdir(tmp_path_factory):
    out = tmp_path_factory.mktemp("track") / "timelapse"
    assert main(["track", str(SAMPLE / "labels.tif"), "-o", str(out), "--no-figures"]) == 0
    return out


@pytest.fixture(scope="module")
def tables(trackdir):
    return pd.read_csv(trackdir / "tracks.csv"), pd.read_csv(trackdir / "divisions.csv")


def _lineages(tracks):
    """Founder of every track, by walking parent links (the test's own oracle)."""
    parent = dict(zip(tracks["track_id"], tracks["parent_track_id"], strict=False))

    def root(t):
        while parent.get(t, 0):
            t = parent[t]
        return t

    return {t: root(t) for t in parent}


@pytest.fixture(scope="module")
def geff_path(trackdir, tmp_path_factory):
    out = tmp_path_factory.mktemp("geff") / "timelapse.geff"
    assert main(["export", str(trackdir), "--format", "geff", "-o", str(out),
                 "--pixel-size", "0.25"]) == 0
    return out


def test_geff_export_passes_validation_with_a_node_per_cell_and_frame(geff_path, tables):
    tracks, divisions = tables
    geff.validate_structure(geff_path)
    graph, meta = geff.read(geff_path, data_validation=ValidationConfig(
        graph=True, tracklet=True, lineage=True))
    assert graph.number_of_nodes() == len(tracks)
    n_tracks = tracks["track_id"].nunique()
    daughters = tracks.drop_duplicates("track_id")["parent_track_id"].gt(0).sum()
    assert graph.number_of_edges() == len(tracks) - n_tracks + daughters
    split = [n for n in graph.nodes if graph.out_degree(n) == 2]
    assert len(split) == len(divisions) > 20
    assert sum(bool(d["division"]) for *_, d in graph.edges(data=True)) == 2 * len(divisions)
    axes = {a.name: a for a in meta.axes}
    assert (axes["t"].type, axes["t"].unit, axes["t"].scale, axes["t"].scaled_unit) == (
        "time", "frame", 300.0, "second")  # the frame interval of labels.tif's metadata
    for name in ("y", "x"):
        assert (axes[name].type, axes[name].unit, axes[name].scale,
                axes[name].scaled_unit) == ("space", "pixel", 0.25, "micrometer")
    assert meta.track_node_props == {"tracklet": "track_id", "lineage": "lineage_id"}
    node = graph.nodes[0]
    for prop in ("t", "y", "x", "area", "label", "track_id", "n_neighbors", "is_border"):
        assert prop in node, prop


def test_geff_read_back_gives_the_same_tracks_and_divisions(geff_path, tables):
    tracks, divisions = tables
    got_tracks, got_div = read_geff(geff_path)
    pd.testing.assert_frame_equal(got_tracks, tracks, check_dtype=False)
    a = got_div.sort_values("parent_track_id").reset_index(drop=True)
    b = divisions.sort_values("parent_track_id").reset_index(drop=True)
    pd.testing.assert_frame_equal(a[list(b.columns)], b, check_dtype=False)


def test_geff_from_another_tool_is_cut_into_tracklets_at_divisions(tmp_path):
    # a tracker's graph without segtopo's properties: one cell dividing at t = 2
    g = nx.DiGraph()
    pos = {0: (0, 10.0, 10.0), 1: (1, 10.5, 10.0), 2: (2, 8.0, 10.0), 3: (2, 13.0, 10.0),
           4: (3, 8.0, 10.5), 5: (0, 40.0, 40.0), 6: (1, 41.0, 40.0)}
    for n, (t, y, x) in pos.items():
        g.add_node(n, t=t, y=y, x=x)
    g.add_edges_from([(0, 1), (1, 2), (1, 3), (2, 4), (5, 6)])
    path = tmp_path / "other.geff"
    geff.write(g, path, axis_names=["t", "y", "x"], axis_types=["time", "space", "space"])
    tracks, divisions = read_geff(path)
    assert len(tracks) == 7
    tid = dict(zip(range(7), tracks["track_id"], strict=True))
    assert tid[0] == tid[1] and tid[2] == tid[4] and tid[5] == tid[6]
    assert len({tid[1], tid[2], tid[3], tid[5]}) == 4
    assert divisions[["parent_track_id", "frame"]].values.tolist() == [[tid[1], 2]]
    assert sorted(divisions[["daughter_a", "daughter_b"]].values[0]) == sorted([tid[2], tid[3]])


def test_geff_export_replaces_an_old_file_whole(tables, tmp_path):
    tracks, divisions = tables
    path = tmp_path / "t.geff"
    write_geff(path, tracks, divisions)
    write_geff(path, tracks.iloc[:0].copy(), divisions.iloc[:0].copy())
    assert len(read_geff(path)[0]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.geff"]


def test_trackmate_xml_has_a_spot_per_cell_and_a_track_per_lineage(trackdir, tables, tmp_path):
    tracks, divisions = tables
    out = tmp_path / "timelapse.xml"
    assert main(["export", str(trackdir), "--format", "trackmate", "-o", str(out),
                 "--pixel-size", "0.25"]) == 0
    root = ET.parse(out).getroot()
    assert root.tag == "TrackMate"
    model = root.find("Model")
    assert (model.get("spatialunits"), model.get("timeunits")) == ("µm", "sec")
    spots = root.findall("./Model/AllSpots/SpotsInFrame/Spot")
    assert len(spots) == len(tracks) == int(root.find("./Model/AllSpots").get("nspots"))
    founders = _lineages(tracks)
    sizes = pd.Series(tracks["track_id"].map(founders)).value_counts()
    xml_tracks = root.findall("./Model/AllTracks/Track")
    assert len(xml_tracks) == int((sizes > 1).sum())  # a lone spot has no edge, no track
    assert len(root.findall("./Model/FilteredTracks/TrackID")) == len(xml_tracks)
    assert sum(int(t.get("NUMBER_SPLITS")) for t in xml_tracks) == len(divisions)
    ids = {s.get("ID") for s in spots}
    edges = root.findall("./Model/AllTracks/Track/Edge")
    assert all(e.get("SPOT_SOURCE_ID") in ids and e.get("SPOT_TARGET_ID") in ids for e in edges)
    frame_of = {s.get("ID"): int(s.get("FRAME")) for s in spots}
    assert all(frame_of[e.get("SPOT_TARGET_ID")] > frame_of[e.get("SPOT_SOURCE_ID")]
               for e in edges)
    first = tracks.iloc[0]
    s0 = next(s for s in spots if s.get("ID") == "0")
    assert float(s0.get("POSITION_X")) == pytest.approx(first["x"] * 0.25)
    assert float(s0.get("POSITION_Y")) == pytest.approx(first["y"] * 0.25)
    assert float(s0.get("AREA")) == pytest.approx(first["area"] * 0.25 ** 2)
    assert int(s0.get("N_NEIGHBORS")) == first["n_neighbors"]
    image = root.find("./Settings/ImageData")
    assert (image.get("width"), image.get("height"), image.get("nframes")) == ("360", "300", "8")
    assert float(image.get("pixelwidth")) == 0.25 and float(image.get("timeinterval")) == 300.0


def test_ctc_export_is_a_valid_lineage_equal_to_the_track_folder(trackdir, tmp_path):
    out = tmp_path / "ctc"
    assert main(["export", str(trackdir), "--format", "ctc", "-o", str(out)]) == 0
    table = lineage.validate_ctc(out)
    assert table.equals(lineage.read_ctc_tracks(trackdir / "res_track.txt"))
    assert len(list(out.glob("mask*.tif"))) == 8


def test_ta_export_writes_one_hand_correction_per_frame(tmp_path):
    out = tmp_path / "ta"
    assert main(["export", str(SAMPLE / "labels.tif"), "--format", "ta", "-o", str(out)]) == 0
    names = io.find_tissue_analyzer(out)
    assert names == [f"labels_{t:03d}" for t in range(8)]
    sk = tifffile.imread(out / names[0] / "handCorrection.tif")
    assert sk.dtype == np.uint8 and set(np.unique(sk).tolist()) <= {0, 255}
    truth = io.read_labels(SAMPLE / "labels.tif")[0]
    back = io.read_tissue_analyzer(out / names[0])
    n_truth, n_back = len(np.unique(truth[truth > 0])), len(np.unique(back[back > 0]))
    assert abs(n_back - n_truth) <= 0.02 * n_truth


def test_export_refuses_bad_sources_with_one_line(tmp_path, capsys, trackdir):
    assert main(["export", str(tmp_path), "--format", "geff", "-o",
                 str(tmp_path / "x.geff")]) == 2
    assert "holds no tracks.csv" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "missing"), "--format", "geff", "-o",
                 str(tmp_path / "x.geff")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    assert main(["export", str(trackdir), "--format", "ta", "-o", str(trackdir.parent)]) == 2
    assert "could be overwritten" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["export", str(trackdir), "--format", "gexf", "-o", str(tmp_path / "x")])
    assert exc.value.code == 2


class _Trap:
    """Unpickling this would write a marker file: the reader must never unpickle."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (Path(self.marker).write_text, ("unpickled",))


@pytest.fixture(scope="module")
def epicure_folder(tmp_path_factory):
    """An EpiCure output folder made from the sample's truth: labels are track ids."""
    lab = io.read_labels(SAMPLE / "labels.tif")
    truth = pd.read_csv(SAMPLE / "tracks.csv")
    movie = np.zeros(lab.shape, np.float32)  # EpiCure saves float32 integer labels
    for t in range(lab.shape[0]):
        g = truth[truth["frame"] == t]
        lut = np.zeros(int(lab[t].max()) + 1, np.int64)
        lut[g["label"].to_numpy()] = g["track_id"].to_numpy()
        movie[t] = lut[lab[t]]
    root = tmp_path_factory.mktemp("epicure")
    out = root / "epics"
    out.mkdir()
    tifffile.imwrite(out / "movie_labels.tif", movie)
    marker = root / "UNPICKLED"
    (out / "movie_epidata.pkl").write_bytes(pickle.dumps(_Trap(marker)))
    g = truth.iloc[:5]
    pd.DataFrame({"label": g["track_id"], "frame": g["frame"], "centroid-0": g["y"],
                  "centroid-1": g["x"], "area": g["area"]}).to_csv(
        out / "movie_features.csv", index=False)
    return root, marker


def test_epicure_folder_gives_the_true_divisions_without_unpickling(epicure_folder):
    root, marker = epicure_folder
    res = epicure.read_epicure(root)
    truth = pd.read_csv(SAMPLE / "divisions.csv")
    assert not marker.exists()
    assert res.divisions_from == "labels"
    assert res.features is not None and list(res.features.columns)[:2] == ["label", "frame"]
    got = {(p, min(a, b), max(a, b)) for p, a, b in
           res.divisions[["parent_track_id", "daughter_a", "daughter_b"]].values.tolist()}
    want = {(p, min(a, b), max(a, b)) for p, a, b in
            truth[["parent_track_id", "daughter_a", "daughter_b"]].values.tolist()}
    assert got == want and len(want) == 31
    true_tracks = pd.read_csv(SAMPLE / "tracks.csv")
    assert len(res.tracks) == len(true_tracks)
    merged = res.tracks.merge(true_tracks, on=["frame", "track_id"], suffixes=("", "_true"))
    assert (merged["parent_track_id"] == merged["parent_track_id_true"]).all()


def test_epicure_divisions_come_from_its_geff_when_there_is_one(epicure_folder, tmp_path):
    root, marker = epicure_folder
    base = epicure.read_epicure(root)
    work = tmp_path / "epics"
    work.mkdir()
    (work / "movie_labels.tif").write_bytes((root / "epics" / "movie_labels.tif").read_bytes())
    # a lineage graph with one division only: the labels' other 30 are not used
    one = base.divisions.iloc[0]
    keep = base.tracks.copy()
    keep["parent_track_id"] = np.where(
        keep["track_id"].isin([one["daughter_a"], one["daughter_b"]]), one["parent_track_id"], 0)
    write_geff(work / "movie.geff", keep)
    res = epicure.read_epicure(work)
    assert res.divisions_from == "geff"
    assert res.divisions[["parent_track_id", "daughter_a", "daughter_b"]].values.tolist() == [
        [one["parent_track_id"], one["daughter_a"], one["daughter_b"]]]


def test_epicure_folder_exports_to_geff_and_ctc(epicure_folder, tmp_path):
    root, _ = epicure_folder
    out = tmp_path / "epi.geff"
    assert main(["export", str(root), "--format", "geff", "-o", str(out)]) == 0
    tracks, divisions = read_geff(out)
    assert len(divisions) == 31
    assert main(["export", str(root), "--format", "ctc", "-o", str(tmp_path / "ctc")]) == 0
    assert len(lineage.validate_ctc(tmp_path / "ctc")) == tracks["track_id"].nunique()


def test_read_trackdir_takes_the_calibration_from_the_tables(trackdir):
    td = read_trackdir(trackdir)
    assert td.frame_interval == pytest.approx(300.0)
    assert td.pixel_size is None  # segtopo track was given no pixel size
    assert td.shape == (300, 360) and td.n_frames == 8


def test_trackmate_spots_carry_the_cells_outlines(trackdir, tables, tmp_path):
    tracks, _ = tables
    out = tmp_path / "roi.xml"
    assert main(["export", str(trackdir), "--format", "trackmate", "-o", str(out)]) == 0
    spots = ET.parse(out).getroot().findall("./Model/AllSpots/SpotsInFrame/Spot")
    with_roi = [s for s in spots if s.get("ROI_N_POINTS")]
    assert len(with_roi) == len(spots)
    ratios = []
    for s in with_roi:
        xy = np.array(s.text.split(), float).reshape(-1, 2)
        assert len(xy) == int(s.get("ROI_N_POINTS")) >= 3
        x, y = xy[:, 0], xy[:, 1]
        polygon = 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))
        if not int(s.get("IS_BORDER")):
            ratios.append(polygon / float(s.get("AREA")))
    # a pixel-edge polygon traced through pixel centres is a little smaller than the cell
    assert 0.85 < np.median(ratios) < 1.05 and len(ratios) > 500
