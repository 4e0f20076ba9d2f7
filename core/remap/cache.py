"""Keeping remap tables: in memory (least recently used first out) and optionally as ``.npz`` files on disk.

Tables depend only on the camera, the view and the input image size, so they are keyed by
:func:`core.remap.tables.tables_key` (a hash of the three). The ``.npz`` file (:func:`write_tables_npz`) holds
``map_x``, ``map_y`` (float32, what ``cv2.remap`` takes), ``mask`` (bool), ``scale`` (float32), ``image_size``
(W, H) and ``key``, plus ``description``: the camera, the view and the image size as JSON text. A user applies
it to their own frames with

    maps = np.load("MAPS.npz"); view = cv2.remap(frame, maps["map_x"], maps["map_y"], cv2.INTER_LINEAR)
"""

from __future__ import annotations

import io
import json
import threading
import zipfile
from collections import OrderedDict
from pathlib import Path

import numpy as np

from core.cameras.base import Camera
from core.io.atomic import atomic_write, os_reason
from core.remap.tables import NoncentralCamera, RemapError, RemapTables, describe, remap_tables, tables_key
from core.remap.views import View

#: memory the in-memory cache may hold (a 4096 x 2048 panorama's tables take 109 MB)
DEFAULT_CACHE_BYTES = 512 * 1024 * 1024
#: arrays of a tables file and their dtypes
NPZ_ARRAYS = {"map_x": np.float32, "map_y": np.float32, "mask": np.bool_, "scale": np.float32}


def write_tables_npz(path: str | Path, tables: RemapTables, description: dict | None = None) -> None:
    """Write ``tables`` to ``path`` (.npz, uncompressed) atomically: complete or absent."""
    doc = json.dumps(description or {}, sort_keys=True)

    def write(f) -> None:
        np.savez(f, map_x=tables.map_x, map_y=tables.map_y, mask=tables.mask, scale=tables.scale,
                 image_size=np.asarray(tables.image_size, np.int64), key=np.array(tables.key),
                 description=np.array(doc))

    atomic_write(path, write, binary=True)


def read_tables_npz(path: str | Path) -> tuple[RemapTables, dict]:
    """Tables and their description from a file of :func:`write_tables_npz`; RemapError naming the file and the
    missing or inconsistent array."""
    path = Path(path)
    try:
        data = path.read_bytes()
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
    except FileNotFoundError:
        raise RemapError(f"maps file {path}: not found") from None
    except OSError as exc:
        raise RemapError(f"maps file {path}: cannot be read: {os_reason(exc)}") from None
    except (ValueError, KeyError, EOFError, NotImplementedError, zipfile.BadZipFile) as exc:
        raise RemapError(f"maps file {path}: not a maps .npz file ({exc})") from None
    missing = [k for k in (*NPZ_ARRAYS, "image_size", "key") if k not in arrays]
    if missing:
        raise RemapError(f"maps file {path}: missing array {missing[0]!r}")
    shape = arrays["map_x"].shape
    for name, dtype in NPZ_ARRAYS.items():
        a = arrays[name]
        if a.shape != shape or a.ndim != 2 or a.dtype != dtype:
            raise RemapError(f"maps file {path}: {name} is {a.dtype} {a.shape}, expected {np.dtype(dtype)} like "
                             f"map_x {shape}")
    size = arrays["image_size"]
    if size.shape != (2,) or not np.all(size > 0):
        raise RemapError(f"maps file {path}: image_size must be two positive integers, got {size.tolist()}")
    try:
        description = json.loads(str(arrays.get("description", "{}")))
    except json.JSONDecodeError:
        raise RemapError(f"maps file {path}: description is not JSON") from None
    tables = RemapTables(arrays["map_x"], arrays["map_y"], arrays["mask"], arrays["scale"],
                         (int(size[0]), int(size[1])), str(arrays["key"]))
    return tables, description


def tables_description(camera: Camera | NoncentralCamera, view: View, image_size: tuple[int, int]) -> dict:
    """What tables were made from, as JSON: ``{"camera": ..., "view": ..., "image_size": [W, H]}``."""
    return {"camera": describe(camera), "view": view.to_dict(), "image_size": [int(v) for v in image_size]}


class TablesCache:
    """Remap tables by key, at most ``max_bytes`` in memory (the least recently used go first), and with
    ``folder`` also as ``<key>.npz`` files there (read back by later runs; a damaged file is made again).
    Thread-safe: an app's worker and its GUI thread may share one."""

    def __init__(self, max_bytes: int = DEFAULT_CACHE_BYTES, folder: str | Path | None = None) -> None:
        if max_bytes < 0:
            raise RemapError(f"max_bytes must be >= 0, got {max_bytes!r}")
        self.max_bytes = int(max_bytes)
        self.folder = None if folder is None else Path(folder)
        self._tables: OrderedDict[str, RemapTables] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._tables)

    def clear(self) -> None:
        with self._lock:
            self._tables.clear()

    def _remember(self, tables: RemapTables) -> None:
        with self._lock:
            self._tables[tables.key] = tables
            self._tables.move_to_end(tables.key)
            while self._tables and sum(t.nbytes for t in self._tables.values()) > self.max_bytes:
                self._tables.popitem(last=False)

    def _from_disk(self, key: str) -> RemapTables | None:
        path = self.folder / f"{key}.npz" if self.folder is not None else None
        if path is None or not path.is_file():
            return None
        try:
            tables, _ = read_tables_npz(path)
        except RemapError:
            return None
        return tables if tables.key == key else None

    def get(self, camera: Camera | NoncentralCamera, view: View, image_size: tuple[int, int]) -> RemapTables:
        """The tables of ``view`` through ``camera`` for ``image_size`` (W, H) images: kept ones when the key is
        known, else made by :func:`remap_tables` and kept."""
        key = tables_key(camera, view, image_size)
        with self._lock:
            tables = self._tables.get(key)
            if tables is not None:
                self._tables.move_to_end(key)
                self.hits += 1
                return tables
        tables = self._from_disk(key)
        if tables is None:
            self.misses += 1
            tables = remap_tables(camera, view, image_size)
            if self.folder is not None:
                try:
                    self.folder.mkdir(parents=True, exist_ok=True)
                    write_tables_npz(self.folder / f"{key}.npz", tables,
                                     tables_description(camera, view, image_size))
                except OSError as exc:
                    raise RemapError(f"maps cache folder {self.folder}: cannot be written: "
                                     f"{os_reason(exc)}") from None
        else:
            self.hits += 1
        self._remember(tables)
        return tables


_DEFAULT_CACHE = TablesCache()


def cached_remap_tables(camera: Camera | NoncentralCamera, view: View, image_size: tuple[int, int],
                        cache: TablesCache | None = None) -> RemapTables:
    """:func:`remap_tables` through ``cache`` (default: one in-memory cache of the process)."""
    return (cache or _DEFAULT_CACHE).get(camera, view, image_size)
