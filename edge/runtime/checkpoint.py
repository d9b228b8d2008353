"""Lifelong checkpoints: occupancy, value map, object memory and the goal queue, so a restart never
throws away the map.

One file, ``lifelong.ckpt``: an uncompressed-zip ``.npz`` of plain arrays (loaded with
``allow_pickle=False``) plus a JSON header stored as bytes. The header carries the format name,
a version, a sequence number, when it was taken, each section's JSON meta and a SHA-256 over the
header and every array (name, dtype, shape, bytes). No pickle, nothing that executes on load.

Writes are atomic: temporary file in the same folder, fsync, the current file renamed to
``lifelong.prev.ckpt``, the temporary renamed into place, fsync of the folder. A kill at any
moment leaves the last complete checkpoint (as the current or the previous file) and perhaps a
stray temporary, which is never read and is removed at the next start. A corrupt or incompatible
file is moved aside (``*.corrupt-<time>``, ``*.incompatible-<time>``) with a one-line message
naming why, and the previous file (or an empty map) is used.

Nothing good is ever overwritten with less:
- a checkpoint that cannot be *read* (permission denied, a directory in its place, an I/O error)
  is a start-up error (``CheckpointStorageError``, exit 6) raised before anything is written;
  restarting cannot lose the map, and the operator fixes the file or asks for ``--fresh-map``;
- a save whose map has fewer explored cells than the map loaded at start is refused
  (``CheckpointRefused``): the runtime never shrinks the lifelong map by itself;
- a current file that holds an empty map is replaced, never rotated, so ``lifelong.prev.ckpt``
  is never a checkpoint of an empty map while it held a real one;
- ``fresh=True`` (``edge run --fresh-map``) moves both files aside (``*.fresh-<time>``) first.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import io
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.config.paths import expand_home
from edge.runtime.errors import CheckpointStorageError

FORMAT = "anygoal-edge/lifelong-checkpoint"
VERSION = 1
CURRENT = "lifelong.ckpt"
PREVIOUS = "lifelong.prev.ckpt"
HEADER_KEY = "__header__"

Sections = dict[str, tuple[dict, dict[str, np.ndarray]]]

log = logging.getLogger("edge.runtime.checkpoint")


class CheckpointCorrupt(ValueError):
    pass


class CheckpointIncompatible(ValueError):
    pass


class CheckpointRefused(RuntimeError):
    """A save that would hold less than the checkpoint loaded at start (nothing was written)."""


def explored_cells(sections: Sections) -> int:
    """Explored cells of a checkpoint's map: the measure of how much a lifelong map holds (it
    only grows while the robot runs; finished goals and forgotten objects may shrink the rest)."""
    arrays = sections.get("map", ({}, {}))[1]
    explored = arrays.get("occupancy.explored")
    return 0 if explored is None else int(np.count_nonzero(explored))


@dataclass(frozen=True)
class Checkpoint:
    header: dict
    sections: Sections
    path: Path

    @property
    def seq(self) -> int:
        return int(self.header["seq"])


def _digest(header: dict, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({k: v for k, v in header.items() if k != "sha256"}, sort_keys=True).encode())
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(f"{key}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def encode(sections: Sections, seq: int, extra: dict | None = None) -> bytes:
    arrays: dict[str, np.ndarray] = {}
    metas = {}
    for name, (meta, arrs) in sections.items():
        if "/" in name:
            raise ValueError(f"checkpoint section name {name!r} must not contain '/'")
        metas[name] = meta
        for key, a in arrs.items():
            a = np.asarray(a)
            if a.dtype.hasobject:
                raise ValueError(
                    f"checkpoint array {name}/{key} has dtype object; only plain arrays are stored"
                )
            arrays[f"{name}/{key}"] = a
    header = {
        "format": FORMAT,
        "version": VERSION,
        "seq": int(seq),
        "saved_at": time.time(),
        "sections": metas,
        **(extra or {}),
    }
    header["sha256"] = _digest(header, arrays)
    buf = io.BytesIO()
    head = np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8)
    np.savez(buf, **{HEADER_KEY: head}, **arrays)
    return buf.getvalue()


def decode(data: bytes, path: Path) -> Checkpoint:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # a truncated or damaged zip surfaces as several exception types
        raise CheckpointCorrupt(f"unreadable ({type(exc).__name__}: {exc})") from None
    head = arrays.pop(HEADER_KEY, None)
    if head is None:
        raise CheckpointCorrupt("no header")
    try:
        header = json.loads(head.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointCorrupt(f"header is not JSON ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise CheckpointIncompatible(f"not an AnyGoal Edge checkpoint (format {header.get('format')!r})")
    if header.get("version") != VERSION:
        raise CheckpointIncompatible(f"format version {header.get('version')!r}, this build reads {VERSION}")
    if header.get("sha256") != _digest(header, arrays):
        raise CheckpointCorrupt("checksum mismatch")
    sections: Sections = {name: (meta, {}) for name, meta in header["sections"].items()}
    for key, a in arrays.items():
        name, _, sub = key.partition("/")
        if name not in sections:
            raise CheckpointCorrupt(f"array {key!r} belongs to no section")
        sections[name][1][sub] = a
    return Checkpoint(header, sections, path)


class Checkpointer:
    """Owns one checkpoint folder (an exclusive lock: two runtimes never share one). ``fresh``:
    the operator asked for an empty map; ``load`` moves the old files aside instead of reading."""

    def __init__(self, directory: str | Path, fresh: bool = False):
        try:
            self.dir = expand_home(directory, "checkpoint dir")
        except ValueError as exc:
            raise CheckpointStorageError(str(exc)) from None
        self.fresh = fresh
        self.loaded_cells = 0  # explored cells of the map loaded at start: no save may hold fewer
        self._current_cells: int | None = None  # of the current file, once known
        self.seq = 0
        self.saves = 0
        self.last_saved_at: float | None = None
        self.last_duration_s: float | None = None
        self._lock_fd: int | None = None

    @property
    def current(self) -> Path:
        return self.dir / CURRENT

    @property
    def previous(self) -> Path:
        return self.dir / PREVIOUS

    def prepare(self) -> None:
        """Create and lock the folder, remove stray temporaries; CheckpointStorageError if unusable."""
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.dir / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise CheckpointStorageError(
                f"checkpoint dir {str(self.dir)!r} is not usable: {exc.strerror or exc}"
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise CheckpointStorageError(
                f"checkpoint dir {str(self.dir)!r} is in use by another edge run (lock held)"
            ) from None
        self._lock_fd = fd
        if not os.access(self.dir, os.W_OK):
            raise CheckpointStorageError(f"checkpoint dir {str(self.dir)!r} is not writable")
        for stray in self.dir.glob(f".{CURRENT}.*.tmp"):
            with contextlib.suppress(OSError):
                stray.unlink()

    @property
    def locked(self) -> bool:
        """This process owns the folder (``prepare`` succeeded and ``release`` was not called)."""
        return self._lock_fd is not None

    def release(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def save(self, sections: Sections, extra: dict | None = None) -> Path:
        t0 = time.perf_counter()
        cells = explored_cells(sections)
        if cells < self.loaded_cells:
            raise CheckpointRefused(
                f"not saved: the map to save has {cells} explored cells, the one loaded at start "
                f"{self.loaded_cells} (the lifelong map never shrinks; --fresh-map starts a new one)"
            )
        rotate = self.current.exists() and self._cells_on_disk() > 0
        self.seq += 1
        data = encode(sections, self.seq, {**(extra or {}), "explored_cells": cells})
        tmp = self.dir / f".{CURRENT}.{os.getpid()}.tmp"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        finally:
            os.close(fd)
        if rotate:  # an empty current map is replaced, never kept as the previous checkpoint
            os.replace(self.current, self.previous)
        os.replace(tmp, self.current)
        self._current_cells = cells
        dfd = os.open(self.dir, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
        self.saves += 1
        self.last_saved_at = time.time()
        self.last_duration_s = time.perf_counter() - t0
        return self.current

    def _cells_on_disk(self) -> int:
        """Explored cells of the current file (read once: later saves keep the count)."""
        if self._current_cells is None:
            try:
                ck = decode(self.current.read_bytes(), self.current)
            except (OSError, ValueError):
                return 1  # unknown content is kept as the previous file, as before
            self._current_cells = int(ck.header.get("explored_cells", explored_cells(ck.sections)))
        return self._current_cells

    def set_aside(self) -> list[Path]:
        """``--fresh-map``: move both checkpoint files aside with a timestamp; the map starts empty."""
        moved = []
        for path in (self.current, self.previous):
            if path.exists() or path.is_symlink():
                aside = path.with_name(f"{path.name}.fresh-{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}")
                os.replace(path, aside)
                moved.append(aside)
                log.warning("--fresh-map: %s moved aside to %s", path.name, aside.name)
        self._current_cells = None
        return moved

    def peek(self) -> Checkpoint | None:
        """Read-only: the newest checkpoint that verifies (for tools watching a running runtime)."""
        for path in (self.current, self.previous):
            try:
                return decode(path.read_bytes(), path)
            except (OSError, ValueError):
                continue
        return None

    def load(self) -> Checkpoint | None:
        """The newest checkpoint that verifies, or None; damaged files are moved aside. Only the
        owner of the folder (after ``prepare``) should call this. A file that exists but cannot be
        read raises CheckpointStorageError (exit 6) before anything is written or moved."""
        if self.fresh:
            self.set_aside()
            return None
        for path in (self.current, self.previous):
            if path.is_dir() or (path.exists() and not os.access(path, os.R_OK)):
                raise _unreadable(path, None)
        moved = []
        for path in (self.current, self.previous):
            try:
                data = path.read_bytes()
            except FileNotFoundError:
                continue
            except OSError as exc:
                raise _unreadable(path, exc) from None
            try:
                ck = decode(data, path)
            except CheckpointCorrupt as exc:
                moved.append(self.quarantine(path, "corrupt", str(exc)))
                continue
            except CheckpointIncompatible as exc:
                moved.append(self.quarantine(path, "incompatible", str(exc)))
                continue
            self.seq = max(self.seq, ck.seq)
            self.loaded_cells = explored_cells(ck.sections)
            if path == self.current:
                self._current_cells = self.loaded_cells
            if path == self.previous:
                log.warning("restored the previous checkpoint %s (seq %d)", path, ck.seq)
            return ck
        if moved:
            log.error("no usable checkpoint in %s: starting fresh", self.dir)
        return None

    def quarantine(self, path: Path, kind: str, reason: str) -> Path:
        aside = path.with_name(f"{path.name}.{kind}-{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}")
        os.replace(path, aside)
        if path == self.current:
            self._current_cells = None
        log.error("checkpoint %s is %s (%s); moved aside to %s", path, kind, reason, aside.name)
        return aside


def _unreadable(path: Path, exc: OSError | None) -> CheckpointStorageError:
    if path.is_dir():
        why = "is a directory"
    elif exc is not None:
        why = f"cannot be read ({exc.strerror or exc})"
    else:
        why = "cannot be read (permission denied)"
    return CheckpointStorageError(
        f"checkpoint {str(path)!r} {why}: nothing was written; fix it or move it aside to keep the "
        "map, or start with --fresh-map to set it aside and begin an empty one"
    )
