"""Step 7 of the line stage (core/pipeline/lines/multi_view_lines.py, adjust_with_points): the points and the lines
adjusted together, kept only when the points are not worse by their own criteria, and the lines' verdict."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.cameras.base import Camera
from core.geometry.transforms import Rigid3
from core.optim.sphere_line_ba import (SphereLineBAOptions, bundle_adjust_sphere_lines, ray_pixel_jacobians)
from core.pipeline.lines.multi_view_lines import (JOINT_POINT_RMS_SLACK, LineReconstruction, PointAdjustment,
                                                  adjust_with_points, stage_verdict)
from core.scene.project import ImageInfo, Project, Reconstruction
from core.scene.tracks import LineTracks, Tracks
from core.solvers.sphere_line_triangulation import RayObservations, triangulate_lines_from_rays
from tests.core.sphere_line_scenes import fisheye_camera, make_scene

SIGMA = 0.5


def _project(scene) -> Project:
    """A reconstructed project of the scene's views: its camera, poses and noisy point tracks, the points at the
    truth (the points-only adjustment starts there, as from the reconstruction)."""
    V = len(scene.R)
    images = tuple(ImageInfo(f"{k}.png", (1024, 1024), scene.camera.view_field) for k in range(V))
    obs = scene.point_obs[:, [1, 0, 2, 3]]
    rec = Reconstruction(tuple(Rigid3(R, t) for R, t in zip(scene.R, scene.t)), np.ones(V, bool),
                         scene.points.copy(), np.zeros((len(scene.points), 3), np.uint8),
                         np.arange(len(scene.points), dtype=np.int64))
    return Project("synthetic", images, calibration=scene.camera, points=Tracks(obs), reconstruction=rec)


def _lines_of(scene, camera: Camera) -> LineReconstruction:
    """The scene's line observations as the line stage leaves them (steps 4-6): measured edge pixels, one track
    row per (line, view) with its first and last pixel, the lines adjusted with the poses fixed under ``camera``."""
    o = scene.obs
    rays, J = ray_pixel_jacobians(camera, scene.pixels)
    obs = RayObservations(o.line, o.view, rays, J)
    start = triangulate_lines_from_rays(scene.R, scene.t, obs).lines
    lines = bundle_adjust_sphere_lines(scene.R, scene.t, obs, start, SphereLineBAOptions(refine_poses=False))
    rows = []
    for m in range(len(lines.lines)):
        for v in np.unique(o.view[o.line == m]):
            px = scene.pixels[(o.line == m) & (o.view == v)]
            rows.append([m, v, *px[0], *px[-1]])
    L = len(lines.lines)
    return LineReconstruction(np.zeros((L, 6)), lines.lines, np.arange(L), np.full(L, lines.rms),
                              np.bincount(np.array(rows)[:, 0].astype(int)), LineTracks(np.array(rows, float)),
                              {"residual": 0, "weak_geometry": 0, "behind_camera": 0}, np.zeros(len(scene.R), int),
                              {}, lines.rms, L, 0.0, np.arange(L), np.bincount(o.line),
                              np.column_stack([o.line, o.view, scene.pixels]).astype(float))


ADJUSTMENT = PointAdjustment(sigma_px=SIGMA)


@pytest.fixture(scope="module")
def scene():
    return make_scene(fisheye_camera(), sigma=SIGMA)


def test_lines_that_agree_with_the_points_are_adjusted_with_them(scene):
    project = _project(scene)
    lines = _lines_of(scene, scene.camera)
    updated, result = adjust_with_points(project, lines, ADJUSTMENT)
    joint = result.joint
    assert joint["kept"], joint["reason"]
    # the points are not worse by their own measure, the lens moved by the noise of five views only
    assert joint["points_rms_px_after"] <= (1 + JOINT_POINT_RMS_SLACK) * joint["points_rms_px_before"]
    assert joint["theta_change_deg"] < 0.1
    # the project holds the joint result: poses, points, lens and the segments of the adjusted lines
    assert not np.allclose(updated.reconstruction.points3d, project.reconstruction.points3d)
    assert not np.allclose(updated.reconstruction.translations(), project.reconstruction.translations())
    assert updated.calibration.params[0] != project.calibration.params[0]
    assert np.array_equal(updated.reconstruction.lines3d, result.segments)
    # each segment lies on its adjusted line: both end points at distance ~0 from it
    a, b = result.lines[:, :3], result.lines[:, 3:]
    for X in (result.segments[:, :3], result.segments[:, 3:]):
        assert np.allclose(np.cross(X, b) - a, 0.0, atol=1e-9)
    # the lines' pixel residuals at their noise (the first-order distance of a pixel with noise SIGMA per axis)
    assert 0.8 * SIGMA < result.overall_rms_px < 1.05 * SIGMA
    verdict = stage_verdict(result, ADJUSTMENT)
    assert verdict.status == "good", verdict.reasons


def test_lines_seen_through_another_lens_are_refused_and_the_points_stay(scene):
    """Edge pixels of a lens 3 % longer than the points' (e.g. a biased edge detector): adjusting them together
    would move θ(r); the points-only result stays, the record and the verdict say so."""
    wrong = Camera(scene.camera.model, scene.camera.params * np.array([1.03, 1.0]), scene.camera.view_field)
    other = make_scene(wrong, sigma=SIGMA)
    project = _project(scene)
    lines = _lines_of(other, scene.camera)
    updated, result = adjust_with_points(project, lines, ADJUSTMENT)
    assert not result.joint["kept"]
    assert "points-only result is kept" in result.joint["reason"] and "θ(r) would move" in result.joint["reason"]
    assert updated is project and result.lines is lines.lines
    verdict = stage_verdict(result, ADJUSTMENT)
    assert verdict.status == "doubtful"
    assert any("the lines disagree with the points" in r for r in verdict.reasons)


def test_a_joint_adjustment_that_does_not_converge_is_refused_without_its_refit(scene):
    """Allowed one iteration per pass, the robust pass stops at its cap away from the joint optimum: the refit is
    not run (one iteration in all), the record says it did not converge and the points-only result stays."""
    project = _project(scene)
    lines = _lines_of(scene, scene.camera)
    updated, result = adjust_with_points(project, lines, replace(ADJUSTMENT, max_iterations=1))
    joint = result.joint
    assert joint["iterations"] == 1 and joint["converged"] is False
    assert not joint["kept"] and "did not converge within 1 iterations" in joint["reason"]
    assert updated is project and result.lines is lines.lines
    # with the default cap the same lines converge and are kept (test above)
    _, default = adjust_with_points(project, lines, ADJUSTMENT)
    assert default.joint["converged"] is True and default.joint["kept"]


def test_no_lines_no_joint_adjustment(scene):
    project = _project(scene)
    empty = replace(_lines_of(scene, scene.camera), segments=np.zeros((0, 6)), lines=np.zeros((0, 6)),
                    track_ids=np.zeros(0, np.int64))
    updated, result = adjust_with_points(project, empty, ADJUSTMENT)
    assert updated is project and not result.joint["kept"]
    assert stage_verdict(result, ADJUSTMENT).status == "failed"


def test_the_lines_row_of_the_table_is_judged_by_the_stage_verdict():
    """The walkthrough's Lines row (the step table's last) carries the stage's verdict, as RESULT.json does."""
    from types import SimpleNamespace

    from core.pipeline.two_view.hierarchy import TWO_VIEW_STEPS, step_by_key
    from core.pipeline.two_view.judges import judge_lines
    from core.pipeline.verdict import Verdict

    assert TWO_VIEW_STEPS[-1].key == "lines" and step_by_key("lines").judge is judge_lines
    after = SimpleNamespace(lines=(None, {"lines3d": 3, "lines": {"verdict": {"status": "doubtful",
                                                                              "reasons": ["the lines disagree"]}}}))
    assert judge_lines(None, after, None) == Verdict("doubtful", ("the lines disagree",))
    failed = SimpleNamespace(lines=(None, {"lines3d": 0, "lines": {"lines3d": 0, "error": "no arcs"}}))
    assert judge_lines(None, failed, None) == Verdict("failed", ("the line stage failed: no arcs",))


