"""Root conftest: the napari plugin's modules are collected (doctests) only with napari."""

import importlib.util

collect_ignore_glob = [] if importlib.util.find_spec("napari") else ["segtopo/napari_plugin/*"]
