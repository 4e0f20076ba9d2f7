"""View-field ellipse fitting and detection on rendered images with known ground truth.

The renderer lives here (not in core): a disk of textured content, anti-aliased by area coverage and
blurred like a lens, on a background, with radial vignetting, Gaussian noise and sensor clipping.
"""

from __future__ import annotations

import math
import tracemalloc

import cv2
import numpy as np
import pytest

from core.errors import EstimationError, InputError
from core.jobs import Cancelled, RecordingReporter
from core.viewfield import (DetectionResult, DetectOptions, ViewField, conic_to_view_field, detect_view_field,
                            ellipse_distances, fit_circle, fit_ellipse, overlay)


# -- helpers ----------------------------------------------------------------------------------------
def ellipse_points(cx, cy, a, b, phi_deg, t):
    """Points on an ellipse, written out independently of ViewField (phi from +x towards +y)."""
    phi = math.radians(phi_deg)
    x = cx + a * np.cos(t) * math.cos(phi) - b * np.sin(t) * math.sin(phi)
    y = cy + a * np.cos(t) * math.sin(phi) + b * np.sin(t) * math.cos(phi)
    return np.stack([x, y], axis=1)


def precalibrated_radius(shape, vf: ViewField):
    """(H, W) radius of every pixel centre after stretching the ellipse to a circle of radius a."""
    h, w = shape
    phi = math.radians(vf.angle_deg)
    a, b = vf.semi_axes
    y, x = np.mgrid[0:h, 0:w].astype(float)
    dx, dy = x - vf.center[0], y - vf.center[1]
    u = dx * math.cos(phi) + dy * math.sin(phi)         # along the major axis
    v = -dx * math.sin(phi) + dy * math.cos(phi)        # along the minor axis
    return np.hypot(u, v * a / b)


def texture(shape, rng, lo=0.55, hi=1.0):
    """Smooth random content in [lo, hi] (blurred noise plus a few stripes)."""
    h, w = shape
    t = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 6)
    t = (t - t.min()) / (t.max() - t.min() + 1e-12)
    y, x = np.mgrid[0:h, 0:w]
    stripes = 0.5 + 0.5 * np.sin(x / 9.0 + 0.3 * y / 7.0)
    t = 0.7 * t + 0.3 * stripes
    return lo + (hi - lo) * t


def coverage(r, radius):
    """Area coverage of a pixel by the disk of the given (precalibrated) radius, anti-aliased."""
    return np.clip(radius - r + 0.5, 0.0, 1.0)


def render_disk(shape, vf, rng, noise=0.01, vignetting_rim=0.3, background=0.04, blur=1.0):
    """Bright textured disk (view field vf) on a dark background, float image in [0, 1]."""
    r = precalibrated_radius(shape, vf)
    vignette = 1.0 - (1.0 - vignetting_rim) * np.clip(r / vf.r_max, 0, 1) ** 2
    img = background + coverage(r, vf.r_max) * (texture(shape, rng) * vignette - background)
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), blur)
    return np.clip(img + rng.normal(0.0, noise, shape), 0, 1)


def render_dark_ring(shape, vf, rng, ring_width=0.14, noise=0.01):
    """Mirror content inside vf, a dark ring (mount) outside it, a bright surround, black corners."""
    r = precalibrated_radius(shape, vf)
    inside = coverage(r, vf.r_max)
    ring = coverage(r, vf.r_max * (1 + ring_width)) - inside
    lens = coverage(r, 1.6 * vf.r_max)
    surround = (lens - inside - ring) * (0.75 + 0.15 * texture(shape, rng, 0, 1))
    img = inside * texture(shape, rng, 0.35, 0.95) + ring * 0.03 + surround
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.0)
    return np.clip(img + rng.normal(0.0, noise, shape), 0, 1)


def to_uint8(img):
    return np.round(255 * img).astype(np.uint8)


def assert_view_field_close(found: ViewField, truth: ViewField, centre_px=0.5, radius_rel=0.005):
    dc = math.hypot(found.center[0] - truth.center[0], found.center[1] - truth.center[1])
    assert dc <= centre_px, f"centre error {dc:.3f} px: {found} vs {truth}"
    for fa, ta in zip(found.semi_axes, truth.semi_axes):
        assert abs(fa - ta) <= radius_rel * ta, f"semi-axis error {fa - ta:.3f} px: {found} vs {truth}"


# -- fit_ellipse / fit_circle -------------------------------------------------------------------------
@pytest.mark.parametrize("cx, cy, a, b, phi", [(300.5, 200.25, 210.0, 200.0, 20.0), (-5.0, 12.0, 3.0, 1.5, -70.0),
                                               (1000.0, 800.0, 600.0, 599.0, 45.0), (50.0, 60.0, 40.0, 20.0, 90.0)])
