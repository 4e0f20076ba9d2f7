"""Point features inside the view field, and tentative matching with a score per match.

SIFT (default) or ORB keypoints are detected only inside the view-field ellipse (shrunk by a margin)
and outside an optional user mask; matches pass Lowe's ratio test and a mutual (cross) check. Each
match gets a score in (0, 1], higher is better (1 - ratio), which PROSAC uses to order the samples.
Options for weak, vignetted fish-eye images: CLAHE contrast normalisation before detection, a low
SIFT contrast threshold, RootSIFT descriptors (Arandjelović & Zisserman 2012: L1-normalise, square
root; L2 distances then compare Hellinger kernels). AKAZE is not in this OpenCV build; SIFT and ORB are.
Measured choices: docs/matching.md.

Detection scale: SIFT's cost and memory grow with the pixel count (a 12000x9000 image needs over
17 GB at full resolution), while a view field of radius ~600 px already holds as many distinct
features as the matcher keeps. So when the view-field radius r_max exceeds
``FeatureOptions.detection_radius_px`` (default 600) the image is cropped to the view field's bounding
box (offset o) and reduced (area averaging, f = detection_radius_px / r_max for both axes, up to the
rounding of the copy's size) before the grey conversion, and detection runs on the copy; keypoints
come back in full-resolution pixels, x = (x_f + 0.5) / f - 0.5 + o (pixel centres at integers, the
CLI convention), sizes in full-resolution pixels too. Their precision is that of the detection scale
(a few tenths of a detection pixel, i.e. that divided by f in full-resolution pixels); no refinement
at full resolution is made (measured in docs/matching.md). Two 12000x9000 images are then read and
matched at a peak of about 1.1 GB; images with r_max <= 600 px are detected as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from core.errors import InputError
from core.viewfield.precalibration import ViewField

DETECTORS = ("sift", "orb")


@dataclass(frozen=True)
class FeatureOptions:
    """Detection and matching options (validated)."""

    detector: str = "sift"
    max_features: int = 8000
    ratio: float = 0.8
    mutual: bool = True
    margin_px: float = 4.0  # keep keypoints this far inside the view-field boundary
    contrast_threshold: float = 0.02  # SIFT; lower than OpenCV's 0.04 for dim fish-eye periphery
    edge_threshold: float = 10.0  # SIFT; OpenCV's default
    octave_layers: int = 3  # SIFT; OpenCV's default
    clahe_clip: float = 0.0  # CLAHE clip limit before detection (0: off)
    clahe_tiles: int = 8
    root_sift: bool = False
    twin_px: float = 1.0  # keypoints closer than this are one place (SIFT: one per orientation); 0: off
    #: detect on a copy reduced so the view-field radius is at most this many pixels (0: full resolution);
    #: margin_px then counts pixels of that copy
    detection_radius_px: float = 600.0

    def __post_init__(self) -> None:
        if self.detector not in DETECTORS:
            raise InputError(f"unknown feature detector {self.detector!r}; choose one of {DETECTORS}")
        if not 0.0 < self.ratio <= 1.0:
            raise InputError(f"ratio test threshold must be in (0, 1], got {self.ratio}")
        if self.max_features < 8:
            raise InputError(f"max_features must be at least 8, got {self.max_features}")
        if self.margin_px < 0:
            raise InputError(f"margin_px must be >= 0, got {self.margin_px}")
        if not 0.0 < self.contrast_threshold < 1.0:
            raise InputError(f"contrast_threshold must be in (0, 1), got {self.contrast_threshold}")
        if self.edge_threshold <= 1.0:
            raise InputError(f"edge_threshold must be > 1, got {self.edge_threshold}")
        if not 1 <= self.octave_layers <= 8:
            raise InputError(f"octave_layers must be in 1..8, got {self.octave_layers}")
        if self.clahe_clip < 0:
            raise InputError(f"clahe_clip must be >= 0 (0 = off), got {self.clahe_clip}")
        if not 1 <= self.clahe_tiles <= 64:
            raise InputError(f"clahe_tiles must be in 1..64, got {self.clahe_tiles}")
        if self.twin_px < 0:
            raise InputError(f"twin_px must be >= 0 (0 = off), got {self.twin_px}")
        if not (self.detection_radius_px == 0 or 64.0 <= self.detection_radius_px <= 100_000.0):
            raise InputError(f"detection_radius_px must be 0 (full resolution) or in [64, 100000], "
                             f"got {self.detection_radius_px}")
        if self.root_sift and self.detector != "sift":
            raise InputError("root_sift applies to SIFT descriptors only")


@dataclass
class Features:
    """Keypoints (N, 2) in pixels, descriptors (N, D), sizes (N,) in pixels, the detector name, and
    the keypoint orientations (N,) in OpenCV's degrees (None when unknown)."""

    xy: np.ndarray
    descriptors: np.ndarray
    sizes: np.ndarray
    detector: str
    angles: np.ndarray | None = None


