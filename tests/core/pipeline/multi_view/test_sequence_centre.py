"""The view-field centre freed in the many-view adjustments (``SequenceOptions.refine_centre``): a sequence given
a view field whose centre is 10 px off must end with the centre pulled back to the lens's, within the standard
deviation it reports, and say how far it moved (the step records read by
:func:`core.pipeline.multi_view.sequence_project._centre_refined`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.pipeline.multi_view.sequence import SequenceOptions, reconstruct_sequence
from core.pipeline.multi_view.sequence_project import _centre_refined
from core.pipeline.two_view.autocalibrate import TwoViewOptions
from core.synthetic import box_room, sequence_pairs, turntable
from core.viewfield.precalibration import ViewField

TRUE_VF = ViewField((500.0, 470.0), (450.0, 450.0), 0.0)
OFFSET = np.array([8.0, -6.0])          # px: the given view field's centre error, 2.2 % of r_max
N = 5

pytestmark = pytest.mark.slow          # four two-view autocalibrations and the sequence's adjustments


@pytest.fixture(scope="module")
def refined():
    lens = Camera(make_model("fisheye_linear"), [math.radians(95.0) / 450.0], TRUE_VF)
    poses = turntable(N, 0.3, 30.0)
    _, pairs = sequence_pairs(lens, poses, box_room(seed=3, n_surface=400, n_clutter=100), sigma=0.5,
                              outlier_fraction=0.1, pairs=[(k, k + 1) for k in range(N - 1)], max_inliers=250,
                              seed=4)
    given = ViewField.circle(*np.add(TRUE_VF.center, OFFSET), TRUE_VF.r_max)
    options = SequenceOptions(camera="fisheye", refine_centre=True, centre_prior_px=20.0, densify=False,
                              two_view=TwoViewOptions(polynomial=False))
    return reconstruct_sequence([(i, j, m) for i, j, m, _, _ in pairs], N, given, (1000, 940), 190.0, options)


def test_a_wrongly_centred_view_field_is_pulled_back_to_the_lens_centre(refined):
    error = float(np.hypot(*np.subtract(refined.camera.view_field.center, TRUE_VF.center)))
    start = float(np.hypot(*OFFSET))
    # 5 views of 250 inliers at sigma 0.5 px fix the centre to about a pixel; kept fixed it would stay 10 px off
    assert error < 0.25 * start, f"the refined centre stays {error:.2f} px from the lens centre (started {start:.1f})"
    std = np.asarray(_centre_refined(refined)["centre_std_px"], float)
    assert error < 3.0 * float(np.hypot(*std)), (f"the refined centre is {error:.2f} px off, more than 3 times the "
                                                 f"standard deviation {std} px it reports")


def test_the_move_and_its_standard_deviation_are_reported(refined):
    record = _centre_refined(refined)
    assert record is not None, "no global adjustment recorded a refined centre"
    start = float(np.hypot(*OFFSET))
    assert abs(record["centre_shift_px"] - start) < 0.25 * start, record
    std = np.asarray(record["centre_std_px"], float)
    assert np.all(std > 0) and np.all(std < 0.2 * start), f"the centre's standard deviation {std} px is not a determined one"