def test_fit_ellipse_recovers_exact_ellipse(cx, cy, a, b, phi):
    t = np.linspace(0, 2 * np.pi, 23, endpoint=False) + 0.1
    vf = fit_ellipse(ellipse_points(cx, cy, a, b, phi, t))
    assert vf.center == pytest.approx((cx, cy), abs=1e-7 * a)
    assert vf.semi_axes == pytest.approx((a, b), rel=1e-8)
    if a / b > 1.001:  # the angle of a near-circle is ill-defined
        assert (vf.angle_deg - phi + 90) % 180 - 90 == pytest.approx(0, abs=1e-6)


def test_ellipse_distances_are_those_of_a_dense_sampling_of_the_ellipse():
    """The orthogonal distances (whose foot-point iterations stop early once converged) equal the distance to the
    nearest of 200000 points on the ellipse (to 0.01 px, their spacing), for points inside and outside it and far
    away (not near the centre, where the nearest point is not the one the Newton iterations start towards)."""
    rng = np.random.default_rng(5)
    for cx, cy, a, b, phi in ((400.0, 250.0, 290.0, 270.0, 20.0), (0.0, 0.0, 100.0, 80.0, -70.0)):
        vf = ViewField((cx, cy), (a, b), phi)
        dense = ellipse_points(cx, cy, a, b, phi, np.linspace(0, 2 * np.pi, 200_000, endpoint=False))
        p = np.concatenate([ellipse_points(cx, cy, a * s, b * s, phi, rng.uniform(0, 2 * np.pi, 20))
                            for s in (0.8, 0.97, 1.0, 1.03, 3.0)])
        scale = np.repeat([0.8, 0.97, 1.0, 1.03, 3.0], 20)
        nearest = np.array([np.min(np.hypot(*(dense - q).T)) for q in p])
        distances = ellipse_distances(vf, p)
        np.testing.assert_allclose(np.abs(distances), nearest, atol=0.01)
        assert np.all(distances[scale < 1] < 0) and np.all(distances[scale > 1] > 0)


def test_fit_ellipse_five_points_and_arc():
    t = np.array([0.1, 0.5, 0.9, 1.3, 1.7])
    vf = fit_ellipse(ellipse_points(10, 20, 8, 5, 30, t))
    assert vf.center == pytest.approx((10, 20), abs=1e-7)
    assert vf.semi_axes == pytest.approx((8, 5), rel=1e-7)


def test_fit_ellipse_noise_matches_the_lower_bound():
    rng = np.random.default_rng(1)
    sigma, n = 0.5, 400
    truth = ViewField((320.0, 240.0), (250.0, 240.0), 20.0)
    t = rng.uniform(0, 2 * np.pi, n)
    pts = ellipse_points(320, 240, 250, 240, 20, t) + rng.normal(0, sigma, (n, 2))
    vf = fit_ellipse(pts)
    rms = math.sqrt(np.mean(ellipse_distances(vf, pts) ** 2))
    # orthogonal residuals of a ML fit: sigma * sqrt((N - 5) / N), here within 10 %
    assert rms == pytest.approx(sigma * math.sqrt((n - 5) / n), rel=0.1)
    # centre standard error is about sigma * sqrt(2 / N) = 0.035 px; allow 5x
    assert_view_field_close(vf, truth, centre_px=0.18, radius_rel=0.2 / 240)


def test_geometric_refinement_beats_algebraic_on_a_noisy_arc():
    rng = np.random.default_rng(2)
    t = rng.uniform(-0.9, 0.9, 150)  # ~100 degree arc, like a clipped view field seen on one side
    pts = ellipse_points(0, 0, 300, 290, 10, t) + rng.normal(0, 1.0, (150, 2))
    alg = fit_ellipse(pts, refine=False)
    geo = fit_ellipse(pts)
    rms = [math.sqrt(np.mean(ellipse_distances(v, pts) ** 2)) for v in (alg, geo)]
    assert rms[1] <= rms[0] + 1e-12
    assert rms[1] == pytest.approx(1.0, rel=0.15)


def test_fit_ellipse_weights_remove_an_outlier():
    t = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    pts = ellipse_points(5, 5, 20, 18, 0, t)
    pts_bad = np.vstack([pts, [[60.0, 60.0]]])
    w = np.r_[np.ones(30), 0.0]
    vf = fit_ellipse(pts_bad, weights=w)
    assert vf.center == pytest.approx((5, 5), abs=1e-7)
    with pytest.raises(InputError):  # the outlier with full weight makes it no ellipse within 2 %
        fit_ellipse(np.vstack([pts, [[300.0, 300.0]]]))


