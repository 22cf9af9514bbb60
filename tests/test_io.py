import numpy as np
import pytest
import tifffile

from segtopo import io
from segtopo._validate import InputError


def test_imagej_hyperstack_axes_pixel_size_and_interval(tmp_path):
    data = np.arange(3 * 2 * 20 * 30, dtype=np.uint16).reshape(3, 2, 20, 30)
    f = tmp_path / "stack.tif"
    tifffile.imwrite(f, data, imagej=True, resolution=(1 / 0.25, 1 / 0.25),
                     metadata={"axes": "TZYX", "unit": "um", "finterval": 300.0})
    info = io.image_info(f)
    assert info.axes == "TZYX" and info.n_frames == 3
    assert info.pixel_size == pytest.approx(0.25)
    assert info.frame_interval == pytest.approx(300.0)
    frames = list(io.iter_frames(f))
    assert len(frames) == 3
    np.testing.assert_array_equal(frames[1], data[1].max(axis=0))
    assert frames[1].dtype == np.uint16  # never rescaled
    mean = list(io.iter_frames(f, projection="mean"))
    np.testing.assert_allclose(mean[2], data[2].mean(axis=0))


def test_axes_override_and_bad_axes(tmp_path):
    data = np.zeros((4, 10, 12), np.uint8)
    f = tmp_path / "s.tif"
    tifffile.imwrite(f, data, photometric="minisblack")
    assert len(list(io.iter_frames(f, axes="TYX"))) == 4
    assert io.read_image(f, axes="ZYX").shape == (10, 12)
    with pytest.raises(InputError, match="do not fit the data"):
        io.image_info(f, axes="YX")


def test_channels_are_selected(tmp_path):
    data = np.stack([np.full((8, 9), 1, np.uint8), np.full((8, 9), 7, np.uint8)])
    f = tmp_path / "c.tif"
    tifffile.imwrite(f, data[None], imagej=True, metadata={"axes": "TCYX"})
    assert io.read_image(f, channel=1).max() == 7
    with pytest.raises(InputError, match="channel 5 does not exist"):
        io.read_image(f, channel=5)


def test_ome_tiff_pixel_size(tmp_path):
    f = tmp_path / "x.ome.tif"
    tifffile.imwrite(f, np.zeros((2, 16, 16), np.uint16), ome=True,
                     metadata={"axes": "TYX", "PhysicalSizeX": 0.5, "PhysicalSizeXUnit": "µm"})
    assert io.image_info(f).pixel_size == pytest.approx(0.5)
    assert io.image_info(f).n_frames == 2


def test_png_rgb_is_read_from_a_channel(tmp_path):
    import cv2

    img = np.zeros((10, 12, 3), np.uint8)
    img[..., 2] = 200  # red in BGR order
    f = tmp_path / "a.png"
    cv2.imwrite(str(f), img)
    assert io.read_image(f).max() == 200  # channel 0 = red


def test_labels_roundtrip_and_stack(tmp_path):
    lab = np.arange(20 * 30, dtype=np.int32).reshape(20, 30) % 7
    stack = np.stack([lab, lab[::-1]])
    io.write_labels(tmp_path / "l.tif", stack)
    back = io.read_labels(tmp_path / "l.tif")
    np.testing.assert_array_equal(back, stack)


def test_tissue_analyzer_roundtrip(tmp_path):
    lab = np.zeros((40, 50), np.int32)
    lab[:, :25] = 1
    lab[:, 25:] = 2
    lab[30:, :] = 3
    io.write_tissue_analyzer(tmp_path, "img1", lab)
    f = tmp_path / "img1" / "handCorrection.tif"
    sk = tifffile.imread(f)
    assert sk.dtype == np.uint8 and set(np.unique(sk)) == {0, 255}
    assert io.find_tissue_analyzer(tmp_path) == ["img1"]
    back = io.read_tissue_analyzer(tmp_path / "img1")
    assert back.max() == 3
    frames = list(io.iter_label_frames(tmp_path))
    assert len(frames) == 1 and frames[0].max() == 3


def test_tissue_analyzer_rgb_skeleton_uses_channel_0(tmp_path):
    sk = np.zeros((20, 20, 3), np.uint8)
    sk[10, :, 0] = 255
    sk[:, :, 1] = 255  # noise in another channel must be ignored
    (tmp_path / "a").mkdir()
    tifffile.imwrite(tmp_path / "a" / "handCorrection.tif", sk, photometric="rgb")
    assert io.read_tissue_analyzer(tmp_path / "a").max() == 2


