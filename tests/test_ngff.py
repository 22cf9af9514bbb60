"""OME-Zarr input and labels output (segtopo.ngff, segtopo run on a store)."""

from __future__ import annotations

import json

import _pipeline_data as D
import numpy as np
import pytest
import tifffile

from segtopo import io, ngff
from segtopo._validate import InputError
from segtopo.cli import main

zarr = pytest.importorskip("zarr")


@pytest.fixture(scope="module")
def movies(tmp_path_factory):
    """The same 3-frame raw movie as an ImageJ TIFF and as an OME-Zarr (0.5 um, 60 s)."""
    folder = tmp_path_factory.mktemp("movies")
    tif = D.raw_timelapse(folder / "plain.tif", seed=3, n_frames=3)
    images = tifffile.imread(tif)
    tifffile.imwrite(folder / "movie.tif", images, imagej=True, resolution=(2.0, 2.0),
                     metadata={"axes": "TYX", "unit": "um", "finterval": 60.0})
    store = ngff.write_image(folder / "movie.ome.zarr", images, n_frames=len(images),
                             shape=images.shape[1:], dtype=images.dtype, pixel_size=0.5,
                             frame_interval=60.0)
    return folder / "movie.tif", store, images


def test_metadata_and_frames_are_read_from_the_store(movies):
    _, store, images = movies
    info = ngff.image_info(store)
    assert (info.axes, info.shape, info.n_frames) == ("TYX", images.shape, len(images))
    assert (info.pixel_size, info.frame_interval) == (0.5, 60.0)
    assert info.dtype == images.dtype
    frames = list(ngff.iter_frames(store))
    assert all(np.array_equal(f, g) for f, g in zip(frames, images, strict=True))


def test_a_store_written_by_ome_zarr_is_read_with_z_projection_and_units(tmp_path):
    ome_writer = pytest.importorskip("ome_zarr.writer")
    rng = np.random.default_rng(0)
    data = rng.integers(0, 4000, (3, 2, 4, 30, 40), dtype=np.uint16)  # t, c, z, y, x
    root = zarr.open_group(str(tmp_path / "tczyx.ome.zarr"), mode="w")
    axes = [{"name": "t", "type": "time", "unit": "minute"},
            {"name": "c", "type": "channel"},
            {"name": "z", "type": "space", "unit": "micrometer"},
            {"name": "y", "type": "space", "unit": "nanometer"},
            {"name": "x", "type": "space", "unit": "nanometer"}]
    import inspect

    scale = [2.0, 1.0, 1.0, 250.0, 250.0]
    if "scale" in inspect.signature(ome_writer.write_image).parameters:  # newer ome-zarr
        kw = {"scale": dict(zip("tczyx", scale, strict=True)),
              "axes_units": {a["name"]: a["unit"] for a in axes if "unit" in a}}
        axes = [a["name"] for a in axes]
    else:
        kw = {"coordinate_transformations": [[{"type": "scale", "scale": scale}]]}
    ome_writer.write_image(data, root, axes=axes, scale_factors=[], **kw)
    info = ngff.image_info(tmp_path / "tczyx.ome.zarr")
    assert info.axes == "TCZYX" and info.n_frames == 3
    assert info.pixel_size == pytest.approx(0.25) and info.frame_interval == 120.0
    frames = list(ngff.iter_frames(tmp_path / "tczyx.ome.zarr", channel=1))
    assert all(np.array_equal(f, data[t, 1].max(axis=0)) for t, f in enumerate(frames))


def test_tiff_and_ome_zarr_of_one_movie_give_identical_tables(movies, tmp_path):
    tif, store, _ = movies
    for name, src in (("tif", tif), ("zarr", store)):
        scene = tmp_path / f"{name}.toml"
        scene.write_text(f'[scene]\nskip = ["figures"]\n[[inputs]]\npath = "{src}"\n'
                         'name = "movie"\n')
        assert main(["run", str(scene), "-o", str(tmp_path / name), "--quiet"]) == 0
    a, b = D.result_files(tmp_path / "tif"), D.result_files(tmp_path / "zarr")
    tables = sorted(k for k in a if k.endswith((".csv", ".json", ".txt")))
    assert "movie/cells.csv" in tables and "movie/tracks.csv" in tables
    assert [k for k in tables if a[k] != b.get(k)] == []
    from segtopo import pipeline

    for src in (tif, store):
        stack = pipeline.plan_batch(pipeline.implicit_scene(src)).stacks[0]
        assert (stack.pixel_size, stack.frame_interval) == (0.5, 60.0)


