"""The 3D pane draws a camera rig as one body per frame: each lens's frustum and the baseline joining the lenses
(the rendered stereo rig's truth, ``core/synthetic/rig_render.py``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.io.export import FRUSTUM_EDGES
from core.pipeline.rig.rig_project import rig_bodies
from core.scene.project import ImageInfo, Project, Reconstruction
from core.scene.rig import RigFrame
from core.synthetic.rig_render import rig_poses, stereo_rig
from tests.conftest import screenshot_folder
from tests.gui.test_scene_view import view  # noqa: F401  (the pane fixture)
from widgets.scene_view import rig_body_segments

pytestmark = pytest.mark.gui


def rig_project(n_frames: int = 4) -> Project:
    """A project of ``n_frames`` side-by-side frames posed by the truth (sensor 0's pose per image), with points
    on the room's walls."""
    rig = stereo_rig()
    poses = rig_poses(n_frames)
    images = tuple(ImageInfo(f"f{k}.png", (640, 240)) for k in range(n_frames))
    rng = np.random.default_rng(0)
    points = rng.uniform([-3, -1.5, -2.5], [3, 1.5, 2.5], (300, 3))
    points[:, 0] = np.where(rng.random(300) < 0.5, -3.0, 3.0)
    rec = Reconstruction(tuple(poses), np.ones(n_frames, bool), points, np.full((300, 3), 180, np.uint8),
                         np.arange(300, dtype=np.int64))
    return replace(Project("rig", images), rig=rig, rig_frames=tuple(RigFrame((im.path,)) for im in images),
                   reconstruction=rec)


def test_one_body_per_frame_joins_the_lens_centres():
    project = rig_project()
    bodies = rig_bodies(project)
    assert len(bodies) == 4 and all(len(b) == 2 for b in bodies)
    starts, ends = rig_body_segments(bodies, 0.05)
    per_frame = 2 * len(FRUSTUM_EDGES) + 1                    # two frusta and one baseline
    assert len(starts) == 4 * per_frame
    truth = stereo_rig().sensors[1].sensor_from_rig
    for f, pose in enumerate(rig_poses(4)):
        baseline = slice(f * per_frame + 2 * len(FRUSTUM_EDGES), (f + 1) * per_frame)
        left, right = pose.center, (truth @ pose).center        # the true lens centres in the world
        np.testing.assert_allclose(starts[baseline][0], left, atol=1e-12)
        np.testing.assert_allclose(ends[baseline][0], right, atol=1e-12)
        assert np.linalg.norm(right - left) == pytest.approx(0.12)


def test_a_project_without_a_rig_has_no_bodies():
    project = rig_project()
    assert rig_bodies(replace(project, rig=None, rig_frames=())) == []


@pytest.mark.vtk
def test_the_pane_draws_the_rig_and_hides_it_with_the_cameras(view):
    project = rig_project(6)
    view.show_reconstruction(project.reconstruction, fov_deg=200.0, rig_bodies=rig_bodies(project))
    actor = view.actors["rig_bodies"]
    assert actor.GetMapper().GetInput().GetNumberOfCells() == 6 * (2 * len(FRUSTUM_EDGES) + 1)
    assert actor.GetVisibility() and "cameras" not in view.actors       # the bodies hold the lenses' frusta
    path = view.save_screenshot(screenshot_folder() / "rig_scene_truth.png")
    assert path.stat().st_size > 10_000
    view.set_kind_visible("cameras", False)
    assert not actor.GetVisibility()