@pytest.mark.parametrize("points, match", [
    (np.array([[0, 0], [1, 0], [0, 1], [1, 1.0]]), "at least 5"),
    (np.stack([np.arange(10.0), 2 * np.arange(10.0) + 1], axis=1), "collinear"),
    (np.array([[1.0, 2.0]] * 8), "collinear"),
    (np.array([[0, 0], [1, 0], [0, 1], [1, 1.0], [0, 0], [1, 0.0]]), "distinct"),
    (np.array([[0, 0], [1, 2], [np.nan, 1], [3, 1], [2, 2.0]]), "NaN"),
    (np.zeros((5, 3)), "shape"),
])
def test_fit_ellipse_rejects_bad_input(points, match):
    with pytest.raises(InputError, match=match):
        fit_ellipse(points)


def test_fit_ellipse_rejects_a_hyperbola():
    t = np.linspace(-1.5, 1.5, 40)
    branch = np.stack([np.cosh(t), np.sinh(t)], axis=1) * 50
    pts = np.vstack([branch, -branch])  # both branches of x^2 - y^2 = 2500
    with pytest.raises(InputError, match="ellipse"):
        fit_ellipse(pts)


def test_boundary_fit_of_a_detection_on_hyperbola_edges_is_no_detection():
    """Edge points on a hyperbola (a half of a frame can show one) are no lens boundary: the detector's fit says it
    cannot estimate (EstimationError, which the joint detection passes over), not that the user's input is bad."""
    from core.viewfield.detect import _trimmed_fit

    t = np.linspace(-1.5, 1.5, 60)
    branch = np.stack([np.cosh(t), np.sinh(t)], axis=1) * 50 + 300
    with pytest.raises(EstimationError, match="no ellipse"):
        _trimmed_fit(branch, "auto", 0.9, [], seed=0)


def test_fit_ellipse_rejects_bad_weights():
    pts = ellipse_points(0, 0, 5, 4, 0, np.linspace(0, 6, 8))
    with pytest.raises(InputError, match="weights"):
        fit_ellipse(pts, weights=np.ones(3))
    with pytest.raises(InputError, match="weights"):
        fit_ellipse(pts, weights=-np.ones(8))
    with pytest.raises(InputError, match="at least 5"):
        fit_ellipse(pts, weights=np.r_[np.ones(4), np.zeros(4)])


def test_conic_to_view_field():
    # (x - 3)^2 / 16 + (y + 2)^2 / 4 = 1  ->  x^2 + 4 y^2 - 6 x + 16 y + 9 = 0
    vf = conic_to_view_field(np.array([1, 0, 4, -6, 16, 9.0]))
    assert vf.center == pytest.approx((3, -2))
    assert vf.semi_axes == pytest.approx((4, 2))
    assert vf.angle_deg == pytest.approx(0, abs=1e-9)
    # the same conic scaled by -2 describes the same ellipse
    assert conic_to_view_field(-2 * np.array([1, 0, 4, -6, 16, 9.0])).semi_axes == pytest.approx((4, 2))
    with pytest.raises(InputError, match="not an ellipse"):
        conic_to_view_field(np.array([1, 0, -1, 0, 0, -1.0]))  # hyperbola
    with pytest.raises(InputError, match="imaginary"):
        conic_to_view_field(np.array([1, 0, 1, 0, 0, 1.0]))  # x^2 + y^2 = -1


def test_fit_circle():
    vf = fit_circle([[0, 10], [10, 0], [-10, 0]])
    assert vf.center == pytest.approx((0, 0), abs=1e-9)
    assert vf.semi_axes == pytest.approx((10, 10))
    rng = np.random.default_rng(3)
    t = rng.uniform(0, np.pi, 200)  # half circle
    pts = np.stack([100 + 50 * np.cos(t), 80 + 50 * np.sin(t)], axis=1) + rng.normal(0, 0.3, (200, 2))
    vf = fit_circle(pts)
    assert vf.center == pytest.approx((100, 80), abs=0.15)
    assert vf.r_max == pytest.approx(50, abs=0.1)
    with pytest.raises(InputError, match="at least 3"):
        fit_circle([[0, 0], [1, 1]])
    with pytest.raises(InputError, match="collinear"):
        fit_circle([[0, 0], [1, 1], [2, 2], [3, 3]])