def test_labels_written_as_ome_zarr_open_as_a_label_image_of_the_movie(movies, tmp_path):
    reader = pytest.importorskip("ome_zarr.reader")
    from ome_zarr.io import parse_url

    tif, store, _ = movies
    assert main(["run", str(tif), "-o", str(tmp_path / "tif"), "--workers", "1",
                 "--quiet"]) == 0
    assert main(["run", str(store), "-o", str(tmp_path / "z"), "--workers", "1", "--quiet",
                 "--labels-format", "zarr"]) == 0
    out = tmp_path / "z" / "labels.ome.zarr"
    assert not (tmp_path / "z" / "labels.tif").exists()
    expected = tifffile.imread(tmp_path / "tif" / "labels.tif")
    got = list(ngff.iter_label_frames(out))
    assert all(np.array_equal(g, e) for g, e in zip(got, expected, strict=True))
    assert (tmp_path / "z" / "cells.csv").read_bytes() == \
        (tmp_path / "tif" / "cells.csv").read_bytes()
    meta = json.loads((out / ".zattrs").read_text())
    source = out / meta["image-label"]["source"]["image"]  # relative to the labels
    assert source.resolve() == store.resolve()
    # ome-zarr's reader (as napari-ome-zarr uses it) finds the movie as the labels' image
    nodes = {str(n.zarr).split(" ")[0]: n for n in reader.Reader(parse_url(str(out)))()}
    assert set(nodes) == {str(out), str(store)}
    node = nodes[str(out)]
    assert {type(s).__name__ for s in node.specs} == {"Label", "Multiscales"}
    assert node.metadata["coordinateTransformations"][0][0]["scale"] == [60.0, 0.5, 0.5]
    # a re-run takes the zarr labels from the cache
    assert main(["run", str(store), "-o", str(tmp_path / "z"), "--workers", "1", "--quiet",
                 "--labels-format", "zarr"]) == 0
    man = json.loads((tmp_path / "z" / "manifest.json").read_text())
    assert all(s["cached"] for s in man["stacks"]["movie"]["stages"].values())


def test_a_scene_input_may_name_an_ome_zarr_store(movies, tmp_path):
    _, store, _ = movies
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[scene]\nskip = ["figures", "track"]\n[[inputs]]\npath = "{store}"\n'
                     'name = "pos1"\n')
    assert main(["run", str(scene), "-o", str(tmp_path / "out"), "--quiet"]) == 0
    assert (tmp_path / "out" / "pos1" / "cells.csv").is_file()


def _bad_axes(store, tmp_path):
    import shutil

    bad = tmp_path / "bad.ome.zarr"
    shutil.copytree(store, bad)
    meta = json.loads((bad / ".zattrs").read_text())
    meta["multiscales"][0]["axes"][0] = {"name": "angle", "type": "angle"}
    (bad / ".zattrs").write_text(json.dumps(meta))
    return bad


def test_bad_stores_give_one_line_and_exit_2(movies, tmp_path, capsys):
    _, store, _ = movies
    plain = zarr.open_group(str(tmp_path / "plain.zarr"), mode="w")
    plain.create_array("0", shape=(2, 10, 10), dtype="uint16")
    for path, words in ((tmp_path / "plain.zarr", "without an OME-Zarr multiscale image"),
                        (_bad_axes(store, tmp_path), "cannot map axis 'angle'")):
        assert main(["run", str(path), "-o", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err and str(path) in err
        with pytest.raises(InputError, match=words):
            ngff.image_info(path)


def test_axes_override_and_bad_axes_override(movies):
    _, store, images = movies
    assert ngff.image_info(store, axes="tyx").axes == "TYX"
    with pytest.raises(InputError, match="do not fit the data"):
        ngff.image_info(store, axes="YX")


def test_tiff_frames_are_not_read_by_ngff():
    assert not ngff.is_zarr("movie.tif") and ngff.is_zarr("movie.ome.zarr")
    assert io.IMAGE_SUFFIXES  # TIFF inputs keep their own streamed reader


def test_a_window_of_frames_is_read_from_its_chunks_alone(tmp_path):
    rng = np.random.default_rng(1)
    data = rng.integers(0, 255, (7, 12, 16), dtype=np.uint8)
    g = zarr.open_group(str(tmp_path / "m.ome.zarr"), mode="w")
    arr = g.create_array("0", shape=data.shape, chunks=(3, 12, 16), dtype=data.dtype)
    arr[:] = data
    g.attrs["multiscales"] = [{"version": "0.4", "axes": ["t", "y", "x"],
                               "datasets": [{"path": "0"}]}]
    for a, b in ((0, 7), (2, 5), (4, 9), (6, 7)):
        got = list(ngff.iter_frames(tmp_path / "m.ome.zarr", start=a, stop=b))
        assert len(got) == min(b, 7) - a
        assert all(np.array_equal(f, data[a + i]) for i, f in enumerate(got))