@dataclass
class Matches:
    """Tentative matches: pixel pairs (M, 4) [x1, y1, x2, y2] and scores (M,) in (0, 1]."""

    xy: np.ndarray
    scores: np.ndarray
    index1: np.ndarray
    index2: np.ndarray


def to_gray8(image: np.ndarray) -> np.ndarray:
    """Any image (grey, BGR, BGRA; uint8, uint16 or float) -> uint8 grey."""
    img = np.asarray(image)
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        if img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        elif img.shape[2] == 1:
            img = img[:, :, 0]
        else:
            raise InputError(f"image has {img.shape[2]} channels; expected 1, 3 or 4")
    if img.ndim != 2:
        raise InputError(f"image must be 2-D or 3-D, got shape {img.shape}")
    if img.dtype == np.uint8:
        return img
    f = img.astype(np.float64)
    lo, hi = np.percentile(f, [0.5, 99.5]) if f.size else (0.0, 1.0)
    if not np.isfinite(lo) or not np.isfinite(hi) or hi <= lo:
        hi = lo + 1.0
    return np.clip((f - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)


def view_field_mask(shape: tuple[int, int], view_field: ViewField, margin_px: float = 0.0,
                    exclude: np.ndarray | None = None) -> np.ndarray:
    """uint8 mask (H, W): 255 inside the view field shrunk by ``margin_px`` (outside its inner ellipse grown by
    ``margin_px``, :meth:`ViewField.contains`) and outside ``exclude``."""
    h, w = shape
    A = view_field.A
    dx = np.arange(w, dtype=np.float32) - np.float32(view_field.center[0])
    dy = np.arange(h, dtype=np.float32)[:, None] - np.float32(view_field.center[1])
    u0, u1 = A[0, 0] * dx + A[0, 1] * dy, A[1, 0] * dx + A[1, 1] * dy  # eq. (4), (H, W) each
    inside = u0 * u0 + u1 * u1 <= max(view_field.r_max - margin_px, 0.0) ** 2
    if view_field.inner is not None:  # and outside the inner ellipse grown by the margin (ViewField.contains)
        grid = np.stack(np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float)), axis=-1).reshape(-1, 2)
        inside &= ~view_field.in_inner(grid, margin_px).reshape(h, w)
    if exclude is not None:
        if exclude.shape != (h, w):
            raise InputError(f"mask shape {exclude.shape} differs from the image shape {(h, w)}")
        inside &= ~exclude.astype(bool)
    return inside.astype(np.uint8) * 255


def create_detector(options: FeatureOptions):
    """The OpenCV detector/descriptor of ``options``."""
    if options.detector == "sift":
        return cv2.SIFT_create(nfeatures=options.max_features, nOctaveLayers=options.octave_layers,
                               contrastThreshold=options.contrast_threshold,
                               edgeThreshold=options.edge_threshold)
    return cv2.ORB_create(nfeatures=options.max_features)


