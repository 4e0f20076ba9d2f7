"""Many-view self-calibration of the real fish-eye of ../shared/data/omni/ocamcalib_fisheye2 (a subset of 4
images that match well), against the OCamCalib calibration shipped beside the images.

Measured (bench/fisheye2_sequence.py, all 15 images, 19 pairs, one global bundle adjustment, converged):
theta(r) - OCamCalib has a median |error| of 0.36 deg over the pixels with r <= 0.95 r_max (max 2.18, in the
outermost ring), 0.31 deg with max 0.91 deg for r <= 0.85 r_max; RMS reprojection 0.60 px. 4-image subsets
(files 2, 3, 9, 4 and 6, 7, 8, 15 in both match directions) gave medians 0.16-0.58 deg and maxima for
r <= 0.85 r_max of 0.79-1.53 deg; this test's own run: median 0.40 deg, max 0.87 deg, RMS 0.49 px.
"""

from __future__ import annotations

import numpy as np
import pytest

from core.features.guided import STRONG_FEATURES
from core.features.points import detect_features, match_features
from core.io.images import read_image
from core.pipeline.multi_view.sequence import SequenceOptions, reconstruct_sequence
from core.pipeline.two_view.autocalibrate import TwoViewOptions
from core.viewfield.detect import detect_view_field
from core.viewfield.precalibration import ViewField
from tests.core.pipeline.two_view.test_real_pairs import ocamcalib_theta

#: files in an order whose consecutive images match well (coherent matches 265, 365, 246 in the bench; the
#: full run's order holds 7-15-6-8 too)
FILES = (8, 15, 7, 6)
#: the full run's median |theta error| (0.31-0.36 deg) plus a margin of 0.39 deg for 4 views instead of 15: the
#: largest 4-image subset median measured (0.58 deg) with 0.17 deg to spare
MEDIAN_TOL_DEG = 0.75
#: the issue's tolerance, over the radii where the full run meets it with room (max 0.91 deg for r <= 0.85 r_max)
MAX_TOL_DEG = 1.5


@pytest.mark.slow
def test_subset_sequence_agrees_with_ocamcalib(shared_data):
    folder = shared_data / "omni" / "ocamcalib_fisheye2"
    images = [read_image(folder / f"Fisheye2_{k}.jpg") for k in FILES]
    vfs = [detect_view_field(im).view_field for im in images]
    # one lens: the mean of the detections (they agree within 2 px in centre and radius)
    vf = ViewField(tuple(np.mean([v.center for v in vfs], axis=0)), tuple(np.mean([v.semi_axes for v in vfs], axis=0)),
                   0.0)
    feats = [detect_features(im, vf, STRONG_FEATURES) for im in images]
    n = len(FILES)
    pairs = [(k, k + 1, match_features(feats[k], feats[k + 1], STRONG_FEATURES).xy) for k in range(n - 1)]
    pairs += [(k, k + 2, match_features(feats[k], feats[k + 2], STRONG_FEATURES).xy) for k in range(n - 2)]
    options = SequenceOptions(camera="fisheye", two_view=TwoViewOptions(sigma_px=1.0), closed=False)
    result = reconstruct_sequence(pairs, n, vf, (748, 480), 180.0, options)

    final = [s for s in result.steps if s["name"].startswith("global bundle adjustment")][-1]
    assert final["termination"] != "max_iterations", final
    assert result.n_images == n
    assert result.rms_reprojection_px <= 0.6
    assert result.observation_inlier.sum() >= 1000  # the bench: 1667 inlier observations

    cam = result.camera
    xs, ys = np.meshgrid(np.arange(0, 748, 4.0), np.arange(0, 480, 4.0))
    px = np.column_stack([xs.ravel(), ys.ravel()])
    r = np.linalg.norm(cam.view_field.to_precalibrated(px), axis=1)
    px, r = px[r <= 0.95 * cam.r_max], r[r <= 0.95 * cam.r_max]
    theta = np.arccos(np.clip(cam.pixels_to_rays(px)[:, 2], -1.0, 1.0))
    err = np.degrees(np.abs(theta - ocamcalib_theta(px, folder / "calib_results.txt")))
    assert np.median(err) <= MEDIAN_TOL_DEG
    assert err[r <= 0.85 * cam.r_max].max() <= MAX_TOL_DEG
