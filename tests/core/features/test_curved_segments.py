"""Great-circle arcs in calibrated fish-eye images: a synthetic drawing with known planes, and the
rendered fisheye190_room sample against the room's true 3D segments (docs/segments.md)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from core.cameras.base import Camera
from core.cameras.registry import camera_from_dict, make_model
from core.errors import InputError
from core.features.curved_segments import (ConicOptions, CurvedSegmentOptions, conic_distance, detect_conic_arcs,
                                           detect_great_circles, edge_chains)
from core.geometry.sphere_lines import great_circle_through
from core.synthetic.scenes import RoomGeometry, room_segments
from core.viewfield.precalibration import ViewField

SAMPLES = Path(__file__).resolve().parents[3] / "sample_projects"


def _fisheye() -> Camera:
    b, r_max, theta_max = 0.25, R_MAX, np.radians(95.0)
    return Camera(make_model("fisheye_asin"), np.array([b * r_max / np.sin(b * theta_max), b]),
                  ViewField((215.0, 208.0), (R_MAX, R_MAX - 3), 15.0))


R_MAX = 200.0
DEG_PER_PX = 95.0 / R_MAX  # mean angle per precalibrated pixel of _fisheye (fisheye_asin is near equidistant)


def _sphere_image(camera: Camera, normals: np.ndarray, shape=(420, 430)) -> np.ndarray:
    """Each pixel's ray r gets the brightness of the sign pattern of (n_k . r): step edges exactly on
    the great circles n_k . r = 0 (anti-aliased by 2x2 supersampling)."""
    h, w = shape
    ss = 2
    ys, xs = np.mgrid[0:h * ss, 0:w * ss]
    px = np.stack([(xs + 0.5) / ss - 0.5, (ys + 0.5) / ss - 0.5], axis=-1).reshape(-1, 2)
    rays = camera.pixels_to_rays(px)
    levels = (rays @ normals.T > 0) @ (2.0 ** np.arange(len(normals)))
    grey = 40 + 170 * ((levels * 0.6180339) % 1.0)
    img = grey.reshape(h * ss, w * ss).reshape(h, ss, w, ss).mean(axis=(1, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K, L) angles between unit normals, sign ignored."""
    return np.degrees(np.arccos(np.clip(np.abs(a @ b.T), 0, 1)))