def preprocess_gray(gray: np.ndarray, options: FeatureOptions) -> np.ndarray:
    """uint8 grey (H, W) -> the image detection runs on (CLAHE when ``clahe_clip`` > 0)."""
    if options.clahe_clip <= 0:
        return gray
    tiles = (options.clahe_tiles, options.clahe_tiles)
    return cv2.createCLAHE(clipLimit=options.clahe_clip, tileGridSize=tiles).apply(gray)


def postprocess_descriptors(desc: np.ndarray, options: FeatureOptions) -> np.ndarray:
    """RootSIFT when ``root_sift``: sqrt of the L1-normalised descriptor (N, 128) float32."""
    if not options.root_sift or len(desc) == 0:
        return desc
    d = np.maximum(desc.astype(np.float32), 0.0)
    d /= np.maximum(d.sum(axis=1, keepdims=True), 1e-12)
    return np.sqrt(d)


#: OpenCV's SIFT reports keypoints SIFT_SHIFT_PX too far right and down (its first octave doubles the
#: image with pixel centres at 2x + 0.5 and halves the result): measured +0.25 px on isolated blobs
#: (tests/core/features/test_points.py); negligible at full resolution, 1.2 px after a 5x reduction.
SIFT_SHIFT_PX = 0.25


def keypoint_pixels(keypoints, options: FeatureOptions) -> np.ndarray:
    """(N, 2) pixel centres of OpenCV keypoints (SIFT's shift removed)."""
    xy = np.array([k.pt for k in keypoints], dtype=float).reshape(-1, 2)
    return xy - SIFT_SHIFT_PX if options.detector == "sift" else xy


def detection_scale(view_field: ViewField, options: FeatureOptions) -> float:
    """The factor f <= 1 from full-resolution pixels to the pixels detection runs on (module docstring)."""
    if options.detection_radius_px <= 0 or view_field.r_max <= options.detection_radius_px:
        return 1.0
    return options.detection_radius_px / view_field.r_max


def reduce_for_detection(image: np.ndarray, view_field: ViewField, options: FeatureOptions
                         ) -> tuple[np.ndarray, ViewField, np.ndarray, np.ndarray]:
    """(uint8 grey copy (h, w), its view field, offset (2,), scale (2,)): a detection pixel p_f is the
    full-resolution pixel (p_f + 0.5) / scale - 0.5 + offset. When reducing, the image is first cropped
    to the view field's bounding box (``offset``) and reduced before the grey conversion, so no
    full-size temporary is made; otherwise offset 0, scale 1."""
    f = detection_scale(view_field, options)
    img = np.asarray(image)
    if img.ndim < 2:
        raise InputError(f"image must be 2-D or 3-D, got shape {img.shape}")
    if f >= 1.0:
        return to_gray8(img), view_field, np.zeros(2), np.ones(2)
    h, w = img.shape[:2]
    box = view_field.boundary(720)
    pad = 2.0 * (options.margin_px + 2.0) / f  # a few detection pixels around the ellipse
    x0, y0 = (max(0, int(math.floor(v - pad))) for v in box.min(axis=0))
    x1, y1 = min(w, int(math.ceil(box[:, 0].max() + pad)) + 1), min(h, int(math.ceil(box[:, 1].max() + pad)) + 1)
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise InputError(f"the view field {view_field} lies outside the {w}x{h} image")
    img = img[y0:y1, x0:x1]
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    if img.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        img = img.astype(np.float32)
    cw, ch = x1 - x0, y1 - y0
    ws, hs = max(2, round(cw * f)), max(2, round(ch * f))
    small = cv2.resize(img, (ws, hs), interpolation=cv2.INTER_AREA)
    if img.ndim == 3 and small.ndim == 2:  # cv2 drops a single channel axis
        small = small[:, :, None]
    offset, scale = np.array([x0, y0], float), np.array([ws / cw, hs / ch])
    cx, cy = (np.asarray(view_field.center, float) - offset + 0.5) * scale - 0.5
    a, b = view_field.semi_axes
    inner = view_field.inner
    if inner is not None:  # the inner ellipse maps as the outer one does
        icx, icy = (np.asarray(inner.center, float) - offset + 0.5) * scale - 0.5
        inner = ViewField((float(icx), float(icy)), (inner.semi_axes[0] * f, inner.semi_axes[1] * f), inner.angle_deg)
    vf = ViewField((float(cx), float(cy)), (a * f, b * f), view_field.angle_deg, inner)
    return to_gray8(small), vf, offset, scale


