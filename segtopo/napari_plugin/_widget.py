"""The dock widget: segment, paint a correction mask, apply it, save it, step through suspects.

A correction session: open an output folder (or an image), press *Find suspects* and
step through them with *Next* / *Previous* (the view jumps to the frame and centres on
the place); where a cell is wrong, press *New correction layer*, pick the mark (1 paint
membrane = split, 2 erase membrane = merge, 3 seed = one cell), paint, and press *Apply*:
the labels change only around the marks. *Save mask* writes ``<stem>_correction.tif``
next to the image, which a scene file picks up with ``correction = "{stem}_correction.tif"``
(path relative to the scene file), so a re-run honours the corrections.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from magicgui.widgets import (
    CheckBox,
    ComboBox,
    Container,
    FloatSpinBox,
    Label,
    PushButton,
)

from segtopo import _columns as C
from segtopo import segment as S
from segtopo._validate import InputError
from segtopo.napari_plugin import _folder
from segtopo.napari_plugin._correct import apply_correction, carry_marks
from segtopo.napari_plugin._suspects import find_suspects

CORRECTION_LAYER = "correction"
MARKS = {"1 paint membrane (split)": 1, "2 erase membrane (merge)": 2,
         "3 seed (one cell)": 3}
MARK_COLORS = {0: (0, 0, 0, 0), 1: (1.0, 1.0, 1.0, 1.0), 2: (1.0, 0.2, 0.2, 1.0),
               3: (0.2, 1.0, 0.3, 1.0), None: (0, 0, 0, 0)}


def correction_path(source) -> Path:
    """Where the correction mask of the image ``source`` is saved: ``<stem>_correction.tif``."""
    from segtopo.pipeline.plan import _stem  # the scene's {stem}: one definition

    p = Path(source)
    return p.with_name(f"{_stem(p)}_correction.tif")


def camera(viewer):
    """The viewer's camera (``viewer.scene.camera`` from napari 0.9, ``viewer.camera`` before)."""
    scene = getattr(viewer, "scene", None)
    return scene.camera if hasattr(scene, "camera") else viewer.camera


