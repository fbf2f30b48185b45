"""Results written as a run goes, so a process killed mid-run loses at most a few seconds of them.

A writer appends its rows in numbered chunk files under ``DIR/partial/`` (``<name>-<k>.npz``,
each holding the rows since the previous chunk) and rewrites small JSON documents there whole
(``<name>.json``, written to a temporary file and renamed, so a reader never sees half of one).
At a normal end the service writes its final files and removes its own checkpoints
(:meth:`ChunkWriter.discard`; ``partial/`` goes with the last); after a crash :func:`recover`
turns what is left into the final files' names.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np

PARTIAL = "partial"
_CHUNK = re.compile(r"^(?P<name>[A-Za-z0-9_]+)-(?P<k>\d{6})\.npz$")


def write_json_atomic(path: Path, doc: object) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


class ChunkWriter:
    """Appends rows of named arrays as numbered chunk files ``<out>/partial/<name>-<k>.npz``."""

    def __init__(self, out_dir: Path, name: str):
        self.dir = Path(out_dir) / PARTIAL
        self.name = name
        self.k = 0
        self._written: set[Path] = set()

    def append(self, **arrays: np.ndarray) -> Path:
        """One chunk of rows (every array the same length along axis 0); returns its file."""
        self.dir.mkdir(parents=True, exist_ok=True)
        path = self.dir / f"{self.name}-{self.k:06d}.npz"
        tmp = path.with_name(path.stem + ".tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
        self._written.add(path)
        self.k += 1
        return path

    def json(self, name: str, doc: object) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.dir / f"{name}.json", doc)
        self._written.add(self.dir / f"{name}.json")

    def discard(self) -> None:
        """Remove this writer's checkpoints once the final files are written (``partial/`` too, if empty)."""
        for f in self._written:
            f.unlink(missing_ok=True)
        self._written.clear()
        try:
            self.dir.rmdir()
        except OSError:  # not empty (another service's checkpoints) or already gone
            pass


def recover(out_dir: Path) -> list[str]:
    """After a crash: ``partial/<name>-*.npz`` chunks concatenated into ``<name>.npz`` and
    ``partial/<name>.json`` moved to ``<name>.json``, where no final file of that name exists.
    Returns the files recovered. What was recovered leaves ``partial/``, and ``partial/`` goes if
    nothing else is left in it."""
    out_dir = Path(out_dir)
    d = out_dir / PARTIAL
    if not d.is_dir():
        return []
    chunks: dict[str, list[Path]] = {}
    recovered: list[str] = []
    for f in sorted(d.iterdir()):
        m = _CHUNK.match(f.name)
        if m:
            chunks.setdefault(m.group("name"), []).append(f)
        elif f.suffix == ".json" and not f.name.endswith(".tmp") and not (out_dir / f.name).exists():
            os.replace(f, out_dir / f.name)
            recovered.append(f.name)
    for name, files in chunks.items():
        target = out_dir / f"{name}.npz"
        if target.exists():
            continue
        parts = [dict(np.load(f)) for f in files]
        keys = parts[0].keys()
        np.savez_compressed(target, **{k: np.concatenate([p[k] for p in parts]) for k in keys})
        recovered.append(target.name)
        for f in files:
            f.unlink()
    try:
        d.rmdir()
    except OSError:  # something is left (a final file existed, or a temporary one)
        pass
    return sorted(recovered)