def detect_features(image: np.ndarray, view_field: ViewField,
                    options: FeatureOptions = FeatureOptions(),
                    exclude: np.ndarray | None = None) -> Features:
    """Detect keypoints inside the view field (and outside ``exclude``, a full-resolution (H, W)
    mask); xy (N, 2) and sizes in full-resolution pixels. Images whose view-field radius exceeds
    ``options.detection_radius_px`` are detected on a reduced copy (see the module docstring)."""
    gray, vf, offset, scale = reduce_for_detection(image, view_field, options)
    reduced = bool(np.any(scale != 1.0))
    if exclude is not None and reduced:
        exclude = np.asarray(exclude)
        if exclude.shape != np.asarray(image).shape[:2]:
            raise InputError(f"mask shape {exclude.shape} differs from the image shape "
                             f"{np.asarray(image).shape[:2]}")
        x0, y0 = offset.astype(int)
        crop = exclude[y0:y0 + round(gray.shape[0] / scale[1]), x0:x0 + round(gray.shape[1] / scale[0])]
        exclude = cv2.resize(crop.astype(np.uint8), gray.shape[::-1], interpolation=cv2.INTER_AREA) > 0
    mask = view_field_mask(gray.shape, vf, options.margin_px, exclude)
    det = create_detector(options)
    kps, desc = det.detectAndCompute(preprocess_gray(gray, options), mask)
    if desc is None or len(kps) == 0:
        dim = 128 if options.detector == "sift" else 32
        dtype = np.float32 if options.detector == "sift" else np.uint8
        return Features(np.zeros((0, 2)), np.zeros((0, dim), dtype), np.zeros(0), options.detector, np.zeros(0))
    xy = keypoint_pixels(kps, options)
    sizes = np.array([k.size for k in kps], dtype=float)
    angles = np.array([k.angle for k in kps], dtype=float)
    if reduced:
        xy = (xy + 0.5) / scale - 0.5 + offset
        sizes = sizes / math.sqrt(scale[0] * scale[1])
    return Features(xy, postprocess_descriptors(desc, options), sizes, options.detector, angles)


#: the (n1, n2) entries of one block of rows of the descriptor distance matrix that :func:`nearest_descriptors`
#: holds at once (2 MB of float32): the block stays in the processor's cache while its row minima and column
#: minima are taken; the tentative matching of the 105 fisheye2 pairs takes 0.72-0.83 of the CPU time of the whole
#: matrix at once (bench/matching.py --nearest; 2^16-2^17 entries are slower again)
MAX_DISTANCE_BLOCK = 1 << 19


class _SquaredL2:
    """Squared L2 distances of float descriptors to the fixed descriptors ``d2`` (n2, D), one matrix product per
    block of rows, |a|² + |b|² - 2 a·b (to about 1e-6 of |a|²), with -2 b and |b|² computed once."""

    def __init__(self, d2: np.ndarray):
        b = d2.astype(np.float32, copy=False)
        self.minus_2b_t = (-2.0 * b).T
        self.b_norms = np.einsum("ij,ij->i", b, b)

    def __call__(self, d1: np.ndarray) -> np.ndarray:
        a = d1.astype(np.float32, copy=False)
        sq = a @ self.minus_2b_t  # in place from here: one (n1, n2) array
        sq += np.einsum("ij,ij->i", a, a)[:, None]
        sq += self.b_norms[None, :]
        return np.maximum(sq, 0.0, out=sq)