class ReviewWidget(Container):
    """Segment, correct and review the open image / stack (the segtopo dock widget)."""

    def __init__(self, napari_viewer):
        super().__init__(labels=True)
        self.viewer = napari_viewer
        self.image_layer = ComboBox(label="image", choices=self._image_names)
        self.labels_layer = ComboBox(label="labels", choices=self._labels_names)
        self.cell_diameter = FloatSpinBox(label="cell diameter (px, 0 = auto)", value=0.0,
                                          min=0.0, max=1000.0, step=1.0)
        self.h = FloatSpinBox(label="seed depth h", value=0.15, min=0.0, max=5.0, step=0.05)
        self.merge_threshold = FloatSpinBox(label="merge threshold", value=0.3, min=0.0,
                                            max=5.0, step=0.05)
        self.invert = CheckBox(text="dark membranes", value=False)
        self.segment_button = PushButton(text="Segment image")
        self.new_correction_button = PushButton(text="New correction layer")
        self.mark = ComboBox(label="mark", choices=list(MARKS))
        self.carry = CheckBox(text="carry marks to later frames", value=False)
        self.apply_button = PushButton(text="Apply correction")
        self.save_button = PushButton(text="Save mask")
        self.find_button = PushButton(text="Find suspects")
        self.previous_button = PushButton(text="< Previous")
        self.next_button = PushButton(text="Next >")
        self.suspect_info = Label(value="")
        self.status = Label(value="")
        self.extend([self.image_layer, self.labels_layer, self.cell_diameter, self.h,
                     self.merge_threshold, self.invert, self.segment_button,
                     self.new_correction_button, self.mark, self.carry, self.apply_button,
                     self.save_button, self.find_button, self.previous_button,
                     self.next_button, self.suspect_info, self.status])
        for lab in (self.suspect_info, self.status):
            lab.native.setWordWrap(True)
        self.suspects = pd.DataFrame()
        self.current = -1
        self._extra_params: dict = {}
        self._applied: dict[int, bytes] = {}
        self.segment_button.changed.connect(self.segment)
        self.new_correction_button.changed.connect(self.new_correction_layer)
        self.mark.changed.connect(self._select_mark)
        self.apply_button.changed.connect(self.apply)
        self.save_button.changed.connect(self.save_correction)
        self.find_button.changed.connect(self.find_suspects)
        self.next_button.changed.connect(self.next_suspect)
        self.previous_button.changed.connect(self.previous_suspect)
        self.labels_layer.changed.connect(self._load_params)
        for ev in (napari_viewer.layers.events.inserted, napari_viewer.layers.events.removed):
            ev.connect(self._refresh_choices)
        self._refresh_choices()

    # ---------------------------------------------------------------- layers
    def _layers(self, kind):
        from napari import layers

        cls = {"image": layers.Image, "labels": layers.Labels}[kind]
        return [ly for ly in self.viewer.layers if isinstance(ly, cls)
                and not getattr(ly, "rgb", False) and ly.name != CORRECTION_LAYER]

    def _image_names(self, _widget=None):
        return [ly.name for ly in self._layers("image")]

    def _labels_names(self, _widget=None):
        return [ly.name for ly in self._layers("labels")]

    def _refresh_choices(self, _event=None):
        self.image_layer.reset_choices()
        self.labels_layer.reset_choices()

    def _get(self, combo, what):
        name = combo.value
        if name is None or name not in self.viewer.layers:
            raise InputError(f"no {what} layer; open an image or a segtopo output folder first")
        return self.viewer.layers[name]

    def _meta(self, key):
        for combo in (self.labels_layer, self.image_layer):
            if combo.value in self.viewer.layers:
                v = self.viewer.layers[combo.value].metadata.get(key)
                if v:
                    return v
        return None

    def _load_params(self, _event=None):
        folder = self._meta("segtopo_folder")
        if not folder:
            return
        params = _folder.segment_params(folder)
        self.cell_diameter.value = float(params.pop("cell_diameter", 0.0) or 0.0)
        self.h.value = float(params.pop("h", self.h.value))
        self.merge_threshold.value = float(params.pop("merge_threshold",
                                                      self.merge_threshold.value))
        self.invert.value = bool(params.pop("invert", self.invert.value))
        allowed = set(S._segment_defaults()) - {"seeds", "mask", "correction"}
        self._extra_params = {k: v for k, v in params.items() if k in allowed}

    def params(self) -> dict:
        """The options of :func:`segtopo.segment.segment` set in the widget."""
        p = dict(self._extra_params)
        p.update(h=self.h.value, merge_threshold=self.merge_threshold.value,
                 invert=self.invert.value)
        if self.cell_diameter.value > 0:
            p["cell_diameter"] = self.cell_diameter.value
        return p

    def _frame(self, ndim: int) -> int | None:
        return int(self.viewer.dims.current_step[0]) if ndim == 3 else None

    def _say(self, text: str):
        self.status.value = text

    # ---------------------------------------------------------------- segment
    def segment(self, _event=None):
        """Segment the chosen image (a stack with :func:`segtopo.segment.segment_stack`)."""
        image = self._get(self.image_layer, "image")
        data = np.asarray(image.data)
        corr = self._correction_data(data.shape)
        kw = self.params()
        if data.ndim == 3:
            kw_stack = dict(kw)
            if corr is not None:
                kw_stack["correction"] = corr
            labels = np.stack(list(S.segment_stack(data, **kw_stack)))
        else:
            labels = S.segment(data, correction=corr, **kw)
        name = f"{image.name} labels"
        meta = {k: v for k, v in image.metadata.items() if k == "segtopo_source"}
        if image.source.path and "segtopo_source" not in meta:
            meta["segtopo_source"] = str(image.source.path)
        if name in self.viewer.layers:
            self.viewer.layers[name].data = labels
        else:
            self.viewer.add_labels(labels, name=name, opacity=0.4, metadata=meta)
        self.labels_layer.value = name
        self._applied.clear()
        n = len(np.unique(labels[labels > 0])) if labels.ndim == 2 else int(labels[-1].max())
        self._say(f"segmented {image.name}: {n} cells" + (" in the last frame"
                                                          if labels.ndim == 3 else ""))
        return labels

    # ---------------------------------------------------------------- correct
    def _correction_data(self, shape):
        if CORRECTION_LAYER not in self.viewer.layers:
            return None
        data = np.asarray(self.viewer.layers[CORRECTION_LAYER].data)
        return data if data.shape == tuple(shape) and data.any() else None

    def new_correction_layer(self, _event=None):
        """Add (or return) the ``correction`` layer: zeros of the labels' shape, to paint on."""
        if CORRECTION_LAYER in self.viewer.layers:
            layer = self.viewer.layers[CORRECTION_LAYER]
        else:
            labels = self._get(self.labels_layer, "labels")
            from napari.utils.colormaps import DirectLabelColormap

            layer = self.viewer.add_labels(
                np.zeros(labels.data.shape, np.uint8), name=CORRECTION_LAYER,
                colormap=DirectLabelColormap(color_dict=MARK_COLORS), opacity=0.9,
                metadata={k: v for k, v in labels.metadata.items()})
            layer.brush_size = 3
        self.viewer.layers.selection.active = layer
        layer.mode = "paint"
        self._select_mark()
        return layer

    def _select_mark(self, _event=None):
        if CORRECTION_LAYER in self.viewer.layers:
            self.viewer.layers[CORRECTION_LAYER].selected_label = MARKS[self.mark.value]

    def apply(self, _event=None):
        """Apply the marks of the current frame (and carry them on, if asked) to the labels.

        Only frames whose marks changed since they were last applied are re-segmented, and
        within a frame only a window around the marks.
        """
        labels = self._get(self.labels_layer, "labels")
        image = self._get(self.image_layer, "image")
        if CORRECTION_LAYER not in self.viewer.layers:
            raise InputError("no correction layer; press 'New correction layer' and paint")
        corr_layer = self.viewer.layers[CORRECTION_LAYER]
        lab, img = labels.data, np.asarray(image.data)
        if img.shape != lab.shape or corr_layer.data.shape != lab.shape:
            raise InputError(f"image {img.shape}, labels {lab.shape} and correction "
                             f"{corr_layer.data.shape} differ; choose matching layers")
        t = self._frame(lab.ndim)
        if t is not None and self.carry.value:
            corr_layer.data = carry_marks(corr_layer.data, lab, t)
        corr = corr_layer.data
        frames = [None] if t is None else [f for f in range(t, lab.shape[0])
                                           if f == t or self.carry.value]
        before = after = 0
        done = []
        for f in frames:
            m = corr if f is None else corr[f]
            key = m.tobytes()
            if not m.any() or self._applied.get(f) == key:
                continue
            cur = lab if f is None else lab[f]
            new = apply_correction(img if f is None else img[f], cur, m, **self.params())
            before += len(np.unique(cur[cur > 0]))
            after += len(np.unique(new[new > 0]))
            if f is None:
                lab[...] = new
            else:
                lab[f] = new
            self._applied[f] = key
            done.append(f)
        labels.refresh()
        self._redraw_classes(labels, done)
        where = "" if t is None else f" in frame(s) {', '.join(map(str, done))}"
        self._say(f"applied{where}: {before} -> {after} cells" if done
                  else "nothing new to apply (paint marks first)")
        return before, after

    def _redraw_classes(self, labels, frames):
        """Recompute the polygon classes of the corrected frames in the ``classes`` layer."""
        from segtopo import topology

        name = labels.name[: -len("labels")] + "classes"
        if not frames or not labels.name.endswith("labels") or name not in self.viewer.layers:
            return
        layer = self.viewer.layers[name]
        if layer.data.shape[:-1] != labels.data.shape:
            return
        for f in frames:
            lab = labels.data if f is None else labels.data[f]
            rgba = _folder.class_image(lab, topology.cell_table(lab))
            if f is None:
                layer.data[...] = rgba
            else:
                layer.data[f] = rgba
        layer.refresh()

    def save_correction(self, _event=None) -> Path:
        """Write the correction mask next to the image as ``<stem>_correction.tif``."""
        from segtopo._atomic import write_tiff

        if CORRECTION_LAYER not in self.viewer.layers:
            raise InputError("no correction layer to save; press 'New correction layer'")
        source = self._meta("segtopo_source")
        if not source:
            image = self._get(self.image_layer, "image")
            source = image.source.path
        if not source:
            raise InputError("the image has no file (it was not opened from disk); "
                             "save the correction layer with File > Save Selected Layer")
        path = correction_path(source)
        data = np.asarray(self.viewer.layers[CORRECTION_LAYER].data).astype(np.uint8)
        write_tiff(path, data, photometric="minisblack")
        self._say(f"saved {path.name}; in a scene: correction = \"{{stem}}_correction.tif\"")
        return path

    # ---------------------------------------------------------------- suspects
    def find_suspects(self, _event=None) -> pd.DataFrame:
        """List the suspects of the chosen labels (from the output folder's tables)."""
        labels = self._get(self.labels_layer, "labels")
        folder = labels.metadata.get("segtopo_folder")
        if folder:
            tables = {k: _folder.read_table(folder, f"{k}.csv")
                      for k in ("cells", "tracks", "divisions")}
        else:
            from segtopo import topology

            data = labels.data if labels.data.ndim == 3 else labels.data[None]
            cells = pd.concat([topology.cell_table(f).assign(**{C.FRAME: t})
                               for t, f in enumerate(data)], ignore_index=True)
            tables = {"cells": cells}
        self.suspects = find_suspects(**tables)
        self.current = -1
        pts = self.suspects[[C.FRAME, C.Y, C.X]].to_numpy(float).reshape(-1, 3)
        if labels.data.ndim == 2:
            pts = pts[:, 1:]
        kw = {"features": self.suspects[["kind", "reason"]], "size": 12, "symbol": "ring",
              "face_color": "yellow", "border_color": "yellow"}
        if "suspects" in self.viewer.layers:
            layer = self.viewer.layers["suspects"]
            layer.data = pts
            layer.features = kw["features"]
        else:
            self.viewer.add_points(pts, name="suspects", **kw)
        counts = self.suspects["kind"].value_counts()
        self.suspect_info.value = (f"{len(self.suspects)} suspects: " + ", ".join(
            f"{n} {k}" for k, n in counts.items())) if len(self.suspects) else "no suspects"
        self.viewer.layers.selection.active = labels
        return self.suspects

    def go_to(self, i: int):
        """Jump the view to suspect ``i``: its frame, centred on it."""
        if not len(self.suspects):
            return None
        self.current = int(i) % len(self.suspects)
        row = self.suspects.iloc[self.current]
        labels = self._get(self.labels_layer, "labels")
        if labels.data.ndim == 3:
            self.viewer.dims.set_current_step(0, int(row[C.FRAME]))
        camera(self.viewer).center = (float(row[C.Y]), float(row[C.X]))
        self.suspect_info.value = (f"{self.current + 1} / {len(self.suspects)} "
                                   f"(frame {int(row[C.FRAME])}): {row['reason']}")
        return row

    def next_suspect(self, _event=None):
        """Go to the next suspect (wraps around)."""
        return self.go_to(self.current + 1)

    def previous_suspect(self, _event=None):
        """Go to the previous suspect (wraps around)."""
        return self.go_to(self.current - 1 if self.current >= 0 else -1)