def test_synthetic_great_circles_are_found_with_their_normals():
    camera = _fisheye()
    rng = np.random.default_rng(4)
    normals = rng.normal(size=(3, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    arcs = detect_great_circles(_sphere_image(camera, normals), camera)
    ang = _angle_deg(arcs.normals, normals)  # (K, 3)
    # Canny puts edge pixels on the integer grid: rounding scatters them by 0.29 px RMS (uniform on
    # +-0.5 px) and can shift a whole arc by up to 0.5 px, so normals agree within 0.5 px of angle
    tol = 0.5 * DEG_PER_PX
    long = arcs.covered_deg >= 30
    assert long.sum() >= 3
    assert np.all(ang[long].min(axis=0) < tol), ang[long].min(axis=0)
    assert np.all(ang[long].min(axis=1) < tol)  # every long arc is one of the true circles
    assert np.all(arcs.rms_deg < 0.45 * DEG_PER_PX), arcs.rms_deg / DEG_PER_PX
    for k in range(3):  # each circle comes out whole: one arc covers most of its visible span
        best = arcs.covered_deg[ang[:, k] < tol].max()
        assert best >= 120, (k, best)


def test_edge_pixels_lie_on_the_true_circles_to_a_fraction_of_a_pixel():
    """Canny marks the pixel next to a step edge, up to half a pixel to one side (0.29 px RMS for edges spread
    evenly over the grid, and a whole arc can sit 0.5 px off); moved along the gradient to its maximum, the arcs'
    pixels lie within 0.2 px RMS of the true circles' images (first-order pixel distance through the camera) and
    their mean offset, which tilts a triangulated line, is under 0.05 px."""
    from core.optim.sphere_line_ba import pixel_residuals

    camera = _fisheye()
    rng = np.random.default_rng(4)
    normals = rng.normal(size=(3, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    arcs = detect_great_circles(_sphere_image(camera, normals), camera)
    ang = _angle_deg(arcs.normals, normals)
    long = np.flatnonzero(arcs.covered_deg >= 30)
    assert len(long) >= 3
    for k in long:
        true = normals[np.argmin(ang[k])]
        d = pixel_residuals(camera, arcs.pixels[k], np.repeat(true[None], len(arcs.pixels[k]), axis=0))
        assert np.sqrt(np.mean(d ** 2)) < 0.2, (k, np.sqrt(np.mean(d ** 2)))
        assert abs(np.mean(d)) < 0.05, (k, np.mean(d))


def test_edge_chains_have_no_branch_points():
    camera = _fisheye()
    img = _sphere_image(camera, np.array([[1.0, 0, 0], [0, 1.0, 0]]))  # two circles crossing at the centre
    chains = edge_chains(img, camera.view_field)
    assert len(chains) >= 3  # the crossing splits at least one circle
    assert sum(len(c) for c in chains) >= 2 * 2 * R_MAX * 0.9  # two diameters of edge pixels, minus margins
    for c in chains:  # around every chain pixel, its chain neighbours form at most two 8-connected groups
        ij = c.astype(int) - c.astype(int).min(axis=0) + 1
        mask = np.zeros(ij.max(axis=0)[::-1] + 2, bool)
        mask[ij[:, 1], ij[:, 0]] = True
        for x, y in ij:
            ring = mask[y - 1:y + 2, x - 1:x + 2].copy()
            ring[1, 1] = False
            assert ndimage.label(ring, structure=np.ones((3, 3)))[1] <= 2


def _crossed_circle_image(camera: Camera, normal: np.ndarray, seed: int = 2) -> tuple[np.ndarray, float]:
    """A bright/dark step on the great circle of ``normal``, crossed every ~20 px of its image by a stroke 1 px
    wide of a random grey level: a line whose edge breaks into chains at every crossing (junctions) and hides
    under the stroke for a few pixels (like a room's edge under the textures crossing it). Also the span (deg)
    of the circle inside the image's view field."""
    img = _sphere_image(camera, normal[None])
    rng = np.random.default_rng(seed)
    phi = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    e1 = np.cross(normal, [0.3, 0.1, 1.0])
    e1 /= np.linalg.norm(e1)
    rays = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * np.cross(normal, e1)
    px, vis = camera.rays_to_pixels(rays)
    vis &= np.all((px >= 0) & (px < np.array(img.shape[::-1]) - 1), axis=1)
    span_deg = 360.0 * vis.mean()                # one run: the circle leaves the image once
    px = px[vis]
    step = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(px, axis=0), axis=1))])
    for s in np.arange(10.0, step[-1] - 10.0, 20.0):
        k = np.searchsorted(step, s)
        tangent = px[k + 5] - px[k - 5]
        across = np.array([-tangent[1], tangent[0]]) / np.linalg.norm(tangent) * 8.0
        a, b = np.rint(px[k] - across).astype(int), np.rint(px[k] + across).astype(int)
        cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), int(rng.integers(0, 255)), 1)
    return img, span_deg


def test_an_edge_broken_by_texture_grows_back_into_one_arc():
    """Strokes crossing a line every 20 px split its edge into short chains at each crossing; grown along the
    fitted great circle over the edge pixels (gaps up to grow_gap_px), one arc spans most of the circle's
    part in the image, and once: the pieces grown into the same arc are not kept twice. Without the growth the
    merged pieces cover less than half of it."""
    camera = _fisheye()
    normal = np.array([0.2, 1.0, 0.15])
    normal /= np.linalg.norm(normal)
    img, span_deg = _crossed_circle_image(camera, normal)
    grown = detect_great_circles(img, camera)
    pieces = detect_great_circles(img, camera, CurvedSegmentOptions(grow_px=0))
    on = lambda arcs: arcs.arc_deg[_angle_deg(arcs.normals, normal[None])[:, 0] < 0.5 * DEG_PER_PX]  # noqa: E731
    assert len(on(grown)) == 1 and on(grown).max() >= 0.8 * span_deg, (on(grown), span_deg)
    assert len(on(pieces)) == 0 or on(pieces).max() < 0.5 * span_deg, on(pieces)