def descriptor_distance_matrix(d1: np.ndarray, d2: np.ndarray, detector: str, squared: bool = False) -> np.ndarray:
    """(n1, n2) float32 distances between the descriptors d1 (n1, D) and d2 (n2, D): L2 (SIFT, float
    descriptors; its square with ``squared``, one matrix product |a|² + |b|² - 2 a·b, to about 1e-6 of |a|²) or
    Hamming (ORB, packed uint8 bits; exact integers, ``squared`` not applied)."""
    if detector == "sift":
        sq = _SquaredL2(d2)(d1)
        return sq if squared else np.sqrt(sq, out=sq)
    a = np.unpackbits(d1.astype(np.uint8), axis=1).astype(np.float32)
    b = np.unpackbits(d2.astype(np.uint8), axis=1).astype(np.float32)
    return a.sum(axis=1)[:, None] + b.sum(axis=1)[None, :] - 2.0 * (a @ b.T)


def _exact_distances(d1: np.ndarray, d2: np.ndarray, detector: str) -> np.ndarray:
    """Distances (...) of the descriptors d1 (..., D) and d2 (..., D) (broadcast) computed on their differences (L2
    in float64, or Hamming): the ranking of a few candidates without the matrix product's cancellation."""
    if detector == "sift":
        diff = d1.astype(np.float64, copy=False) - d2.astype(np.float64, copy=False)
        return np.sqrt(np.einsum("...j,...j->...", diff, diff))
    return np.unpackbits(np.bitwise_xor(d1.astype(np.uint8), d2.astype(np.uint8)), axis=-1).sum(axis=-1).astype(float)


