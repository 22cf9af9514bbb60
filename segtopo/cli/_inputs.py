"""Checks the commands share before they work on a file.

Its kind, its axes and channels, an outside region in label images, and notes on stderr.

Notes and warnings go to stderr as one line each (``segtopo CMD: note: ...``), so that
stdout stays the command's result.
"""

from __future__ import annotations

import contextlib
import os
import sys

from segtopo._validate import InputError

# label given to the outside regions found by segtopo._kind.outside_labels: one value for
# every frame, beyond any label a 16-bit image holds, and small enough that tables indexed
# by label stay small (a frame that has a cell of this label is an error, see below)
OUTSIDE = 2**20 - 1

KIND_CHOICES = ("auto", "raw", "labels", "membrane")


def say(command: str, text: str, *, level: str = "note") -> None:
    """Print ``segtopo COMMAND: LEVEL: TEXT`` on stderr."""
    print(f"segtopo {command}: {level}: {text}", file=sys.stderr, flush=True)


def add_kind_option(parser, default_help: str) -> None:
    """Add ``--kind`` (what the input is; default: detected from the pixels)."""
    parser.add_argument("--kind", default="auto", choices=KIND_CHOICES,
                        help="what the input is (default: detected from its pixels; "
                        f"{default_help})")


def read_notes(info, *, channel: int = 0) -> list[str]:
    """How an image is read, where its file leaves room for doubt (axes, channels)."""
    notes = []
    if info.axes_guessed:
        n = info.shape[0]
        notes.append(f"{info.path}: the file does not say what its {n} planes are; read as "
                     f"{n} time frames (axes {info.axes}); if they are z-slices, give --axes "
                     f"Z{info.axes[1:]}")
    if info.n_channels > 1:
        notes.append(f"{info.path}: has {info.n_channels} channels (axes {info.axes}); using "
                     f"channel {channel} (--channel N for another)")
    return notes


def describe_read(info, command: str, *, channel: int = 0) -> None:
    """Say how an image was read when its file leaves room for doubt (axes, channels)."""
    for text in read_notes(info, channel=channel):
        say(command, text)


def resolve_kind(path, want, *, command: str, kind: str = "auto", axes=None):
    """The kind of ``path`` (``--kind`` if given, else detected), checked against ``want``."""
    from segtopo import _kind

    if kind != "auto":
        return _kind.KindGuess(kind, f"given as --kind {kind}",
                               membrane_value=None, thin=kind == "membrane")
    return _kind.require_kind(path, want, command=command, axes=axes)


def check_outputs(command: str, outputs, inputs) -> None:
    """Refuse outputs that would overwrite an input (before anything is written)."""
    from segtopo._validate import check_not_input

    check_not_input(outputs, inputs)


def noting_empty(frames, *, background: int, path, command: str):
    """Yield label frames, saying in one warning which of them hold no cell at all.

    A frame of only 0 and ``background`` (an export that lost a frame) leaves a gap that
    tracking bridges; the user should know that it happened and where.
    """
    empty = []
    for t, lab in enumerate(frames):
        if not ((lab != 0) & (lab != background)).any():
            empty.append(t)
        yield lab
    if empty:
        shown = ", ".join(map(str, empty[:10])) + (" ..." if len(empty) > 10 else "")
        say(command, f"{os.fspath(path)}: {len(empty)} frame(s) hold no cell, only "
            f"background: {shown}; tracks are bridged across them, and they count in no "
            "statistic", level="warning")


def without_outside(frames, *, background, path, command: str):
    """Yield label frames with outside regions (if ``background`` is None) set to OUTSIDE.

    With ``background`` given (``--background N``, 0 included), frames pass unchanged.
    The first frame where an outside region is found is named in one note.
    """
    import numpy as np

    from segtopo import _kind

    if background is not None:
        yield from frames
        return
    first = None
    for t, lab in enumerate(frames):
        found = _kind.outside_labels(lab)
        if found:
            if first is None:
                first = t
                names = "; ".join(f"label {v} ({d})" for v, d in found)
                say(command, f"{os.fspath(path)}: frame {t}: {names} looks like the outside of "
                    "the tissue, not a cell: treated as background (in every frame where one "
                    "is found); --background N names it yourself, --background 0 counts "
                    "every label as a cell")
            if (lab == OUTSIDE).any():
                raise InputError(
                    f"{os.fspath(path)}: frame {t}: has a cell labelled {OUTSIDE} and an "
                    "outside region; give --background N for the outside label")
            lab = lab.astype(np.int64 if lab.max() >= 2**31 else np.int32)
            lab[np.isin(lab, [v for v, _ in found])] = OUTSIDE
        yield lab


def background_for(background) -> int:
    """The background label to pass on: OUTSIDE in auto mode, else the one given."""
    return OUTSIDE if background is None else int(background)


def check_frame_kind(path, want, *, command: str, kind: str, axes=None):
    """Kind check for a label input (file, folder of frames or Tissue Analyzer folder).

    Returns the KindGuess; a Tissue Analyzer folder passes as labels.
    """
    from segtopo import io

    p = os.fspath(path)
    if os.path.isdir(p) and io.find_tissue_analyzer(p):
        from segtopo._kind import KindGuess

        return KindGuess("labels", "a Tissue Analyzer folder")
    return resolve_kind(path, want, command=command, kind=kind, axes=axes)


def membrane_error(path, guess, command: str) -> InputError:
    """The error for a membrane mask given where labels are needed and it cannot be read."""
    if guess.thin:
        return InputError(
            f"{os.fspath(path)}: looks like {guess.why}; 'segtopo {command}' reads skeletons "
            f"from Tissue Analyzer folders: put it as <folder>/<name>/handCorrection.tif and "
            f"give <folder>, or measure it with 'segtopo measure {os.fspath(path)} -o cells.csv'")
    return InputError(
        f"{os.fspath(path)}: looks like {guess.why}, not a label image; segment it first: "
        f"'segtopo segment {os.fspath(path)} -o labels.tif' (or --kind labels if it really is one)")


@contextlib.contextmanager
def about(path):
    """Prefix user errors raised inside the block with the file they concern.

    Stage functions work on arrays and do not know file names; the command line does.
    """
    try:
        yield
    except InputError as exc:
        name = os.fspath(path)
        if str(exc).startswith(name):
            raise
        raise InputError(f"{name}: {exc}") from None
