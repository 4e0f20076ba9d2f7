"""Camera models: the radial-model base, the registry of concrete models, and OpenCV conversion.

``make_model(name, **constants)`` builds any registered model (see ``model_names()``);
``Camera(model, params, view_field)`` maps pixels <-> unit rays.
"""

from core.cameras.base import (
    Camera,
    CameraModelError,
    RadialModel,
    precalibrated_from_rays,
    rays_from_precalibrated,
)
from core.cameras.registry import camera_from_dict, make_model, model_class, model_names, register

__all__ = [
    "Camera",
    "CameraModelError",
    "RadialModel",
    "camera_from_dict",
    "cam_from_opencv",
    "fit_model",
    "from_opencv_fisheye",
    "make_model",
    "model_class",
    "model_names",
    "precalibrated_from_rays",
    "rays_from_precalibrated",
    "register",
    "to_opencv_fisheye",
]


def __getattr__(name: str):
    # the OpenCV conversion imports cv2 and scipy.optimize: load it on first use only
    if name in ("cam_from_opencv", "fit_model", "from_opencv_fisheye", "to_opencv_fisheye"):
        from core.cameras import opencv_fisheye

        return getattr(opencv_fisheye, name)
    raise AttributeError(f"module 'core.cameras' has no attribute {name!r}")