def test_cellpose_masks_are_label_images(tmp_path):
    lab = np.zeros((30, 30), np.uint16)
    lab[2:10, 2:10] = 1
    lab[12:20, 12:20] = 2
    tifffile.imwrite(tmp_path / "img_masks.tif", lab)
    np.testing.assert_array_equal(io.read_labels(tmp_path / "img_masks.tif"), lab)


def test_cellpose_seg_npy_and_plain_npy_are_label_images(tmp_path):
    lab = np.zeros((30, 30), np.uint16)
    lab[2:10, 2:10] = 1
    lab[12:20, 12:20] = 2
    # what the Cellpose GUI saves: a pickled dict with masks, outlines, flows, diameter
    np.save(tmp_path / "img_seg.npy", {"masks": lab, "outlines": lab * 0,
                                       "flows": [np.zeros((2, 30, 30), np.float32)],
                                       "diameter": np.float64(30.0), "filename": "img.tif"})
    np.testing.assert_array_equal(io.read_labels(tmp_path / "img_seg.npy"), lab)
    stack = np.stack([lab, lab[::-1], lab[:, ::-1]])
    np.save(tmp_path / "stack.npy", stack)
    info = io.image_info(tmp_path / "stack.npy")
    assert info.axes == "TYX" and info.n_frames == 3 and info.axes_guessed
    frames = list(io.iter_label_frames(tmp_path / "stack.npy"))
    np.testing.assert_array_equal(np.stack(frames), stack)


def test_a_seg_npy_that_would_run_code_is_refused_unrun(tmp_path):
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    np.save(tmp_path / "bad_seg.npy", {"masks": np.ones((4, 4), np.uint16), "x": Payload()},
            allow_pickle=True)
    with pytest.raises(InputError, match=r"bad_seg\.npy: holds Python objects other than"):
        io.read_labels(tmp_path / "bad_seg.npy")
    assert not marker.exists()
    np.save(tmp_path / "no_masks_seg.npy", {"outlines": np.ones((4, 4))})
    with pytest.raises(InputError, match="without 'masks'"):
        io.read_labels(tmp_path / "no_masks_seg.npy")
    (tmp_path / "cut.npy").write_bytes(b"\x93NUMPY\x01\x00")
    with pytest.raises(InputError, match=r"cut\.npy: not a readable \.npy"):
        io.read_labels(tmp_path / "cut.npy")


def test_frames_are_read_lazily(tmp_path):
    f = tmp_path / "long.tif"
    tifffile.imwrite(f, np.zeros((50, 64, 64), np.uint16))
    it = io.iter_frames(f)
    first = next(it)
    assert first.shape == (64, 64)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        io.read_image(tmp_path / "nope.tif")


def test_truncated_tiff_is_a_clear_error(tmp_path):
    f = tmp_path / "t.tif"
    tifffile.imwrite(f, np.ones((6, 200, 200), np.uint16), photometric="minisblack")
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 3])
    with pytest.raises(InputError, match=r"t\.tif: .*(truncated|not a readable TIFF)"):
        list(io.iter_frames(f))


def test_garbage_file_is_not_a_readable_tiff(tmp_path):
    f = tmp_path / "g.tif"
    f.write_bytes(b"this is not a tiff")
    with pytest.raises(InputError, match="not a readable TIFF"):
        io.read_image(f)


def test_unsupported_suffix(tmp_path):
    f = tmp_path / "x.jpg"
    f.write_bytes(b"x")
    with pytest.raises(InputError, match="unsupported file type"):
        io.read_image(f)


def test_float_and_negative_labels_are_errors(tmp_path):
    tifffile.imwrite(tmp_path / "f.tif", np.full((5, 5), 0.5, np.float32))
    with pytest.raises(InputError, match="f.tif: labels has non-integer dtype"):
        io.read_labels(tmp_path / "f.tif")
    tifffile.imwrite(tmp_path / "n.tif", np.full((5, 5), -3, np.int16))
    with pytest.raises(InputError, match="n.tif: labels has negative values"):
        io.read_labels(tmp_path / "n.tif")


def test_folder_of_frames_must_be_consecutive_and_same_shape(tmp_path):
    for i in (0, 1, 3):
        tifffile.imwrite(tmp_path / f"frame_{i:03d}.tif", np.ones((5, 5), np.uint16))
    with pytest.raises(InputError, match="not consecutive"):
        list(io.iter_label_frames(tmp_path))
    (tmp_path / "frame_003.tif").unlink()
    tifffile.imwrite(tmp_path / "frame_002.tif", np.ones((6, 5), np.uint16))
    with pytest.raises(InputError, match="differs from the earlier frames"):
        list(io.iter_label_frames(tmp_path))


def test_empty_folder_is_an_error(tmp_path):
    with pytest.raises(InputError, match="no .tif/.tiff/.png/.npy images"):
        list(io.iter_label_frames(tmp_path))


