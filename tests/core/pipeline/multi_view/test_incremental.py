"""The incremental structure (core/pipeline/multi_view/incremental.py) on a synthetic turntable of 7 fish-eye
views of 183 deg with 20 % outliers: every image registered by absolute pose on rays, the poses and the lens
against the truth."""

from __future__ import annotations

import math

import numpy as np

from core.geometry.rotations import angle_between_rotations
from core.geometry.transforms import relative_pose
from core.pipeline.multi_view.incremental import reconstruct_incremental
from core.pipeline.multi_view.sequence import SequenceOptions
from core.pipeline.two_view.autocalibrate import TwoViewOptions
from tests.core.pipeline.multi_view.test_sequence_order import N, SIZE, VF, lens, synthetic_matches

OPTIONS = SequenceOptions(camera="fisheye", seed=0, two_view=TwoViewOptions(sigma_px=0.5), structure="incremental")


def test_every_turntable_view_is_registered_with_the_true_pose_and_lens():
    matches, truth = synthetic_matches(list(range(N)))
    result = reconstruct_incremental(matches, N, [VF] * N, SIZE, 183.0, OPTIONS)
    assert result.n_images == N
    registered = [s for s in result.steps if "registered (P3P" in s["name"]]
    assert len(registered) == N - 2                      # one pair calibrated, the other five registered
    assert len([s for s in result.steps if "two-view autocalibration" in s["name"]]) == 1
    # rotations between every two views against the turntable's (sigma 0.5 px over hundreds of points per view:
    # a few hundredths of a degree; 0.1 deg is what a wrong registration could not reach)
    worst = max(math.degrees(float(angle_between_rotations(relative_pose(result.poses[a], result.poses[b]).R,
                                                           relative_pose(truth[a], truth[b]).R)))
                for a in range(N) for b in range(a + 1, N))
    assert worst < 0.1
    # the world is image 0's frame with the baseline of images 0 and 1 of length 1
    assert np.allclose(result.poses[0].R, np.eye(3)) and np.allclose(result.poses[0].t, 0.0)
    assert abs(np.linalg.norm(result.poses[1].center) - 1.0) < 1e-9
    # theta(r) of the lens to 0.95 r_max, at least as good as the pairwise structure on these same matches: it
    # reaches 0.64 deg at the rim (fisheye_asin; this rational lens is not one of the family's models), the
    # incremental one 0.43 deg (Kannala-Brandt); a lens off by a wrong registration is off by degrees
    r = np.linspace(0.0, 0.95 * VF.r_max, 100)
    err = np.degrees(np.abs(result.camera.theta_of_r(r) - lens().theta_of_r(r)))
    assert err.max() < 0.6, err.max()
    assert result.rms_reprojection_px < 0.6              # sigma 0.5 px
    assert result.observation_inlier.sum() >= 0.7 * len(result.tracks.obs)
