"""The correction session of the README, replayed in a real napari window; writes the screenshot.

    mkdir movie && cp ../shared/data/wing_disc_16bit_timelapse/derived_ProjIm_TYX.tif movie/
    # (the correction mask is saved beside the movie: never into ../shared/data)
    segtopo run movie/derived_ProjIm_TYX.tif -o wing
    xvfb-run -a -s "-screen 0 1400x900x24" python docs/napari_session.py wing

It opens the folder as ``segtopo view`` does, lists the suspects, jumps to the daughter
that vanishes after one frame (frame 9, the division of the rounded cell), paints the
marks a reviewer paints there (an erase stroke over the line the segmentation drew
through the dark cytoplasm, a membrane stroke along the cleavage furrow), applies them,
carries them to frame 10, saves the mask and takes a screenshot of the window.
"""

import sys
from pathlib import Path

import numpy as np
from napari.settings import get_settings
from qtpy.QtWidgets import QApplication
from skimage.draw import line

from segtopo.cli.view import open_viewer
from segtopo.napari_plugin._correct import _shared_edge
from segtopo.napari_plugin._widget import camera

get_settings().application.gui_notification_level = "none"  # no toasts in the picture
out = Path(sys.argv[1])
shot = Path(__file__).with_name("napari_session.png")
viewer = open_viewer(out, show=True)
viewer.window._qt_window.resize(1500, 860)
QApplication.processEvents()  # lay the dock widget out before anything is drawn
widget = viewer.window.dock_widgets["segtopo"]
widget.image_layer.value, widget.labels_layer.value = "raw", "labels"
suspects = widget.find_suspects()
print(suspects["kind"].value_counts().to_string())
i = suspects.index[(suspects.kind == "vanishing daughter") & (suspects.frame == 9)
                   & (suspects.y > 30) & (suspects.y < 70)][0]
row = widget.go_to(i)
print("suspect:", row["reason"])
labels = viewer.layers["labels"]
before = labels.data.copy()
t = int(row["frame"])
daughter = int(row["label"])
# the daughter's sister: the other new cell of the same division in this frame
lab = before[t]
ys, xs = np.nonzero(lab == daughter)
sister = np.bincount(lab[max(ys.min() - 3, 0):ys.min(), xs.min():xs.max()].ravel()).argmax()
corr_layer = widget.new_correction_layer()
marks = np.zeros_like(corr_layer.data)
marks[t][_shared_edge(lab, [daughter, sister])] = 2  # erase the line through the cytoplasm
rr, cc = line(58, 74, 41, 126)  # the cleavage furrow, as seen in frame 8
for d in (-1, 0, 1):
    marks[t, rr + d, cc] = 1
corr_layer.data = marks
widget.carry.value = True
widget.apply()
print(widget.status.value)
after = labels.data
for f in (t, t + 1):
    if f < after.shape[0]:
        print(f"frame {f}: {len(np.unique(before[f])) - 1} -> {len(np.unique(after[f])) - 1} cells")
path = widget.save_correction()
print("saved", path)
viewer.reset_view()
widget.go_to(i)
camera(viewer).zoom = camera(viewer).zoom * 1.3
viewer.layers["T1"].visible = False
from napari._qt.dialogs.qt_notification import NapariQtNotification  # noqa: E402

for toast in viewer.window._qt_window.findChildren(NapariQtNotification):
    toast.close()  # napari's notice that its PyQt5 support is deprecated
QApplication.processEvents()
viewer.screenshot(str(shot), canvas_only=False, flash=False)
print("wrote", shot)
np.save(out / "corrected_labels.npy", after)
viewer.close()
