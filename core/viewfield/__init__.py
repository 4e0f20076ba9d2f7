"""The view field: the ellipse bounding the image of a wide-angle camera (and a mirror's inner ellipse, the
camera's own reflection), its fit and detection, and the precalibration of Mičušík–Pajdla §3.2 (eq. 4).

Only the precalibration is imported eagerly (every camera needs it); detection, fitting and overlays
are loaded on first use (PEP 562), so a command that never looks at an image does not pay for
scipy.ndimage / scipy.optimize at start-up.
"""

from importlib import import_module

from core.viewfield.precalibration import ViewField, ViewFieldError

_LAZY = {
    "DetectionResult": "detect", "DetectOptions": "detect", "detect_view_field": "detect",
    "conic_to_view_field": "fit", "ellipse_distances": "fit", "fit_circle": "fit", "fit_ellipse": "fit",
    "overlay": "overlay", "to_display": "overlay",
    "JointDetection": "joint", "detect_view_field_jointly": "joint", "lens_envelopes": "joint",
    "view_fields_to_use": "joint",
    "FamilyEvidence": "inner", "InnerBoundary": "inner", "InnerOptions": "inner", "detect_inner_boundary": "inner",
    "family_evidence": "inner", "with_inner_boundary": "inner",
}

__all__ = sorted(["ViewField", "ViewFieldError", *_LAZY])


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(import_module(f"core.viewfield.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'core.viewfield' has no attribute {name!r}")
