"""The cube-map resolution of the rendered lens zoo (core/synthetic/lens_zoo.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.errors import InputError
from core.synthetic.lens_zoo import MIN_FACE, cubemap_face_size, lens_zoo, render_lens_views
from core.viewfield.precalibration import ViewField


def test_the_cube_map_samples_at_least_as_finely_as_the_lens():
    """A linear 200 deg fish-eye (θ = a r) of r_max = 210 px has 1 / a = 120 px/rad along the radius and, at its
    rim (θ = 100 deg), 210 / sin(100 deg) = 213 px/rad across it: a face of S px has S / 2 px/rad at its centre,
    so S = 512 (256 would give 128 px/rad). The same lens at half the size needs half the face; a small lens
    gets MIN_FACE."""
    def lens(r_max):
        return Camera(make_model("fisheye_linear"), np.array([math.radians(100.0) / r_max]),
                      ViewField.circle(300.0, 200.0, r_max))

    assert cubemap_face_size(lens(210.0)) == 512
    assert cubemap_face_size(lens(105.0)) == 256
    assert cubemap_face_size(lens(20.0)) == MIN_FACE


def test_a_face_size_below_8_px_is_refused():
    case = lens_zoo(160)[0]
    with pytest.raises(InputError, match="face_size"):
        render_lens_views(case, n_views=1, face_size=4)


def test_supersampled_views_converge_to_the_area_average_of_the_pixel():
    """With k x k rays per pixel a zoo view approaches the converged (k = 6) render: one ray per pixel samples the
    2-3 times finer cube map and aliases (1.7 grey levels RMS at 320 px, circle inside), the box average of 2 x 2 rays
    leaves about a quarter of it (the aliased residual of a k x k mean falls as 1 / k²); no sensor noise."""
    case = lens_zoo(320)[0]
    views = {k: render_lens_views(case, n_views=1, seed=3, noise_grey=0.0, supersample=k)[0].astype(float)
             for k in (1, 2, 6)}
    rms = {k: float(np.sqrt(np.mean((views[k] - views[6]) ** 2))) for k in (1, 2)}
    assert rms[1] > 0.5, rms           # one ray per pixel does alias
    assert rms[2] < rms[1] / 2, rms    # and averaging over the pixel removes most of it