def test_points_seen_once_refuse_the_joint_adjustment_by_name(scene):
    """Every point observed in one view only (e.g. a project whose point tracks were cut to singletons): the
    joint adjustment is refused with the reason, and the project stays as it was (before, the reason's exception
    was not imported and the app showed a NameError)."""
    project = _project(scene)
    obs = project.points.obs
    first = np.unique(obs[:, 0], return_index=True)[1]          # one observation per track
    single = replace(project, points=Tracks(obs[np.sort(first)]))
    updated, result = adjust_with_points(single, _lines_of(scene, scene.camera), ADJUSTMENT)
    assert updated is single and not result.joint["kept"]
    assert "no reconstructed point is seen twice" in result.joint["reason"], result.joint["reason"]


def test_measured_weights_give_lines_through_another_lens_less_weight(scene):
    """With ``joint_line_weighting="measured"`` the edge pixels are weighted by their noise measured against the
    points': the right lines weigh as a point coordinate (independent noise SIGMA on both), lines seen through a
    lens 3 % longer carry an error shared along each arc (the lens's) and weigh less; still refused by the guard."""
    from core.cameras.base import Camera as _Camera
    from core.pipeline.lines.multi_view_lines import LineStageOptions

    measured = LineStageOptions(joint_line_weighting="measured")
    project = _project(scene)
    _, right = adjust_with_points(project, _lines_of(scene, scene.camera), ADJUSTMENT, measured)
    wrong = _Camera(scene.camera.model, scene.camera.params * np.array([1.03, 1.0]), scene.camera.view_field)
    _, result = adjust_with_points(project, _lines_of(make_scene(wrong, sigma=SIGMA), scene.camera), ADJUSTMENT,
                                   measured)
    assert right.joint["kept"] and 0.9 < right.joint["line_weight_min"] <= right.joint["line_weight_max"] < 1.1
    assert result.joint["line_arc_noise_px"] > 0.3 > right.joint["line_arc_noise_px"]
    assert result.joint["line_weight_max"] < 0.6
    assert not result.joint["kept"] and "θ(r) would move" in result.joint["reason"]


def test_unknown_joint_weighting_is_refused_by_name():
    from core.errors import InputError
    from core.pipeline.lines.multi_view_lines import LineStageOptions

    with pytest.raises(InputError, match="joint_line_weighting"):
        LineStageOptions(joint_line_weighting="guessed")
