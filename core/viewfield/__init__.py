"""The view field: the ellipse bounding the image of a wide-angle camera, its fit and detection,
and the precalibration of Mičušík–Pajdla §3.2 (eq. 4)."""

from core.viewfield.detect import DetectionResult, DetectOptions, detect_view_field
from core.viewfield.fit import conic_to_view_field, ellipse_distances, fit_circle, fit_ellipse
from core.viewfield.overlay import overlay, to_display
from core.viewfield.precalibration import ViewField, ViewFieldError

__all__ = ["DetectOptions", "DetectionResult", "ViewField", "ViewFieldError", "conic_to_view_field",
           "detect_view_field", "ellipse_distances", "fit_circle", "fit_ellipse", "overlay", "to_display"]
