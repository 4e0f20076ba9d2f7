"""Cameras from lines: the linear trifocal tensor, its cameras, triplet registration, the pipeline (§6.2)."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import EstimationError, InputError
from core.geometry.lines import project_lines
from core.io.vgg import read_vgg_lines
from core.optim.line_ba import LineBAOptions, bundle_adjust_lines
from core.pipeline.lines.from_scratch import LinesFromScratchOptions, lines_from_scratch
from core.solvers.line_triangulation import triangulate_lines
from core.solvers.trifocal_lines import (TrifocalOptions, cameras_from_lines, cameras_from_trifocal, image_lines,
                                         image_normalisations,
                                         resect_camera, trifocal_from_lines, triplet_cameras)
from core.synthetic.lines import LineSceneOptions, simulate_line_scene


def _endpoints(segments, T):
    return np.concatenate([segments.reshape(-1, 2, 2), np.ones((len(segments), 2, 1))], axis=2) @ T.T


def _unit(l):
    return l / np.linalg.norm(l, axis=-1, keepdims=True)


def test_tensor_transfers_lines_it_was_not_fitted_on():
    scene = simulate_line_scene(LineSceneOptions(n_lines=40, n_views=3, noise_px=0.0, seed=3))
    fit, held = slice(0, 13), slice(13, 40)
    N = image_normalisations(scene.segments, scene.visible)
    x1 = _endpoints(scene.segments[fit, 0], N[0])
    l2, l3 = (image_lines(scene.segments[fit, v], N[v]) for v in (1, 2))
    T, residual, _ = trifocal_from_lines(x1, l2, l3)
    assert residual < 1e-10
    true_l1 = _unit(project_lines(N[0] @ scene.P[0], scene.lines[held]))
    m2, m3 = (image_lines(scene.segments[held, v], N[v]) for v in (1, 2))
    transferred = _unit(np.einsum("mj,ijk,mk->mi", m2, T, m3))
    np.testing.assert_allclose(np.abs(np.einsum("mi,mi->m", transferred, true_l1)), 1.0, atol=1e-9)


def test_cameras_from_the_tensor_reproject_exactly():
    scene = simulate_line_scene(LineSceneOptions(n_lines=20, n_views=3, noise_px=0.0, seed=4))
    cams = cameras_from_lines(scene.segments, scene.visible)
    res = triangulate_lines(cams.P, scene.segments, scene.visible, "qlin2")
    assert np.max(res.rms_px) < 1e-6
    # and the direct construction from a tensor is the canonical first camera
    N = image_normalisations(scene.segments, scene.visible)
    x1 = _endpoints(scene.segments[:, 0], N[0])
    T, _, _ = trifocal_from_lines(x1, *(image_lines(scene.segments[:, v], N[v]) for v in (1, 2)))
    P1, _, _ = cameras_from_trifocal(T)
    np.testing.assert_array_equal(P1, np.hstack([np.eye(3), np.zeros((3, 1))]))


def test_too_few_or_degenerate_lines_are_rejected():
    scene = simulate_line_scene(LineSceneOptions(n_lines=12, n_views=3, noise_px=0.0, seed=5))
    with pytest.raises(EstimationError, match="fewer than 13"):
        cameras_from_lines(scene.segments, scene.visible)
    with pytest.raises(InputError):
        TrifocalOptions(min_lines=12)
    scene = simulate_line_scene(LineSceneOptions(n_lines=13, n_views=3, noise_px=0.0, seed=5))
    segments = scene.segments.copy()
    segments[1] = segments[0]                      # a repeated line: only 12 independent ones
    with pytest.raises(EstimationError, match="rank"):
        cameras_from_lines(segments, scene.visible)


def test_resection_recovers_the_camera():
    scene = simulate_line_scene(LineSceneOptions(n_lines=8, n_views=2, noise_px=0.0, seed=6))
    P = resect_camera(scene.lines, image_lines(scene.segments[:, 1], np.eye(3)))
    P_true = scene.P[1] / np.linalg.norm(scene.P[1])
    P = P / np.linalg.norm(P) * np.sign(np.sum(P * P_true))
    np.testing.assert_allclose(P, P_true, atol=1e-9)


def test_registration_of_triplets_is_exact_without_noise():
    scene = simulate_line_scene(LineSceneOptions(n_lines=30, n_views=6, noise_px=0.0, seed=7))
    cams = cameras_from_lines(scene.segments, scene.visible)
    assert len(cams.triplets) == 4 and cams.resected == ()
    res = triangulate_lines(cams.P, scene.segments, scene.visible, "qlin2")
    assert np.max(res.rms_px) < 1e-6


def test_a_view_without_any_usable_triplet_is_resected():
    scene = simulate_line_scene(LineSceneOptions(n_lines=30, n_views=4, noise_px=0.0, seed=8))
    visible = scene.visible.copy()
    visible[:20, 3] = False                         # view 3 sees 10 lines: no triplet, but resection
    segments = np.where(visible[..., None], scene.segments, 0.0)
    cams = cameras_from_lines(segments, visible)
    assert cams.resected == (3,)
    res = triangulate_lines(cams.P, segments, visible, "qlin2")
    assert np.max(res.rms_px) < 1e-6


@pytest.mark.parametrize("n_views", [3, 6])
def test_lines_from_scratch_reaches_the_given_camera_mle(n_views):
    """§6.1 set-up, 1 px noise: the projective MLE from cameras estimated from the lines alone reaches the
    same optimum as the MLE started from the true cameras."""
    scene = simulate_line_scene(LineSceneOptions(n_lines=40, n_views=n_views, noise_px=1.0, seed=2))
    res = lines_from_scratch(scene.segments, scene.visible)
    q = triangulate_lines(scene.P, scene.segments, scene.visible, "qlin2")
    given = bundle_adjust_lines(scene.P, scene.segments, scene.visible, q.lines,
                                LineBAOptions(camera_model="projective"))
    assert res.rms_px <= given.rms_px * 1.001
    assert res.rms_qlin2_px < 2.0
    # the ML residual is below the noise (d of N scalar residuals are absorbed by the fit)
    assert res.rms_px < 1.0 and res.n_params == 4 * 40 + 11 * n_views - 15


def test_lines_from_scratch_options_validate():
    with pytest.raises(InputError):
        LinesFromScratchOptions(ba=LineBAOptions(camera_model="metric"))


@pytest.mark.slow
@pytest.mark.parametrize("name, tolerance", [("merton1", 0.01), ("model_house", 0.01)])
def test_vgg_cameras_from_lines(shared_data, name, tolerance):
    """Real data: cameras from the lines alone, then the projective MLE, close to the MLE from the given
    cameras (measured +0.00 % on merton1, +0.01 % on model_house)."""
    data = read_vgg_lines(shared_data / "vgg" / name)
    res = lines_from_scratch(data.segments, data.visible)
    q = triangulate_lines(data.P, data.segments, data.visible, "qlin2")
    given = bundle_adjust_lines(data.P, data.segments, data.visible, q.lines,
                                LineBAOptions(camera_model="projective"))
    assert res.rms_px <= given.rms_px * (1 + tolerance)
    assert res.rms_px >= given.rms_px * 0.98         # the given cameras come from a good calibration


def test_chain_can_start_from_another_triplet():
    """Starting the chain at views (3, 4, 5) of 6 (views 0-2 added backwards) reaches the same optimum."""
    scene = simulate_line_scene(LineSceneOptions(n_lines=40, n_views=6, noise_px=1.0, seed=2))
    res = lines_from_scratch(scene.segments, scene.visible,
                             LinesFromScratchOptions(trifocal=TrifocalOptions(initial_triplet=(3, 4, 5))))
    assert res.triplets[0] == (3, 4, 5) and {t[2] for t in res.triplets[1:]} == {0, 1, 2}
    q = triangulate_lines(scene.P, scene.segments, scene.visible, "qlin2")
    given = bundle_adjust_lines(scene.P, scene.segments, scene.visible, q.lines,
                                LineBAOptions(camera_model="projective"))
    assert res.rms_px <= given.rms_px * 1.001
    with pytest.raises(InputError, match="out of range"):
        lines_from_scratch(scene.segments, scene.visible,
                           LinesFromScratchOptions(trifocal=TrifocalOptions(initial_triplet=(0, 1, 6))))
    with pytest.raises(InputError, match="distinct"):
        TrifocalOptions(initial_triplet=(1, 1, 2))


@pytest.mark.slow
def test_triplet_multistart_escapes_the_all_lines_basin(shared_data):
    """VGG corridor views 0, 1, 2 (69 lines, 3 views): the tensor of all lines leads the MLE into a poor local
    minimum (0.0745 px; from the given cameras 0.0681 px); starts from tensors of random 30-line subsets reach
    lower ones (measured: 0.0694 px with 6 starts, 0.0610 px best of 20). The kept start is the best one tried
    and the final MLE is clearly below the all-lines chain's."""
    data = read_vgg_lines(shared_data / "vgg" / "corridor")
    seg, vis = data.segments[:, :3], data.visible[:, :3]
    plain = lines_from_scratch(seg, vis)
    multi = lines_from_scratch(seg, vis, LinesFromScratchOptions(restarts=6, restart_lines=30, seed=0))
    assert plain.rms_initial_triplet_px is None
    assert multi.rms_initial_triplet_px <= multi.rms_initial_all_lines_px
    q = triangulate_lines(data.P[:3], seg, vis, "qlin2")
    given = bundle_adjust_lines(data.P[:3], seg, vis, q.lines, LineBAOptions(camera_model="projective"))
    assert plain.rms_px > given.rms_px * 1.05                  # the known local minimum of the plain chain
    assert multi.rms_px < 0.96 * plain.rms_px
    with pytest.raises(InputError):
        LinesFromScratchOptions(restarts=-1)
    with pytest.raises(InputError):
        LinesFromScratchOptions(restart_lines=12)


def test_chain_accepts_given_initial_cameras():
    """cameras_from_lines(initial=...) starts the chain from the given cameras of the initial triplet: with the
    true cameras (noise-free lines) the registered cameras reproject every line exactly."""
    scene = simulate_line_scene(LineSceneOptions(n_lines=30, n_views=5, noise_px=0.0, seed=4))
    cams = cameras_from_lines(scene.segments, scene.visible, initial=(scene.P[:3], 0.0))
    tri = triangulate_lines(cams.P, scene.segments, scene.visible, "qlin2")
    assert np.max(tri.rms_px) < 1e-6
    P, residual = triplet_cameras(scene.segments, scene.visible, (0, 1, 2))
    assert P.shape == (3, 3, 4) and residual < 1e-9
    with pytest.raises(InputError):
        cameras_from_lines(scene.segments, scene.visible, initial=(scene.P[:2], 0.0))
