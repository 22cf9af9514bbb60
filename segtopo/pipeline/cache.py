"""Content keys and cache records: what makes a finished stage reusable."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import shutil
from collections.abc import Iterable
from pathlib import Path

from segtopo import __version__
from segtopo._atomic import write_json
from segtopo.pipeline.scene import _jsonable

# names inside an output folder
_CACHE = ".cache"
_SUMMARY = "summary"
_LOCK = ".segtopo.lock"
_WORKERS_LOCK = ".segtopo.workers.lock"


@functools.cache
def code_version() -> str:
    """``"<version>+<hash>"``: the segtopo version and a SHA-256 of its Python sources.

    Part of every cache key, so a changed segtopo (an upgrade, or an edit of a development
    install that keeps its version number) recomputes the stages instead of reusing
    outputs of other code. Computed once per process (about 80 small files).
    """
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        h.update(f.read_bytes())
    return f"{__version__}+{h.hexdigest()[:16]}"


def _sha256_file(path, chunk: int = 1 << 20) -> str:
    """SHA-256 of a file's bytes; of a folder (a Zarr store): of its files' names and bytes."""
    path = Path(path)
    if path.is_dir():
        h = hashlib.sha256()
        for f in sorted(p for p in path.rglob("*") if p.is_file()):
            h.update(f.relative_to(path).as_posix().encode() + b"\0")
            h.update(_sha256_file(f, chunk).encode())
        return h.hexdigest()
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            b = fh.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def _key(*parts) -> str:
    blob = json.dumps(_jsonable(list(parts)), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def _record_path(folder: Path, stage: str) -> Path:
    return folder / _CACHE / f"{stage}.json"


def _valid_record(folder: Path, stage: str, key: str) -> dict | None:
    p = _record_path(folder, stage)
    try:
        rec = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if rec.get("key") != key:
        return None
    for rel, digest in rec.get("outputs", {}).items():
        f = folder / rel
        if not f.exists() or _sha256_file(f) != digest:
            return None
    return rec


def _drop_record(folder: Path, stage: str) -> None:
    """Forget a stage's record and delete the outputs it lists (they are being redone)."""
    p = _record_path(folder, stage)
    try:
        rec = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        rec = {}
    p.unlink(missing_ok=True)
    for rel in rec.get("outputs", {}):
        _remove(folder / rel)


def _remove(path: Path) -> None:
    """Delete an output file or folder (a Zarr store), if it is there."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(OSError):
            path.unlink()


def _write_record(folder: Path, stage: str, key: str, outputs: Iterable[str], seconds: float):
    rec = {"stage": stage, "key": key, "seconds": round(seconds, 6),
           "outputs": {rel: _sha256_file(folder / rel) for rel in sorted(outputs)},
           "segtopo": code_version()}
    write_json(_record_path(folder, stage), rec)
