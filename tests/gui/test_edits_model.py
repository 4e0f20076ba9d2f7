"""The Qt-free edits behind the editor: the inlier mask stays aligned, residuals when known."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app import edits
from core.scene.tracks import TrackError, Tracks
from tests.core.project_samples import full_project, test_model  # noqa: F401


def test_mask_follows_deletes_moves_and_additions(tmp_path, test_model):
    p = full_project(tmp_path / "p")
    inlier = np.arange(len(p.points)) % 4 != 0
    p = replace(p, point_inlier=inlier)
    q = edits.delete_point_tracks(p, [3])
    keep = p.points.track_column != 3
    np.testing.assert_array_equal(q.point_inlier, inlier[keep])
    np.testing.assert_array_equal(q.points.obs, p.points.obs[keep])
    q = edits.move_point(q, 4, 1, (10.0, 11.0))
    np.testing.assert_array_equal(q.point_inlier, inlier[keep])
    q, tid = edits.add_point_track(q, {0: (1.0, 2.0), 2: (3.0, 4.0)})
    assert tid == 10 and q.point_inlier[-2:].all() and len(q.point_inlier) == len(q.points)
    q, ids = edits.add_matches(q, 0, 1, np.array([[1.0, 2, 3, 4], [5, 6, 7, 8]]))
    assert q.point_inlier is None and list(ids) == [11, 12]
    with pytest.raises(TrackError):
        edits.add_point_track(q, {0: (1.0, 2.0)})
    with pytest.raises(TrackError):
        edits.delete_point_tracks(q, [99])


def test_pair_rows_residuals_are_reprojection_distances(tmp_path, test_model):
    p = full_project(tmp_path / "p")
    cam, rec = p.calibration, p.reconstruction
    # put every observation of images 0 and 1 at the reprojection of its 3D point plus (3, 4) px
    rows = []
    for image in (0, 1):
        R, t = rec.cams_from_world[image].R, rec.cams_from_world[image].t
        px, vis = cam.rays_to_pixels(rec.points3d @ R.T + t)
        for k, tid in enumerate(rec.point_track_ids):
            if vis[k]:
                rows.append([tid, image, px[k, 0] + 3.0, px[k, 1] + 4.0])
    p = replace(p, points=Tracks(np.array(rows)), point_inlier=None)
    pr = edits.pair_rows(p, 0, 1)
    assert len(pr) > 0
    np.testing.assert_allclose(pr.residual, 5.0, atol=1e-6)
    no_rec = edits.pair_rows(replace(p, reconstruction=None), 0, 1)
    assert np.isnan(no_rec.residual).all() and no_rec.inlier is None