def test_an_edge_between_two_colours_of_one_brightness_is_found():
    """A step between two colours of the same grey level (a grey floor against a coloured wall) has no grey
    gradient; the colour edges find its great circle."""
    camera = _fisheye()
    normal = np.array([0.1, 1.0, 0.05])
    normal /= np.linalg.norm(normal)
    side = _sphere_image(camera, normal[None]) > 100
    a, b = np.array([60, 140, 200], np.uint8), np.array([200, 184, 60], np.uint8)
    assert abs(cv2.cvtColor(a[None, None], cv2.COLOR_BGR2GRAY)[0, 0].astype(int)
               - cv2.cvtColor(b[None, None], cv2.COLOR_BGR2GRAY)[0, 0].astype(int)) <= 2
    img = np.where(side[..., None], a, b).astype(np.uint8)
    arcs = detect_great_circles(img, camera)
    assert len(arcs) and _angle_deg(arcs.normals, normal[None]).min() < 0.5 * DEG_PER_PX
    grey = detect_great_circles(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), camera)
    assert len(grey) == 0 or _angle_deg(grey.normals, normal[None]).min() > 0.5 * DEG_PER_PX


def _step_image(camera: Camera, normal: np.ndarray, low: float, high: float, seed: int = 0) -> np.ndarray:
    """Grey ``low`` on one side of the great circle of ``normal``, ``high`` on the other (2 x 2 supersampled),
    with Gaussian noise of 1 grey level (a camera's), as uint8."""
    h, w, ss = 420, 430, 2
    ys, xs = np.mgrid[0:h * ss, 0:w * ss]
    px = np.stack([(xs + 0.5) / ss - 0.5, (ys + 0.5) / ss - 0.5], axis=-1).reshape(-1, 2)
    side = camera.pixels_to_rays(px) @ normal > 0
    img = np.where(side, high, low).reshape(h * ss, w * ss).reshape(h, ss, w, ss).mean(axis=(1, 3))
    img += np.random.default_rng(seed).normal(0.0, 1.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def test_a_faint_edge_on_plain_surfaces_is_found_with_thresholds_relative_to_the_local_contrast():
    """A step of 18 grey levels (a wall's edge against a wall of nearly its shade) stays under Canny's global
    high threshold (a step needs about 100 / 2.73 = 37 levels); relative to the local contrast (gain up to 3:
    down to about 12 levels) it is found on its true circle."""
    camera = _fisheye()
    normal = np.array([0.3, -0.8, 0.2])
    normal /= np.linalg.norm(normal)
    img = _step_image(camera, normal, 120.0, 138.0)
    plain = detect_great_circles(img, camera)
    assert len(plain) == 0 or _angle_deg(plain.normals, normal[None]).min() > 0.5 * DEG_PER_PX
    relative = detect_great_circles(img, camera, CurvedSegmentOptions(contrast_gain_max=3.0))
    assert len(relative) and _angle_deg(relative.normals, normal[None]).min() < 0.5 * DEG_PER_PX
    # the noise of the plain surfaces (1 level, amplified 3 times) makes no arcs of its own
    assert np.all(_angle_deg(relative.normals, normal[None])[:, 0] < 0.5 * DEG_PER_PX)


def test_strong_edges_see_the_global_thresholds():
    """On a step of 80 levels the local contrast is high: the relative thresholds find the same edge pixels."""
    from core.features.curved_segments import edge_map

    camera = _fisheye()
    normal = np.array([0.3, -0.8, 0.2])
    img = _step_image(camera, normal / np.linalg.norm(normal), 60.0, 140.0)
    plain = edge_map(img, camera.view_field).edges
    relative = edge_map(img, camera.view_field, CurvedSegmentOptions(contrast_gain_max=3.0)).edges
    assert plain.sum() > 300 and np.array_equal(plain, relative)


def test_options_validate():
    with pytest.raises(InputError):
        CurvedSegmentOptions(inlier_deg=0)
    with pytest.raises(InputError):
        CurvedSegmentOptions(canny_low=200, canny_high=100)
    with pytest.raises(InputError):
        ConicOptions(min_pixels=3)
    with pytest.raises(InputError, match="grow_px"):
        CurvedSegmentOptions(grow_px=-1)
    with pytest.raises(InputError, match="grow_orientation_deg"):
        CurvedSegmentOptions(grow_orientation_deg=0)
    with pytest.raises(InputError, match="contrast_gain_max"):
        CurvedSegmentOptions(contrast_gain_max=0.5)


# ---- the rendered sample room ---------------------------------------------------------------------------

def _room_truth(truth: dict, camera: Camera, view: int, samples: int = 2000):
    """Per true 3D segment: interpretation-plane normal (L, 3) in the camera frame, visible image length
    (L,) px (inside the view field, not hidden by the table top), sample rays (L, S, 3), visible mask
    (L, S), pixels (L, S, 2)."""
    pose = truth["poses"][view]
    R, t, C = np.array(pose["R"]), np.array(pose["t"]), np.array(pose["centre"])
    room = RoomGeometry(**{k: tuple(v) if isinstance(v, list) else v for k, v in truth["room"].items()})
    seg = room_segments(room)
    s = np.linspace(0.0, 1.0, samples)
    X = seg[:, None, :3] + s[None, :, None] * (seg[:, None, 3:] - seg[:, None, :3])  # (L, S, 3)
    lo, hi = room.table_box()  # the only occluder in front of the room's edges (legs are 5 cm thin)
    d = X - C
    inv = 1.0 / np.where(np.abs(d) > 1e-12, d, 1e-12)
    t0, t1 = (lo - C) * inv, (hi - C) * inv
    enter, leave = np.minimum(t0, t1).max(axis=-1), np.maximum(t0, t1).min(axis=-1)
    hidden = (enter < leave) & (enter > 1e-6) & (enter < 1 - 1e-3)
    Xc = X @ R.T + t
    px, vis = camera.rays_to_pixels(Xc.reshape(-1, 3))
    px, vis = px.reshape(len(seg), samples, 2), vis.reshape(len(seg), samples)
    vis &= camera.view_field.contains(px.reshape(-1, 2), margin=8.0).reshape(vis.shape) & ~hidden
    steps = np.linalg.norm(np.diff(px, axis=1), axis=2)
    visible_px = np.sum(steps * (vis[:, 1:] & vis[:, :-1]), axis=1)
    normals = great_circle_through(seg[:, :3] @ R.T + t, seg[:, 3:] @ R.T + t)[0]
    return normals, visible_px, Xc / np.linalg.norm(Xc, axis=2, keepdims=True), vis, px


def _matches(arcs, normals, rays, vis, tol_deg=1.0) -> np.ndarray:
    """(K, L): arc k is true segment l's great circle (normals within tol) and overlaps its visible part."""
    out = np.zeros((len(arcs), len(normals)), bool)
    for k, l in zip(*np.nonzero(_angle_deg(arcs.normals, normals) < tol_deg)):
        r = rays[l][vis[l]]
        e1 = arcs.first_rays[k]
        e2 = np.cross(arcs.normals[k], e1)
        phi = np.arctan2(r @ e2, r @ e1)
        out[k, l] = np.any((phi >= 0) & (phi <= np.radians(arcs.arc_deg[k])))
    return out


def room_scores(view: int, sample: str = "fisheye190_room") -> dict:
    truth = json.loads((SAMPLES / sample / "ground_truth.json").read_text())
    camera = camera_from_dict(truth["camera"])
    image = cv2.imread(str(SAMPLES / sample / "images" / f"view_{view}.jpg"))
    assert image is not None
    arcs = detect_great_circles(image, camera)
    normals, visible_px, rays, vis, px = _room_truth(truth, camera, view)
    M = _matches(arcs, normals, rays, vis)
    wanted = visible_px >= 80.0
    # arcs lying on a true segment's image: >= half their pixels within 2 px of its visible curve
    tree = cKDTree(px[vis])
    label = np.repeat(np.arange(len(normals)), vis.shape[1])[vis.ravel()]
    on_truth, nearest = np.zeros(len(arcs), bool), np.zeros(len(arcs), int)
    for k, pix in enumerate(arcs.pixels):
        dist, idx = tree.query(pix)
        on_truth[k] = np.mean(dist < 2.0) >= 0.5
        nearest[k] = np.bincount(label[idx], minlength=len(normals)).argmax()
    right = M[np.arange(len(arcs)), nearest]
    return {"arcs": len(arcs), "wanted": int(wanted.sum()), "recall": float(M[:, wanted].any(axis=0).mean()),
            "precision_all": float(M.any(axis=1).mean()), "on_truth": int(on_truth.sum()),
            "precision_on_truth": float(np.mean(right[on_truth]))}


@pytest.mark.slow
@pytest.mark.parametrize("sample, view, min_recall", [("fisheye190_room", 0, 0.8), ("fisheye190_room", 1, 0.8),
                                                      ("paracatadioptric_room", 0, 0.8),
                                                      ("paracatadioptric_room", 1, 0.7)])
def test_room_lines_found_as_great_circles(sample, view, min_recall):
    """Most long visible room/door/window/table edges are found within 1 deg (measured recall 0.91, 0.92
    fish-eye; 0.94, 0.72 para-catadioptric, whose second view sees 18 edges, many near its rim).

    precision_all (arcs that are one of the 31 modelled segments) is low by construction: the room's
    textures are full of straight edges (floor planks, posters, squares) that are real lines but not in
    the ground truth; precision_on_truth judges the arcs lying on true segments' images."""
    s = room_scores(view, sample)
    assert s["wanted"] >= 10, s
    assert s["recall"] >= min_recall, s
    assert s["on_truth"] >= 10 and s["precision_on_truth"] >= 0.7, s


# ---- before calibration: conic arcs ----------------------------------------------------------------------

def test_conic_arcs_fit_line_images_of_a_paracatadioptric_camera():
    """Para-catadioptric line images are conics (circles after precalibration, ellipses in pixels)."""
    r_max, theta_max = 200.0, np.radians(105.0)
    camera = Camera(make_model("paracatadioptric"), np.array([r_max / np.tan(theta_max / 2)]),
                    ViewField((215.0, 208.0), (r_max, r_max - 4), -30.0))
    rng = np.random.default_rng(8)
    normals = rng.normal(size=(3, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    arcs = detect_conic_arcs(_sphere_image(camera, normals), camera.view_field)
    assert len(arcs) >= 3
    # dense true curves: rays on each great circle projected to pixels
    phi = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    curves = []
    for n in normals:
        e1 = np.cross(n, [0.3, 0.5, 0.8])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        px, vis = camera.rays_to_pixels(np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
        curves.append(px[vis & camera.view_field.contains(px)])
    big = [k for k in range(len(arcs)) if len(arcs.pixels[k]) >= 100]
    assert len(big) >= 3
    for k in big:  # every long arc lies on one true curve, and its conic follows that curve beyond its pixels
        dist = np.array([cKDTree(c).query(arcs.pixels[k])[0].mean() for c in curves])
        c = curves[int(np.argmin(dist))]
        assert dist.min() < 0.8, dist
        near = cKDTree(arcs.pixels[k]).query(c)[0] < 60.0  # the curve up to 60 px beyond the arc
        assert np.median(conic_distance(arcs.conics[k], c[near])) < 1.0
    assert np.all(arcs.rms_px < 0.5)
    for c in curves:  # each true curve is found
        assert min(cKDTree(c).query(arcs.pixels[k])[0].mean() for k in big) < 0.8
