"""Point and line tracks: observations of scene features in the images of a project.

A track is one scene point (or 3D line) seen in several images. The observations are one table
``obs`` with rows ``[track_id, image_index, coords...]``: points (M, 4) ``[id, image, x, y]``, lines
(K, 6) ``[id, image, x0, y0, x1, y1]`` (pixels, the contract's convention). A track has at most one
observation per image. The objects are immutable: every edit returns a new object, so undo commands
keep the old one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from core.errors import InputError


class TrackError(InputError):
    """An edit that does not fit the tracks (duplicate or missing observation, bad shape)."""


@dataclass(frozen=True, eq=False)
class _TrackTable:
    obs: np.ndarray
    WIDTH: ClassVar[int] = 4

    def __post_init__(self) -> None:
        obs = np.array(self.obs, dtype=np.float64)
        if obs.size == 0:
            obs = np.zeros((0, self.WIDTH))
        if obs.ndim != 2 or obs.shape[1] != self.WIDTH:
            raise TrackError(f"{type(self).__name__} obs must be (N, {self.WIDTH}), got {obs.shape}")
        obs.setflags(write=False)
        object.__setattr__(self, "obs", obs)

    @classmethod
    def empty(cls):
        return cls(np.zeros((0, cls.WIDTH)))

    # ---- queries ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.obs)

    @property
    def track_column(self) -> np.ndarray:
        """Track id of every observation (M,) int64."""
        return self.obs[:, 0].astype(np.int64)

    @property
    def image_column(self) -> np.ndarray:
        """Image index of every observation (M,) int64."""
        return self.obs[:, 1].astype(np.int64)

    @property
    def track_ids(self) -> np.ndarray:
        """Sorted distinct track ids (T,) int64."""
        return np.unique(self.track_column)

    @property
    def n_tracks(self) -> int:
        return len(self.track_ids)

    def next_track_id(self) -> int:
        return int(self.track_column.max()) + 1 if len(self.obs) else 0

    def in_image(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Track ids (N,) and coordinates (N, WIDTH-2) of the observations in image ``i``, by id."""
        rows = self.obs[self.image_column == int(i)]
        rows = rows[np.argsort(rows[:, 0], kind="stable")]
        return rows[:, 0].astype(np.int64), rows[:, 2:].copy()

    def pair(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tracks seen in both images: ids (N,), coordinates in i (N, WIDTH-2) and in j."""
        ids_i, c_i = self.in_image(i)
        ids_j, c_j = self.in_image(j)
        ids, ki, kj = np.intersect1d(ids_i, ids_j, assume_unique=True, return_indices=True)
        return ids, c_i[ki], c_j[kj]

    def _row(self, track_id: int, image_index: int) -> int | None:
        hit = np.flatnonzero((self.track_column == int(track_id))
                             & (self.image_column == int(image_index)))
        return int(hit[0]) if len(hit) else None

    def observation(self, track_id: int, image_index: int) -> np.ndarray:
        row = self._row(track_id, image_index)
        if row is None:
            raise TrackError(f"track {track_id} has no observation in image {image_index}")
        return self.obs[row, 2:].copy()

    # ---- edits (each returns a new object) ---------------------------------------------------
    def _coords(self, coords) -> np.ndarray:
        c = np.asarray(coords, dtype=np.float64).reshape(-1)
        if c.shape != (self.WIDTH - 2,) or not np.all(np.isfinite(c)):
            raise TrackError(f"an observation needs {self.WIDTH - 2} finite numbers, got {coords!r}")
        return c

    def add(self, track_id: int, image_index: int, coords) -> "_TrackTable":
        if int(track_id) < 0 or int(image_index) < 0:
            raise TrackError(f"track id and image index must be >= 0, got {track_id}, {image_index}")
        if self._row(track_id, image_index) is not None:
            raise TrackError(f"track {track_id} already has an observation in image {image_index}")
        row = np.concatenate([[int(track_id), int(image_index)], self._coords(coords)])
        return type(self)(np.vstack([self.obs, row[None]]))

    def remove(self, track_id: int, image_index: int) -> "_TrackTable":
        row = self._row(track_id, image_index)
        if row is None:
            raise TrackError(f"track {track_id} has no observation in image {image_index}")
        return type(self)(np.delete(self.obs, row, axis=0))

    def move(self, track_id: int, image_index: int, coords) -> "_TrackTable":
        row = self._row(track_id, image_index)
        if row is None:
            raise TrackError(f"track {track_id} has no observation in image {image_index}")
        obs = self.obs.copy()
        obs[row, 2:] = self._coords(coords)
        return type(self)(obs)


class Tracks(_TrackTable):
    """Point observations (M, 4) ``[track_id, image_index, x, y]``."""

    WIDTH = 4


class LineTracks(_TrackTable):
    """Line-segment observations (K, 6) ``[track_id, image_index, x0, y0, x1, y1]``."""

    WIDTH = 6
