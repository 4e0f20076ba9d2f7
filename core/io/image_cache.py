"""A per-image cache in a project folder: what a reconstruction computes of each image alone, kept for the next run.

Three kinds of entries, each one ``.npz`` file in ``PROJECT/cache/`` (:data:`CACHE_DIR`):

* ``features``: the point features of one image (:class:`core.features.points.Features`), as
  :func:`core.features.points.detect_features` finds them inside a view field with some options;
* ``viewfield``: one image's own view-field detection (:class:`core.viewfield.detect.DetectionResult`), as
  :func:`core.viewfield.detect.detect_view_field` finds it with some options;
* ``arcs``: the great-circle arcs of one image (:class:`core.features.curved_segments.GreatCircleArcs`), as
  :func:`core.features.curved_segments.detect_great_circles` finds them through a calibrated camera with some
  options (the line stage's step 1, :mod:`core.pipeline.lines.multi_view_lines`). The arcs are rays of that camera,
  so the key holds the camera itself (model, parameters, view field) number for number (:func:`_exact`): another
  calibration is a miss. The camera-free part, the edge map, costs a tenth of the detection on fisheye2 (Canny and
  Sobel, 0.03 s of 0.19 s per image, bench/lines_cost.py) and is not kept.

An entry's name is the SHA-256 of its key (:func:`entry_key`): the kind, the SHA-256 of the image's decoded pixels
(:func:`image_digest`; a changed image gives another name), every option of the computation (a changed option
gives another name), the view field the features were detected in (the camera the arcs were found through), the OpenCV version (SIFT's results) and
:data:`CACHE_FORMAT`. The key is also stored in the entry and compared on reading, so a file renamed or mixed up is
a miss. A file that cannot be read as an entry of its kind (damaged, truncated, of another format) is ignored: the
reading says so in one warning (:attr:`ImageCache.warnings`) and the entry is computed and written again. Writes are
atomic (:func:`core.io.atomic.atomic_write`); a folder that cannot be written (read-only) gives one warning and the
run goes on without the cache. Entries of images no longer in the project stay until the folder is deleted.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import asdict, is_dataclass
from pathlib import Path

import cv2
import numpy as np

from core.cameras.base import Camera
from core.features.curved_segments import CurvedSegmentOptions, GreatCircleArcs
from core.features.points import FeatureOptions, Features
from core.io.atomic import atomic_write, os_reason
from core.viewfield.detect import DetectionResult, DetectOptions
from core.viewfield.precalibration import ViewField

#: the folder of the cache inside a project folder
CACHE_DIR = "cache"
#: the layout of the entries; a change of layout or of what an entry means changes it, so old entries are misses
CACHE_FORMAT = 1
FEATURES, VIEW_FIELD, ARCS = "features", "viewfield", "arcs"


def image_digest(image: np.ndarray) -> str:
    """SHA-256 (hex) of an image's decoded pixels (H, W[, C]) with its shape and dtype."""
    a = np.ascontiguousarray(image)
    h = hashlib.sha256(f"{a.shape}|{a.dtype.str}|".encode())
    h.update(memoryview(a).cast("B"))
    return h.hexdigest()


def _plain(value):
    """``value`` (dataclasses, tuples, numbers, strings, None) as JSON-able plain data."""
    if is_dataclass(value):
        return {k: _plain(v) for k, v in asdict(value).items()}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value)
    if isinstance(value, (np.integer, int)) and not isinstance(value, bool):
        return int(value)
    return value


