"""The camera-model registry: name -> model class, and (de)serialisation of cameras."""

from __future__ import annotations


import numpy as np

from core.cameras.base import Camera, CameraModelError, RadialModel
from core.viewfield.precalibration import ViewField

_REGISTRY: dict[str, type[RadialModel]] = {}


def register(cls: type[RadialModel]) -> type[RadialModel]:
    """Class decorator: add a model class to the registry under ``cls.name``."""
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise CameraModelError(f"camera model name {cls.name!r} registered twice")
    _REGISTRY[cls.name] = cls
    return cls


def model_names() -> list[str]:
    _load_all()
    return sorted(_REGISTRY)


def model_class(name: str) -> type[RadialModel]:
    _load_all()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise CameraModelError(
            f"unknown camera model {name!r}; known: {', '.join(sorted(_REGISTRY))}") from None


def make_model(name: str, **constants) -> RadialModel:
    """The camera model ``name`` (one of :func:`model_names`) with its constants.

    Parameters
    ----------
    name : str
        E.g. ``"fisheye_asin"`` (eq. 15), ``"paracatadioptric"``, ``"kannala_brandt"``, ``"equiangular"``.
    **constants
        The model's fixed values, e.g. ``theta_max`` (rad) and ``r_max`` (precalibrated px) of the
        equi-angular and the one-parameter models.

    Returns
    -------
    RadialModel
        theta(r, params) of the precalibrated radius r (px) in radians; combine it with parameters and a
        view field in a :class:`~core.cameras.base.Camera`. Raises CameraModelError for bad constants.
    """
    cls = model_class(name)
    try:
        return cls(**constants)
    except TypeError as exc:
        raise CameraModelError(f"bad constants for camera model {name!r}: {exc}") from None


def camera_from_dict(d: dict) -> Camera:
    """Inverse of :meth:`Camera.to_dict`."""
    if not isinstance(d, dict):
        raise CameraModelError(f"camera must be an object, got {type(d).__name__}")
    for key in ("model", "params", "view_field"):
        if key not in d:
            raise CameraModelError(f"camera is missing {key!r}")
    model = make_model(d["model"], **(d.get("constants") or {}))
    params = d["params"]
    if isinstance(params, dict):
        missing = [n for n in model.param_names if n not in params]
        if missing:
            raise CameraModelError(f"camera {d['model']!r} params missing {missing}")
        vec = [params[n] for n in model.param_names]
    else:
        vec = params
    try:
        arr = np.asarray(vec, dtype=float)
    except (TypeError, ValueError):
        raise CameraModelError(f"camera params must be numbers, got {params!r}") from None
    return Camera(model, arr, ViewField.from_dict(d["view_field"]))


def _load_all() -> None:
    """Import every model module so that its @register decorators run."""
    from core.cameras import models  # noqa: F401  (side effect: registration)


