"""Tests of segtopo.figures: the polygon-class colours, and figures drawn from real tables."""

import numpy as np
import pandas as pd
import pytest

from segtopo import synthetic
from segtopo.figures import images, overlay, tracking
from segtopo.topology import cell_table


@pytest.fixture(scope="module")
def tissue():
    return synthetic.voronoi_tissue((120, 150), cell_diameter=20, seed=3)


def test_polygon_colours_follow_the_paper_and_set_border_cells_apart(tissue):
    cells = cell_table(tissue.labels)
    rgba = images.polygon_color_image(tissue.labels, cells)
    assert rgba.shape == (*tissue.labels.shape, 4)
    for row in cells.itertuples():
        y, x = np.argwhere(tissue.labels == row.label)[0]
        want = images.POLYGON_COLORS.get(row.n_neighbors, images.OTHER_COLOR)
        if row.is_border:
            assert rgba[y, x, 3] < 1.0  # translucent, and mixed with the border colour
            assert not np.allclose(rgba[y, x, :3], want)
        else:
            assert rgba[y, x, 3] == 1.0
            np.testing.assert_allclose(rgba[y, x, :3], want)
    assert np.all(rgba[tissue.labels == 0, 3] == 0)
    assert images.POLYGON_COLORS[4] == pytest.approx((0.12, 0.35, 0.95))  # blue
    assert images.POLYGON_COLORS[6][0] > 0.8  # red


def test_sigma_figure_draws_a_failed_fit_read_back_from_json():
    """sigma_fit.json writes NaN as null: a fit with lambda None draws the points only."""
    sigma = pd.DataFrame({"n_neighbors": [4, 5, 6, 7], "cells": [10, 20, 30, 10],
                          "divisions": [0, 1, 0, 0], "fraction": [0.0, 0.05, 0.0, 0.0],
                          "ci_low": [0.0, 0.01, 0.0, 0.0], "ci_high": [0.3, 0.24, 0.11, 0.3]})
    failed = {"lambda": None, "A": None, "lambda_ci_low": None, "lambda_ci_high": None,
              "success": False}
    fig = tracking.plot_sigma(sigma, failed)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert not any(t.startswith("fit") for t in labels)
    good = {"lambda": 0.8, "A": 1e-4, "lambda_ci_low": 0.5, "lambda_ci_high": 1.1}
    labels = [t.get_text() for t in tracking.plot_sigma(sigma, good).axes[0]
              .get_legend().get_texts()]
    assert any(t.startswith("fit") for t in labels) and "95 % CI of lambda" in labels


def test_overlay_outlines_keep_neighbouring_cells_of_one_class_apart():
    # two hexagon-class cells touching directly (no membrane line between them)
    labels = np.zeros((20, 31), np.int32)
    labels[:, :15], labels[:, 15:] = 1, 2
    cells = pd.DataFrame({"label": [1, 2], "n_neighbors": [6, 6], "is_border": [False, False]})
    rgb = overlay.overlay_rgb(None, labels, cells, zoom=2)
    assert rgb.shape == (40, 62, 3) and rgb.dtype == np.uint8
    red = np.array([230, 26, 26])
    assert (rgb[:, 5] == red).all() and (rgb[:, 50] == red).all()
    seam = rgb[:, 29]  # the last column of cell 1 before cell 2, at zoom 2
    assert (seam.sum(axis=1) < red.sum() * 0.6).all()  # a dark line


def test_overlay_picture_has_title_legend_and_a_scale_bar_of_round_length(tissue):
    cells = cell_table(tissue.labels)
    pic = overlay.overlay_image(None, tissue.labels, cells, pixel_size=0.25, title="t")
    assert pic.size[0] > 720 and pic.size[1] > tissue.labels.shape[0] * 5  # zoom 5 + header
    assert overlay.scale_bar_length(150, 0.25) == (20.0, "5 µm")
    assert overlay.scale_bar_length(1000, 0.1) == (200.0, "20 µm")


def test_timelapse_animation_has_a_frame_per_frame_and_is_deterministic(tmp_path):
    movie = synthetic.proliferating_timelapse((90, 110), n_frames=4, seed=2, render=False,
                                              sigma_A=0.02, sigma_lambda=0.4)
    from segtopo.topology import cell_table_stack
    from segtopo.track import track

    res = track(movie.labels)
    cells = cell_table_stack(movie.labels)
    paths = []
    for k in range(2):
        p = tmp_path / f"a{k}.gif"
        overlay.save_timelapse_animation(p, ((None, lab) for lab in movie.labels), cells,
                                         tracks=res.tracks, divisions=res.divisions, t1=res.t1,
                                         n_frames=4, name="m")
        paths.append(p)
    from PIL import Image

    with Image.open(paths[0]) as gif:
        assert gif.n_frames == 4
    assert paths[0].read_bytes() == paths[1].read_bytes()


def test_raster_charts_write_pngs_from_the_same_series(tmp_path, tissue):
    from segtopo import stats
    from segtopo.figures import raster

    table = stats.cedh(cell_table(tissue.labels))
    raster.save_cedh_chart(tmp_path / "c.png", table, label="x")
    sigma = pd.DataFrame({"n_neighbors": [4, 5, 6, 7], "cells": [10, 20, 30, 10],
                          "divisions": [0, 1, 3, 2], "fraction": [0.0, 0.05, 0.1, 0.2],
                          "ci_low": [0.0, 0.01, 0.03, 0.05], "ci_high": [0.3, 0.24, 0.26, 0.5]})
    fit = {"lambda": 0.8, "A": 1e-3, "lambda_ci_low": 0.5, "lambda_ci_high": 1.1,
           "deviance": 1.2, "dof": 2, "p_value": 0.55}
    raster.save_sigma_chart(tmp_path / "s.png", sigma, fit)
    from PIL import Image

    for name in ("c.png", "s.png"):
        with Image.open(tmp_path / name) as im:
            assert im.format == "PNG" and im.size[0] > 500
    assert raster.nice_ticks(0, 1) == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]


def test_sigma_law_is_drawn_as_a_chance_per_frame_that_never_exceeds_one():
    from segtopo.figures._series import per_frame, sigma_curves

    sigma = pd.DataFrame({"n_neighbors": [5, 9, 10], "cells": [100, 20, 10],
                          "divisions": [1, 8, 5], "fraction": [0.01, 0.4, 0.5],
                          "ci_low": [0.0, 0.2, 0.2], "ci_high": [0.05, 0.6, 0.8]})
    cur = sigma_curves(sigma, {"lambda": 1.0, "A": 1e-4, "deviance": 9.0, "dof": 1,
                               "p_value": 0.003})
    grid, y, label = cur["law"]
    assert y.max() < 1 and np.all(np.diff(y) > 0)
    assert per_frame(1e-4) == pytest.approx(1e-4, rel=1e-4)  # the same for small rates
    assert "deviance 9 on 1 dof" in label and "p = 0.003" in label