# -- detection on rendered images ---------------------------------------------------------------------
def test_detect_clipped_vignetted_noisy_disk():
    """Circle clipped by the top and bottom image border (64 % of the boundary visible)."""
    rng = np.random.default_rng(10)
    truth = ViewField.circle(322.3, 241.7, 280.0)
    img = to_uint8(render_disk((480, 640), truth, rng, noise=0.02))
    res = detect_view_field(img)
    assert isinstance(res, DetectionResult)
    assert_view_field_close(res.view_field, truth)
    assert 0.55 < res.coverage < 0.72
    # no boundary point was taken from the clipped top/bottom border
    ys = res.boundary_points[:, 1]
    assert ys.min() >= 3 and ys.max() <= 480 - 1 - 3
    assert res.inlier_fraction > 0.8
    assert res.confidence > 0.5
    assert any("outside the image" in m for m in res.messages)


def test_detect_clipped_more_heavily():
    """Only ~60 % of the boundary visible, shifted off the image centre."""
    rng = np.random.default_rng(11)
    truth = ViewField.circle(350.8, 230.4, 300.0)
    img = to_uint8(render_disk((480, 720), truth, rng))
    res = detect_view_field(img)
    assert_view_field_close(res.view_field, truth)
    assert res.coverage < 0.65


def test_detect_rotated_ellipse():
    rng = np.random.default_rng(12)
    truth = ViewField((330.4, 250.9), (210.0, 200.0), 20.0)  # a / b = 1.05
    img = to_uint8(render_disk((520, 680), truth, rng))
    res = detect_view_field(img)
    assert_view_field_close(res.view_field, truth)
    assert (res.view_field.angle_deg - 20.0 + 90) % 180 - 90 == pytest.approx(0, abs=3.0)
    assert res.coverage == pytest.approx(1.0)


def test_detect_dark_ring_in_bright_surround():
    """Catadioptric: the view field ends at the inner edge of the dark mount ring."""
    rng = np.random.default_rng(13)
    truth = ViewField.circle(318.6, 236.2, 215.0)
    img = to_uint8(render_dark_ring((480, 640), truth, rng))
    res = detect_view_field(img)
    assert_view_field_close(res.view_field, truth)
    assert "dark ring" in res.method
    # the outer edge of the ring is also a candidate, and can be asked for
    outer = 215.0 * 1.14
    assert any(abs(c.r_max - outer) < 3 for c in res.candidates)
    res_hint = detect_view_field(img, DetectOptions(radius_hint=outer))
    assert res_hint.view_field.r_max == pytest.approx(outer, rel=0.005)
    res_inner = detect_view_field(img, DetectOptions(radius_hint=200.0))
    assert_view_field_close(res_inner.view_field, truth)


@pytest.mark.parametrize("kind", ["uint16", "float32", "float64", "bgr"])
def test_detect_input_types(kind):
    rng = np.random.default_rng(14)
    truth = ViewField.circle(200.2, 150.7, 130.0)
    img = render_disk((300, 400), truth, rng)
    if kind == "uint16":
        img = np.round(4095 * img).astype(np.uint16)  # 12-bit data in 16-bit words
    elif kind == "bgr":
        img = np.dstack([to_uint8(img * 0.8), to_uint8(img), to_uint8(img * 0.9)])
    else:
        img = img.astype(kind)
    assert_view_field_close(detect_view_field(img).view_field, truth)


def test_detect_failures_are_clear():
    rng = np.random.default_rng(15)
    with pytest.raises(EstimationError, match="no view-field boundary"):
        detect_view_field(np.full((200, 300), 128, np.uint8))
    with pytest.raises(EstimationError):
        detect_view_field(to_uint8(rng.random((240, 320))))
    with pytest.raises(InputError, match="shape"):
        detect_view_field(np.zeros((10, 10, 2), np.uint8))
    with pytest.raises(InputError, match="uint8"):
        detect_view_field(np.zeros((100, 100), np.int32))
    img = to_uint8(render_disk((300, 400), ViewField.circle(200, 150, 130), rng))
    with pytest.raises(EstimationError, match="radius hint"):
        detect_view_field(img, DetectOptions(radius_hint=40.0))


@pytest.mark.parametrize("kwargs", [dict(prefer="middle"), dict(radius_hint=-3.0), dict(n_rays=5),
                                    dict(inlier_tolerance=0.0), dict(max_axis_ratio=0.5),
                                    dict(coarse_max_side=10), dict(edges_per_ray=2.5),
                                    dict(shape="square"), dict(radius_hint="big"), dict(seed=-1)])
def test_detect_options_validate(kwargs):
    with pytest.raises(InputError):
        DetectOptions(**kwargs)


