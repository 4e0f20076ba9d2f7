"""Concrete camera models, one module per family; importing this package registers them all.

Registry names: equiangular, fisheye_linear, fisheye_linear_inv, fisheye_rational,
fisheye_rational_1p, fisheye_asin, fisheye_asin_1p (Mičušík–Pajdla eqs. 15–17), paracatadioptric
(§4.1.1), hyperbolic (unified sphere model), spherical (§5.1, approximate central), and the
non-paper lenses equisolid, stereographic, kannala_brandt, perspective, division.
"""

from core.cameras.models import (  # noqa: F401  (imports register the models)
    classic_lenses,
    fisheye_asin,
    fisheye_linear,
    fisheye_rational,
    hyperbolic,
    kannala_brandt,
    paracatadioptric,
    perspective,
    spherical,
)
