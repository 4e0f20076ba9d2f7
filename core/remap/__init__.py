"""Using a calibration: virtual perspective, panorama, cylindrical and cube-map views of calibrated images.

``tables = remap_tables(camera, PerspectiveView(fov_deg=90, size=(1024, 768)), image_size)`` gives, for every
output pixel, the input pixel of its ray (float32 maps for ``cv2.remap`` and a mask of what the camera does not
see); ``remap_image(image, tables, method="lanczos")`` resamples an image through them with anti-aliasing where
the view shrinks it; ``cached_remap_tables`` / :class:`TablesCache` keep tables in memory and in ``.npz`` files.

- :mod:`core.remap.views`: the virtual cameras (rays of their pixels in the camera frame);
- :mod:`core.remap.tables`: rays -> input pixels through any central registry camera or a noncentral one;
- :mod:`core.remap.resample`: bilinear / Lanczos resampling, pyramid anti-aliasing;
- :mod:`core.remap.cache`: the caches and the ``.npz`` format of the tables.
"""

from core.remap.cache import TablesCache, cached_remap_tables, read_tables_npz, write_tables_npz
from core.remap.resample import METHODS, remap_image
from core.remap.tables import NoncentralCamera, RemapError, RemapTables, remap_tables, tables_key
from core.remap.views import (CubemapView, CylindricalView, EquirectangularView, PerspectiveView, ViewError,
                              view_from_dict)

__all__ = [
    "CubemapView", "CylindricalView", "EquirectangularView", "METHODS", "NoncentralCamera", "PerspectiveView",
    "RemapError", "RemapTables", "TablesCache", "ViewError", "cached_remap_tables", "read_tables_npz",
    "remap_image", "remap_tables", "tables_key", "view_from_dict", "write_tables_npz",
]
