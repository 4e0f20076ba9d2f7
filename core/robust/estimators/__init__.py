"""The estimators of OmniSfM, one module each, all following the protocol of :mod:`core.robust.estimator`.

* :class:`EssentialOnRaysEstimator` (:mod:`~core.robust.estimators.essential_on_rays`) -- E by the linear
  8-point algorithm on unit rays (eq. 10), residual the square root of eq. (11), radians;
* :class:`HomographyOnRaysEstimator` (:mod:`~core.robust.estimators.homography_on_rays`) -- a ray
  homography q2 ∝ H q1 (a scene plane), residual an angle;
* :class:`ParacatadioptricEstimator`, :class:`RadialQepEstimator`
  (:mod:`~core.robust.estimators.autocalibration`) -- camera parameters and E at once from the 9-point
  PEP (eqs. 12-14) and the 9- / 15-point QEP (eqs. 19-21) of :mod:`core.solvers`;
* :class:`AbsolutePoseOnRaysEstimator` (:mod:`~core.robust.estimators.absolute_pose_on_rays`) -- the
  cam_from_world of a calibrated camera from rays and world points (P3P on rays), residual an angle;
* :class:`PixelScaledEstimator` (:mod:`~core.robust.estimators.pixel_scaled`) -- an autocalibration
  estimator's residuals in pixels under each candidate's own camera.

Each class is imported on first use (PEP 562): the autocalibration estimators pull in the solvers.
"""

from core.lazy_exports import lazy_getattr

_LAZY = {
    "AbsolutePoseOnRaysEstimator": "absolute_pose_on_rays",
    "EssentialOnRaysEstimator": "essential_on_rays",
    "HomographyOnRaysEstimator": "homography_on_rays",
    "ParacatadioptricEstimator": "autocalibration",
    "RadialQepEstimator": "autocalibration",
    "RANSAC_OPTIONS": "autocalibration",
    "PixelScaledEstimator": "pixel_scaled",
}

__all__ = sorted(_LAZY)
__getattr__ = lazy_getattr(__name__, _LAZY)