def nearest_descriptors(f1: Features, f2: Features, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``k`` nearest descriptors of f2 of each descriptor of f1, and the nearest of f1 of each of f2.

    Returns (nn (n1, k) indices into f2, nearest first; their distances (n1, k); back (n2,) the index into f1
    of each f2 descriptor's nearest). The candidates come from blocks of rows of the distance matrix
    (:func:`descriptor_distance_matrix`, MAX_DISTANCE_BLOCK entries at once, each block's minima taken while it is
    in the cache); the k of a row are then ordered by their exact distances (:func:`_exact_distances`), as a
    brute-force matcher orders them. Needs 1 <= k <= n2."""
    n1, n2 = len(f1.xy), len(f2.xy)
    if not 1 <= k <= n2:
        raise InputError(f"k must lie in [1, {n2}] (the features of image 2), got {k}")
    nn = np.empty((n1, k), np.int64)
    back_d = np.full(n2, np.inf, np.float32)
    back = np.zeros(n2, np.int64)
    block = max(1, MAX_DISTANCE_BLOCK // max(n2, 1))
    if f1.detector == "sift":
        distances_to_f2 = _SquaredL2(f2.descriptors)
    else:
        def distances_to_f2(d1):
            return descriptor_distance_matrix(d1, f2.descriptors, f1.detector)
    for r0 in range(0, n1, block):
        sq = distances_to_f2(f1.descriptors[r0:r0 + block])
        rows = np.arange(len(sq))
        # the nearest row of each column: its minimum over the block's rows is a contiguous reduction, the row
        # index (a strided argmin, a copy of the block) is looked for only in the columns the block brings closer
        closer = np.flatnonzero(np.min(sq, axis=0) < back_d)
        if len(closer):
            best_i = np.argmin(sq[:, closer], axis=0)
            back_d[closer], back[closer] = sq[best_i, closer], best_i + r0
        for c in range(k):    # k passes of a row minimum: far cheaper than a partition of each row
            j = np.argmin(sq, axis=1)
            nn[r0 + rows, c] = j
            sq[rows, j] = np.inf
    d2 = f2.descriptors.astype(np.float64) if f1.detector == "sift" else f2.descriptors   # one (n2, D) copy
    dist = _exact_distances(f1.descriptors[:, None, :], d2[nn], f1.detector)
    order = np.argsort(dist, axis=1, kind="stable")
    return np.take_along_axis(nn, order, axis=1), np.take_along_axis(dist, order, axis=1), back


def match_features(f1: Features, f2: Features, options: FeatureOptions = FeatureOptions()) -> Matches:
    """Ratio test (Lowe) + mutual check; score = 1 - d1/d2 (higher is better).

    With ``twin_px`` > 0 the second neighbour is the nearest descriptor *at another place* than the
    first (more than ``twin_px`` away: SIFT puts one keypoint per dominant orientation at the same
    place, and such a twin would fail every ratio test), and the mutual check accepts a twin. The
    neighbours are those of :func:`nearest_descriptors` (brute force over every descriptor pair).
    """
    empty = Matches(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int), np.zeros(0, int))
    if len(f1.xy) < 2 or len(f2.xy) < 2:
        return empty
    k = 2 if options.twin_px <= 0 else min(4, len(f2.xy))
    nn, dist, back_of = nearest_descriptors(f1, f2, k)
    q = np.arange(len(f1.xy))
    t, d1 = nn[:, 0], dist[:, 0]
    if options.twin_px > 0:
        # the first neighbour that is not a twin of the best; none among k: no ratio test possible
        sep = np.sum((f2.xy[nn[:, 1:]] - f2.xy[t][:, None, :]) ** 2, axis=2) > options.twin_px ** 2
        first_other = np.argmax(sep, axis=1)
        d2 = np.where(sep.any(axis=1), dist[np.arange(len(t)), 1 + first_other], 0.0)
    else:
        d2 = dist[:, 1]
    ratio = np.where(d2 > 0, d1 / np.maximum(d2, 1e-12), 1.0)
    keep = ratio < options.ratio
    if options.mutual:
        # the best match in image 1 of the feature of image 2 that a match points at is that match's feature
        back = back_of[t]
        same = back == q
        if options.twin_px > 0:
            same |= np.sum((f1.xy[back] - f1.xy[q]) ** 2, axis=1) <= options.twin_px ** 2
        keep &= same
    q, t, ratio = q[keep], t[keep], ratio[keep]
    scores = np.clip(1.0 - ratio, 1e-6, 1.0)
    order = np.argsort(-scores, kind="stable")
    q, t, scores = q[order], t[order], scores[order]
    if options.twin_px > 0:  # one match per pair of places (twins of a match are dropped)
        keep = _one_match_per_place(f1.xy[q], f2.xy[t], options.twin_px)
        q, t, scores = q[keep], t[keep], scores[keep]
    xy = np.concatenate([f1.xy[q], f2.xy[t]], axis=1)
    return Matches(xy, scores, q, t)


def _one_match_per_place(pts1: np.ndarray, pts2: np.ndarray, cell_px: float) -> np.ndarray:
    """Indices (best first) keeping the first match per image-1 cell and per image-2 cell."""
    idx = np.arange(len(pts1))
    for p in (pts1, pts2):
        if len(idx) == 0:
            break
        _, first = np.unique(np.floor(p[idx] / cell_px).astype(np.int64), axis=0, return_index=True)
        idx = idx[np.sort(first)]
    return idx


def match_images(image1: np.ndarray, image2: np.ndarray, view_field1: ViewField,
                 view_field2: ViewField | None = None,
                 options: FeatureOptions = FeatureOptions()) -> Matches:
    """Detect in both images (inside their view fields) and match; pixels (M, 4) at full resolution.

    Images with a view-field radius over ``options.detection_radius_px`` (600 px by default) are
    detected on reduced copies (module docstring): two 12000x9000 images are read and matched, and
    also calibrated by ``omnisfm autocalibrate``, at a peak of about 1.1 GB (docs/matching.md)."""
    vf2 = view_field2 if view_field2 is not None else view_field1
    f1 = detect_features(image1, view_field1, options)
    f2 = detect_features(image2, vf2, options)
    return match_features(f1, f2, options)