@pytest.mark.realdata
def test_real_embryo_metadata(shared_data):
    info = io.image_info(shared_data / "embryo_epidermis/image_data/CropStack20000.tif")
    assert info.pixel_size == pytest.approx(0.2336, abs=1e-4)
    assert info.frame_interval == pytest.approx(180.045, abs=1e-3)
    z = io.image_info(shared_data / "wing_disc_8bit/test_image.tif")
    assert z.axes == "ZYX" and z.n_frames == 1
    assert io.read_image(shared_data / "wing_disc_8bit/test_image.tif").shape == (199, 206)


def _interior_counts_after_round_trip(tmp_path, labels, background=0):
    """(before, after) neighbour counts of every interior cell, matched by overlap."""
    from segtopo import topology

    io.write_tissue_analyzer(tmp_path, "img", labels, background=background)
    sk = tifffile.imread(tmp_path / "img" / "handCorrection.tif")
    back = io.read_tissue_analyzer(tmp_path / "img")
    before = topology.cell_table(labels, background=background)
    after = topology.cell_table(back).set_index("label")["n_neighbors"]
    inner = before[~before["is_border"]]
    # the cell read back where each interior cell was (its largest overlap)
    match = {lab: np.bincount(back[(labels == lab) & (back > 0)]).argmax()
             for lab in inner["label"]}
    got = np.array([after[match[lab]] for lab in inner["label"]])
    return sk, back, inner["n_neighbors"].to_numpy(), got


def _assert_tissue_analyzer_skeleton(sk, labels, background=0):
    m = sk == 255
    outside = (labels == 0) | ((labels == background) if background else False)
    blocks = m[:-1, :-1] & m[1:, :-1] & m[:-1, 1:] & m[1:, 1:]
    near = outside[:-1, :-1] | outside[1:, :-1] | outside[:-1, 1:] | outside[1:, 1:]
    assert not (blocks & ~near).any(), "2 x 2 blocks of membrane between cells"
    # cells are 4-connected and no two cells 4-touch: read back, every cell is one region
    cells = sk == 0
    assert not (cells[:, 1:] & cells[:, :-1] & (labels[:, 1:] != labels[:, :-1])).any()
    assert not (cells[1:] & cells[:-1] & (labels[1:] != labels[:-1])).any()


@pytest.mark.parametrize("touching", [False, True])
@pytest.mark.parametrize("seed, diameter", [(1, 20), (2, 12), (4, 30)])
def test_tissue_analyzer_round_trip_keeps_every_interior_neighbour_count(
        tmp_path, seed, diameter, touching):
    from skimage.segmentation import expand_labels

    from segtopo.synthetic import voronoi_tissue

    labels = voronoi_tissue((150, 190), cell_diameter=diameter, seed=seed).labels
    if touching:  # Cellpose-style: cells touch directly, no membrane pixels
        labels = expand_labels(labels, 1)
    sk, back, before, after = _interior_counts_after_round_trip(tmp_path, labels)
    _assert_tissue_analyzer_skeleton(sk, labels)
    assert back.max() == len(np.unique(labels[labels > 0]))  # no cell lost, split or added
    np.testing.assert_array_equal(after, before)


@pytest.mark.realdata
@pytest.mark.parametrize("frame", ["000", "001"])
def test_tissue_analyzer_round_trip_of_the_embryo_manual_labels(tmp_path, shared_data, frame):
    labels = io.read_labels(shared_data / "embryo_epidermis" / "first_few_frames"
                            / f"Segment_0_{frame}.tif")
    sk, back, before, after = _interior_counts_after_round_trip(tmp_path, labels, background=1)
    _assert_tissue_analyzer_skeleton(sk, labels, background=1)
    assert len(before) > 250
    np.testing.assert_array_equal(after, before)
    assert np.bincount(after).argmax() == 6


def test_skeleton_pairs_follow_the_topology_rule():
    from segtopo import topology
    from segtopo.synthetic import voronoi_tissue

    labels = voronoi_tissue((120, 150), cell_diameter=15, seed=3).labels
    labels[labels == 5] = 0  # a hole
    pairs = topology.neighbor_pairs(labels, background=7)
    assert io._pair_set(labels, 7) == set(zip(pairs["label_a"], pairs["label_b"], strict=True))


def test_skeleton_that_cannot_keep_a_contact_warns():
    lab = np.array([[1, 1, 1, 1],
                    [2, 3, 4, 4],
                    [5, 5, 5, 5]])  # a 1-px cell between four others
    with pytest.warns(UserWarning, match="could not keep their contact"):
        io.skeleton_from_labels(lab)
