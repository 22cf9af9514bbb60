"""The npe2 reader: a segtopo output folder -> layers (see :func:`._folder.read_output`)."""

from __future__ import annotations

import os

from segtopo._validate import InputError
from segtopo.napari_plugin._folder import find_stacks, read_output


def get_reader(path):
    """Return a reader for a segtopo output folder, or None for anything else.

    ``path`` may be one path or a list of one path (napari passes either).
    """
    if isinstance(path, list | tuple):
        if len(path) != 1:
            return None
        path = path[0]
    path = os.fspath(path)
    if not os.path.isdir(path):
        return None
    try:
        find_stacks(path)
    except InputError:
        return None
    return read_folder


def read_folder(path):
    """Layer data of every stack of a segtopo output folder."""
    if isinstance(path, list | tuple):
        path = path[0]
    return read_output(path)