def _exact(value):
    """Plain data (:func:`_plain`) with every float as its exact hexadecimal text (``float.hex``): a key part that
    is not rounded (a camera's distortion coefficients are small numbers whose every digit moves the rays)."""
    value = _plain(value)
    if isinstance(value, float):
        return value.hex()
    if isinstance(value, dict):
        return {k: _exact(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_exact(v) for v in value]
    return value


def entry_key(kind: str, digest: str, **parts) -> str:
    """The key of an entry: canonical JSON of the kind, the image digest, ``parts`` (options, view field; floats
    rounded to 1e-6 so that a value rebuilt from its parts is the same key), the OpenCV version and CACHE_FORMAT."""
    def rounded(v):
        if isinstance(v, float):
            return round(v, 6)
        if isinstance(v, list):
            return [rounded(x) for x in v]
        if isinstance(v, dict):
            return {k: rounded(x) for k, x in v.items()}
        return v

    doc = {"kind": kind, "image": digest, "format": CACHE_FORMAT, "opencv": cv2.__version__,
           **{k: rounded(_plain(v)) for k, v in parts.items()}}
    return json.dumps(doc, sort_keys=True, separators=(",", ":"))


class ImageCache:
    """The cache of one project folder (``folder / CACHE_DIR``); ``warnings`` collects what went wrong with it
    (a damaged entry, a folder that cannot be written), one sentence each; ``hits`` and ``misses`` count the
    entries asked for."""

    def __init__(self, project_folder: str | Path) -> None:
        self.folder = Path(project_folder) / CACHE_DIR
        self.warnings: list[str] = []
        self.hits = 0
        self.misses = 0
        self._writable = True

    def path(self, key: str) -> Path:
        kind = json.loads(key)["kind"]
        return self.folder / f"{kind}-{hashlib.sha256(key.encode()).hexdigest()[:40]}.npz"

    def read(self, key: str) -> dict[str, np.ndarray] | None:
        """The arrays of the entry ``key``, or None (a miss: absent, damaged (with a warning) or of another key)."""
        path = self.path(key)
        if not path.is_file():
            self.misses += 1
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {name: z[name] for name in z.files}
            stored = str(arrays.pop("key")[()])
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            self.warnings.append(f"cache entry {path} is damaged and was ignored ({type(exc).__name__}: "
                                 f"{str(exc)[:80]}); it is computed again")
            self.misses += 1
            return None
        if stored != key:
            self.misses += 1
            return None
        self.hits += 1
        return arrays

    def write(self, key: str, arrays: dict[str, np.ndarray]) -> None:
        """Store ``arrays`` as the entry ``key`` (atomically); a folder that cannot be written warns once."""
        if not self._writable:
            return
        buffer = io.BytesIO()
        np.savez(buffer, key=np.array(key), **arrays)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            atomic_write(self.path(key), lambda f: f.write(buffer.getvalue()), binary=True)
        except OSError as exc:
            self._writable = False
            self.warnings.append(f"the cache folder {self.folder} cannot be written ({os_reason(exc)}): this run "
                                 f"keeps nothing for the next one")

    def _decoded(self, key: str, decode):
        arrays = self.read(key)
        if arrays is None:
            return None
        try:
            return decode(arrays)
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            self.hits -= 1
            self.misses += 1
            self.warnings.append(f"cache entry {self.path(key)} is damaged and was ignored ({type(exc).__name__}: "
                                 f"{str(exc)[:80]}); it is computed again")
            return None

    def features(self, digest: str, view_field: ViewField, options: FeatureOptions) -> Features | None:
        """The cached features of the image of ``digest`` detected inside ``view_field`` with ``options``, or None."""
        return self._decoded(_features_key(digest, view_field, options), features_from_arrays)

    def put_features(self, digest: str, view_field: ViewField, options: FeatureOptions, features: Features) -> None:
        self.write(_features_key(digest, view_field, options), features_to_arrays(features))

    def detection(self, digest: str, options: DetectOptions) -> DetectionResult | str | None:
        """The cached own view-field detection of the image of ``digest`` with ``options``: a DetectionResult, the
        message of a detection that failed (str), or None (not cached)."""
        return self._decoded(_detection_key(digest, options), detection_from_arrays)

    def put_detection(self, digest: str, options: DetectOptions, detection: DetectionResult | str) -> None:
        self.write(_detection_key(digest, options), detection_to_arrays(detection))

    def arcs(self, digest: str, camera: Camera, options: CurvedSegmentOptions) -> GreatCircleArcs | None:
        """The cached great-circle arcs of the image of ``digest`` found through ``camera`` (its view field
        included) with ``options``, or None."""
        return self._decoded(_arcs_key(digest, camera, options), arcs_from_arrays)

    def put_arcs(self, digest: str, camera: Camera, options: CurvedSegmentOptions, arcs: GreatCircleArcs) -> None:
        self.write(_arcs_key(digest, camera, options), arcs_to_arrays(arcs))


def _features_key(digest: str, view_field: ViewField, options: FeatureOptions) -> str:
    return entry_key(FEATURES, digest, options=options, view_field=view_field)


def _detection_key(digest: str, options: DetectOptions) -> str:
    return entry_key(VIEW_FIELD, digest, options=options)


def _arcs_key(digest: str, camera: Camera, options: CurvedSegmentOptions) -> str:
    return entry_key(ARCS, digest, options=options, camera=_exact(camera.to_dict()))


def features_to_arrays(f: Features) -> dict[str, np.ndarray]:
    out = {"xy": np.asarray(f.xy, float), "descriptors": np.asarray(f.descriptors), "sizes": np.asarray(f.sizes, float),
           "detector": np.array(f.detector)}
    if f.angles is not None:
        out["angles"] = np.asarray(f.angles, float)
    return out


def features_from_arrays(a: dict[str, np.ndarray]) -> Features:
    """Features of :func:`features_to_arrays`; ValueError when the arrays do not fit together."""
    xy, desc, sizes = a["xy"], a["descriptors"], a["sizes"]
    n = len(xy)
    angles = a.get("angles")
    if xy.ndim != 2 or xy.shape[1] != 2 or desc.ndim != 2 or len(desc) != n or sizes.shape != (n,) \
            or (angles is not None and angles.shape != (n,)) or not np.all(np.isfinite(xy)):
        raise ValueError(f"features of inconsistent shapes: xy {xy.shape}, descriptors {desc.shape}, "
                         f"sizes {sizes.shape}")
    return Features(xy, desc, sizes, str(a["detector"][()]), angles)


def _view_field_row(vf: ViewField) -> np.ndarray:
    inner = vf.inner
    return np.array([*vf.center, *vf.semi_axes, vf.angle_deg,
                     *((np.nan,) * 5 if inner is None else (*inner.center, *inner.semi_axes, inner.angle_deg))], float)


def _view_field_of_row(row: np.ndarray) -> ViewField:
    if row.shape != (10,):
        raise ValueError(f"a view field row has 10 numbers, got shape {row.shape}")
    inner = None if np.isnan(row[5]) else ViewField((row[5], row[6]), (row[7], row[8]), float(row[9]))
    return ViewField((row[0], row[1]), (row[2], row[3]), float(row[4]), inner)


def detection_to_arrays(det: DetectionResult | str) -> dict[str, np.ndarray]:
    if isinstance(det, str):
        return {"failed": np.array(det)}
    return {"view_field": _view_field_row(det.view_field), "boundary_points": np.asarray(det.boundary_points, float),
            "numbers": np.array([det.inlier_fraction, det.coverage, det.rms_px, det.confidence], float),
            "method": np.array(det.method), "messages": np.array(list(det.messages), dtype=str),
            "candidates": np.array([_view_field_row(c) for c in det.candidates], float).reshape(-1, 10)}


def detection_from_arrays(a: dict[str, np.ndarray]) -> DetectionResult | str:
    """The DetectionResult (or failure message) of :func:`detection_to_arrays`; ValueError when it does not fit."""
    if "failed" in a:
        return str(a["failed"][()])
    points, numbers = a["boundary_points"], a["numbers"]
    if points.ndim != 2 or points.shape[1] != 2 or numbers.shape != (4,):
        raise ValueError(f"a detection of inconsistent shapes: boundary points {points.shape}, numbers "
                         f"{numbers.shape}")
    inlier_fraction, coverage, rms, confidence = (float(v) for v in numbers)
    return DetectionResult(_view_field_of_row(a["view_field"]), points, inlier_fraction, coverage, rms, confidence,
                           str(a["method"][()]), tuple(str(m) for m in a["messages"]),
                           tuple(_view_field_of_row(r) for r in a["candidates"]))


def arcs_to_arrays(arcs: GreatCircleArcs) -> dict[str, np.ndarray]:
    """The K arcs as arrays: their (K, 3) and (K,) fields, the pixels of all (P, 2) and each arc's count (K,)."""
    return {"normals": np.asarray(arcs.normals, float).reshape(-1, 3),
            "first_rays": np.asarray(arcs.first_rays, float).reshape(-1, 3),
            "last_rays": np.asarray(arcs.last_rays, float).reshape(-1, 3),
            "spans_deg": np.stack([np.asarray(arcs.arc_deg, float), np.asarray(arcs.covered_deg, float),
                                   np.asarray(arcs.rms_deg, float)], axis=1).reshape(-1, 3),
            "pixels": (np.concatenate(arcs.pixels) if len(arcs.pixels) else np.zeros((0, 2))).astype(float),
            "pixel_counts": np.array([len(p) for p in arcs.pixels], np.int64)}


def arcs_from_arrays(a: dict[str, np.ndarray]) -> GreatCircleArcs:
    """The GreatCircleArcs of :func:`arcs_to_arrays`; ValueError when the arrays do not fit together (shapes, counts
    that do not add up to the pixels, rays that are not finite unit vectors)."""
    normals, first, last, spans, pixels, counts = (a[k] for k in ("normals", "first_rays", "last_rays", "spans_deg",
                                                                 "pixels", "pixel_counts"))
    k = len(normals)
    rays = np.concatenate([normals, first, last]) if k else np.zeros((0, 3))
    if any(v.shape != (k, 3) for v in (normals, first, last, spans)) or counts.shape != (k,) \
            or pixels.ndim != 2 or pixels.shape[1] != 2 or int(counts.sum()) != len(pixels) or np.any(counts < 2) \
            or not np.all(np.isfinite(pixels)) or not np.allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-9):
        raise ValueError(f"arcs of inconsistent shapes or values: normals {normals.shape}, spans {spans.shape}, "
                         f"pixels {pixels.shape}, counts {counts.shape} adding up to {int(counts.sum())}")
    return GreatCircleArcs(normals, first, last, spans[:, 0], spans[:, 1], spans[:, 2],
                           np.split(pixels, np.cumsum(counts)[:-1]) if k else [])