def test_detect_reports_progress_and_can_be_cancelled():
    rng = np.random.default_rng(16)
    img = to_uint8(render_disk((300, 400), ViewField.circle(200, 150, 130), rng))
    rep = RecordingReporter()
    detect_view_field(img, reporter=rep)
    fractions = [f for f, _ in rep.updates]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    with pytest.raises(Cancelled):
        detect_view_field(img, reporter=RecordingReporter(cancel_after=1))


def test_detect_large_image_in_bounded_memory():
    """12000 x 9000 px: coarse stage on a downscaled copy, full-resolution refinement along rays."""
    h, w = 9000, 12000
    cx, cy, r = 6001.3, 4499.6, 5200.0  # clipped at the top and bottom
    # exact disk, anti-aliased along rows (cv2.circle draws a polygon: chords 5 px inside at this size)
    img = np.full((h, w), 10, np.uint8)
    y = np.arange(h)
    half = np.sqrt(np.maximum(r * r - (y - cy) ** 2, 0.0))
    for row, xl, xr in zip(y, cx - half, cx + half):
        i0, i1 = int(np.floor(xl + 0.5)), int(np.floor(xr + 0.5))  # the pixels holding the two edges
        img[row, i0 + 1:i1] = 200
        img[row, i0] = round(10 + 190 * (i0 + 0.5 - xl))
        img[row, i1] = round(10 + 190 * (xr - (i1 - 0.5)))
    tracemalloc.start()
    res = detect_view_field(img)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    # the image itself is 108 MB; any full-resolution float copy would need >= 432 MB
    assert peak < 60e6, f"peak traced memory {peak / 1e6:.0f} MB"  # its time is measured in bench/, not here
    # a sharp, noise-free edge: 0.3 px in the centre and 1e-4 of the radius (0.5 px)
    assert_view_field_close(res.view_field, ViewField.circle(cx, cy, r), centre_px=0.3, radius_rel=1e-4)


# -- overlay -------------------------------------------------------------------------------------------
def test_overlay_draws_the_ellipse():
    img = np.full((200, 300), 50, np.uint8)
    vf = ViewField((150.0, 100.0), (80.0, 60.0), 30.0)
    out = overlay(img, vf, color=(0, 255, 0), thickness=1)
    assert out.shape == (200, 300, 3) and out.dtype == np.uint8
    on = np.round(ellipse_points(150, 100, 80, 60, 30, np.linspace(0, 2 * np.pi, 50))).astype(int)
    green, red = out[on[:, 1], on[:, 0], 1].astype(int), out[on[:, 1], on[:, 0], 2].astype(int)
    assert np.all(green > 120) and np.all(green > red + 60)  # green on the ellipse (anti-aliased)
    assert tuple(out[10, 10]) == (50, 50, 50)        # untouched far away
    assert np.array_equal(img, np.full((200, 300), 50, np.uint8))  # input unchanged
    small = overlay(img.astype(np.uint16) * 100, vf, max_width=150)
    assert small.shape == (100, 150, 3)


def test_detect_without_refinement_is_within_a_coarse_pixel():
    rng = np.random.default_rng(17)
    truth = ViewField.circle(640.7, 480.2, 500.0)
    img = to_uint8(render_disk((960, 1280), truth, rng))  # coarse stage at 800 / 1280 = 0.625 scale
    coarse = detect_view_field(img, DetectOptions(refine=False))
    assert_view_field_close(coarse.view_field, truth, centre_px=1.6, radius_rel=0.005)
    assert "refined" not in coarse.method
    fine = detect_view_field(img)
    assert_view_field_close(fine.view_field, truth)


def test_nearly_collinear_rounded_clicks_are_refused():
    """Five clicks along a straight line, rounded to whole pixels, fit an 'ellipse' with b/a ~ 1e-5:
    that is no view field and must be refused with a clear message, not returned."""
    line = np.array([(300, 300), (310, 305), (320, 310), (330, 315), (340, 320)], float)
    with pytest.raises(InputError, match="straight line"):
        fit_ellipse(np.round(line * 1.13))


@pytest.mark.parametrize("b", [1e-5, 1e-3, 0.5])
def test_points_nearly_on_a_line_are_refused_by_name(b):
    """Clicks almost on a straight line (an ellipse 100 px long and b px wide) give the InputError a user reads
    ("nearly on a straight line"), not scipy's "initial guess is outside of provided bounds" from the refinement."""
    t = np.linspace(0.0, 2.0 * np.pi, 30, endpoint=False)
    points = np.c_[300.0 + 100.0 * np.cos(t), 200.0 + b * np.sin(t)]
    with pytest.raises(InputError, match="straight line|degenerate"):
        fit_ellipse(points)
