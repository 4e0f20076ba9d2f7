"""OmniSfM core: autocalibration and structure from motion of very wide cameras (fish-eye lenses of 180
degrees and more, catadioptric cameras) after Mičušík & Pajdla, TPAMI 2006. numpy, scipy and OpenCV only
(no Qt, no VTK).

The entry points below are imported on first use (PEP 562), so ``import core`` stays cheap. Units: pixels
for image coordinates (x right, y down), radians for angles (names ending in ``_deg`` say degrees), unit
rays in the camera frame with z along the optical axis (a ray at theta from it is seen at the precalibrated
radius r with theta = theta(r)); poses are cam_from_world (X_cam = R X_world + t) or cam2_from_cam1.

Projects
    :func:`load_project`, :func:`save_project`, :func:`new_project`, :func:`import_images`,
    :func:`read_image`
Cameras
    :func:`detect_view_field` (the view-field ellipse of an image), :class:`ViewField`,
    :func:`make_model` (a camera model of the registry), :class:`Camera` (a model with parameters in a
    view field: pixels <-> unit rays)
Calibration and reconstruction
    :func:`autocalibrate_images` (two images), :func:`autocalibrate_two_view` (tentative matches),
    :class:`TwoViewOptions` (e.g. the assumed pixel noise), :func:`reconstruct_project` (many views of a
    project)
Export
    :func:`write_ply`, :func:`write_obj`
Synthetic data
    :func:`box_room` (a scene), :func:`make_two_view` (two views of it with tentative matches)

Errors are :class:`InputError` (bad input; the message names the value) and :class:`EstimationError`
(an estimation failed). docs/library.md shows a calibration and a reconstruction in a dozen lines.
"""

from core.errors import EstimationError, InputError, OmniSfmError
from core.lazy_exports import lazy_getattr

__version__ = "0.1.0"

_LAZY = {
    "load_project": "io.project", "save_project": "io.project", "new_project": "io.project",
    "import_images": "io.project", "read_image": "io.images",
    "detect_view_field": "viewfield.detect", "ViewField": "viewfield.precalibration",
    "make_model": "cameras.registry", "Camera": "cameras.base",
    "autocalibrate_images": "pipeline.two_view.autocalibrate",
    "autocalibrate_two_view": "pipeline.two_view.autocalibrate", "TwoViewOptions": "pipeline.two_view.autocalibrate",
    "reconstruct_project": "pipeline.multi_view.sequence_project",
    "write_ply": "io.export", "write_obj": "io.export",
    "box_room": "synthetic.scenes", "make_two_view": "synthetic.matches",
}

__all__ = sorted(["EstimationError", "InputError", "OmniSfmError", *_LAZY])
__getattr__ = lazy_getattr(__name__, _LAZY)
