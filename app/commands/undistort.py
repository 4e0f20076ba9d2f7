"""``omnisfm undistort (PROJECT_DIR | --calibration RESULT.json) IMAGES... --out DIR``: views of calibrated images.

Each image is resampled into one virtual camera (:mod:`core.remap`): ``--perspective`` (the default: ``--fov-deg``
horizontal field of view, ``--size WxH``, ``--yaw-deg`` / ``--pitch-deg`` / ``--roll-deg`` from the optical
axis), ``--equirect`` (a longitude-latitude panorama, ``--lat-min-deg`` / ``--lat-max-deg`` for a band),
``--cubemap`` (``--size`` the face size; ``--cube-layout faces``: six files, ``cross``: one) or ``--cylindrical``.
The calibration is the project's (``omnisfm reconstruct`` or the app saved it) or the ``camera`` of a RESULT.json
(``autocalibrate`` or ``reconstruct``). With a project and no IMAGES, every image of the project is undistorted.

Outputs, in DIR (created if missing): ``<image stem>_<view>.<png|jpg>`` (cube faces ``<stem>_cube_+x.png`` ...),
each written atomically; pixels the camera does not see are black (``--alpha``: transparent). ``--maps MAPS.npz``
also writes the remap tables (``map_x``, ``map_y`` float32 for ``cv2.remap``, ``mask``, ``scale``; format:
``core/remap/cache.py``). Exit 2 (one ``error:`` line naming the file or value) for a bad input, option or output
path; on a failure or interruption the files the run added to DIR are removed.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

KINDS = ("perspective", "equirect", "cubemap", "cylindrical")
DEFAULT_SIZES = {"perspective": "1024x768", "equirect": "4096x2048", "cubemap": "1024", "cylindrical": "2048x768"}
#: options that apply to one kind of view only (option -> the kinds)
VIEW_OPTIONS = {"fov_deg": ("perspective", "cylindrical"), "vfov_deg": ("cylindrical",),
                "lat_min_deg": ("equirect",), "lat_max_deg": ("equirect",), "cube_layout": ("cubemap",)}
JPEG_QUALITY = 95


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "undistort", help="perspective, panorama, cube-map or cylindrical views of calibrated images",
        description="Resample images of a calibrated camera into a virtual perspective camera, an "
                    "equirectangular panorama, a cube map or a cylinder (any camera model, also past 90 degrees).")
    p.add_argument("inputs", nargs="*", type=Path, metavar="PROJECT_DIR | IMAGE",
                   help="a project folder then its images (none: all of them), or with --calibration the images")
    p.add_argument("--calibration", type=Path, metavar="RESULT.json",
                   help="the camera of an autocalibrate or reconstruct RESULT.json instead of a project")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder of the output images")
    kind = p.add_mutually_exclusive_group()
    for name, text in (("perspective", "a pinhole camera (default)"), ("equirect", "a longitude-latitude panorama"),
                       ("cubemap", "six 90-degree faces"), ("cylindrical", "a cylinder about the vertical")):
        kind.add_argument(f"--{name}", dest="kind", action="store_const", const=name, help=text)
    p.set_defaults(kind="perspective")
    p.add_argument("--size", metavar="WxH", help="output size in pixels (cube map: the face size N); defaults: "
                   + ", ".join(f"{k} {v}" for k, v in DEFAULT_SIZES.items()))
    p.add_argument("--fov-deg", type=float, metavar="F",
                   help="horizontal field of view: perspective (default 90), cylindrical (default 360)")
    p.add_argument("--vfov-deg", type=float, metavar="F", help="cylindrical: vertical field of view (default 90)")
    p.add_argument("--lat-min-deg", type=float, metavar="D", help="equirect: bottom latitude (default -90)")
    p.add_argument("--lat-max-deg", type=float, metavar="D", help="equirect: top latitude (default 90)")
    p.add_argument("--cube-layout", choices=("faces", "cross"), help="cubemap: six files (default) or one cross")
    for axis, text in (("yaw", "to the right"), ("pitch", "upwards"), ("roll", "counter-clockwise on screen")):
        p.add_argument(f"--{axis}-deg", type=float, default=0.0, metavar="D",
                       help=f"turn the view {text} (degrees, default 0)")
    p.add_argument("--interpolation", choices=("bilinear", "lanczos"), default="bilinear",
                   help="resampling (default bilinear); both are anti-aliased where the view shrinks the image")
    p.add_argument("--no-antialias", action="store_true", help="sample the image directly even where it shrinks")
    p.add_argument("--format", choices=("png", "jpg"), default="png", help="output image format (default png)")
    p.add_argument("--alpha", action="store_true", help="PNG with the mask as alpha (unseen pixels transparent)")
    p.add_argument("--maps", type=Path, metavar="MAPS.npz", help="also write the remap tables")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)


def parse_size(text: str, kind: str) -> tuple[int, int] | int:
    """``--size``: 'WxH' -> (W, H); for a cube map 'N' -> N. InputError naming the value otherwise."""
    from core.errors import InputError

    if kind == "cubemap":
        if not re.fullmatch(r"[1-9][0-9]{0,5}", text):
            raise InputError(f"--size of a cube map must be the face size N in pixels (e.g. 1024), got {text!r}")
        return int(text)
    m = re.fullmatch(r"([1-9][0-9]{0,5})[xX]([1-9][0-9]{0,5})", text)
    if m is None:
        raise InputError(f"--size must be WIDTHxHEIGHT in pixels (e.g. 1024x768), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def build_view(args: argparse.Namespace):
    """The virtual camera of the command line (:mod:`core.remap.views`); InputError naming a bad option."""
    from core.errors import InputError
    from core.remap import CubemapView, CylindricalView, EquirectangularView, PerspectiveView

    kind = args.kind
    for option, kinds in VIEW_OPTIONS.items():
        if getattr(args, option) is not None and kind not in kinds:
            flag = "--" + option.replace("_", "-")
            raise InputError(f"{flag} applies to {' and '.join('--' + k for k in kinds)}, not --{kind}")
    size = parse_size(args.size or DEFAULT_SIZES[kind], kind)
    turn = dict(yaw_deg=args.yaw_deg, pitch_deg=args.pitch_deg, roll_deg=args.roll_deg)
    if kind == "perspective":
        return PerspectiveView(fov_deg=90.0 if args.fov_deg is None else args.fov_deg, size=size, **turn)
    if kind == "equirect":
        return EquirectangularView(size=size, lat_min_deg=-90.0 if args.lat_min_deg is None else args.lat_min_deg,
                                   lat_max_deg=90.0 if args.lat_max_deg is None else args.lat_max_deg, **turn)
    if kind == "cylindrical":
        return CylindricalView(size=size, hfov_deg=360.0 if args.fov_deg is None else args.fov_deg,
                               vfov_deg=90.0 if args.vfov_deg is None else args.vfov_deg, **turn)
    return CubemapView(face_size=size, layout=args.cube_layout or "faces", **turn)


def load_calibration(args: argparse.Namespace):
    """(camera, image paths, expected image size (W, H) or None, input files) from the project or RESULT.json."""
    from core.cameras.base import CameraModelError
    from core.errors import InputError
    from core.viewfield.precalibration import ViewFieldError

    if args.calibration is not None:
        from app.cli_io import read_json_input
        from core.cameras.registry import camera_from_dict

        if not args.inputs:
            raise InputError("undistort: give the images to undistort after --calibration RESULT.json")
        doc = read_json_input(args.calibration, "calibration")
        where = f"calibration file {args.calibration}"
        if not isinstance(doc, dict) or not isinstance(doc.get("camera"), dict):
            raise InputError(f"{where}: missing 'camera' (an autocalibrate or reconstruct RESULT.json)")
        try:
            camera = camera_from_dict(doc["camera"])
        except (CameraModelError, ViewFieldError) as exc:
            raise InputError(f"{where}: camera: {exc}") from None
        return camera, list(args.inputs), None, [args.calibration]
    if not args.inputs:
        raise InputError("undistort: give PROJECT_DIR (and optionally its images) or --calibration RESULT.json "
                         "and the images")
    from core.io.project import load_project

    folder, images = args.inputs[0], list(args.inputs[1:])
    project = load_project(folder)
    if project.calibration is None:
        raise InputError(f"project {folder}: has no calibration yet (run 'omnisfm reconstruct {folder}' first)")
    if not images:
        images = [project.image_path(i) for i in range(len(project.images))]
    size = tuple(project.images[0].size) if project.images else None
    own = [folder / "project.json", *(project.image_path(i) for i in range(len(project.images)))]
    return project.calibration, images, size, own


def output_names(images, view, fmt: str) -> list[list[tuple[str, str | None]]]:
    """Per image, its output files as (file name, cube face or None)."""
    from core.synthetic.render import CUBE_FACES

    out = []
    for path in images:
        stem = Path(path).stem
        if view.kind == "cubemap" and view.layout == "faces":
            out.append([(f"{stem}_cube_{face}.{fmt}", face) for face in CUBE_FACES])
        else:
            out.append([(f"{stem}_{view.kind}.{fmt}", None)])
    return out


def write_image(path: Path, image, fmt: str) -> None:
    """Encode and write atomically (complete or absent); InputError naming the file on failure."""
    import cv2

    from core.errors import InputError
    from core.io.atomic import atomic_write, os_reason

    params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if fmt == "jpg" else []
    ok, data = cv2.imencode(f".{fmt}", image, params)
    if not ok:
        raise InputError(f"output {path}: the image cannot be encoded as {fmt}")
    try:
        atomic_write(path, lambda f: f.write(data.tobytes()), binary=True)
    except OSError as exc:
        raise InputError(f"output {path}: cannot be written: {os_reason(exc)}") from None


def undistort_image(path, camera, view, expected_size=None, interpolation: str = "bilinear",
                    antialias: bool = True, alpha: bool = False, cache=None, image=None):
    """Read the image ``path`` (or take its decoded pixels ``image``, (H, W, 3) uint8 BGR), check it against the
    calibration and resample it into ``view`` through the tables of ``cache`` (default: the process's).

    Returns (the view image (H_out, W_out, 3) uint8 BGR, or (H_out, W_out, 4) with the mask as alpha; the
    :class:`core.remap.RemapTables` used). InputError naming the image when its size is not ``expected_size``
    (W, H) or the calibration's view field does not fit in it."""
    import numpy as np

    from core.errors import InputError
    from core.io.images import read_image
    from core.io.limits import check_view_field_in_image
    from core.remap import cached_remap_tables, remap_image

    image = read_image(path) if image is None else image
    size = (image.shape[1], image.shape[0])
    if expected_size is not None and size != tuple(expected_size):
        raise InputError(f"image {path}: is {size[0]} x {size[1]} px, the calibration is for "
                         f"{expected_size[0]} x {expected_size[1]} px images")
    vf = camera.view_field
    check_view_field_in_image(vf.center, vf.semi_axes, size, f"image {path}: the calibration's view field")
    tables = cached_remap_tables(camera, view, size, cache)
    out = remap_image(image, tables, method=interpolation, antialias=antialias)
    if alpha:
        out = np.dstack([out, np.where(tables.mask, 255, 0).astype(np.uint8)])
    return out, tables


def write_view_files(folder: Path, files, out, view, fmt: str) -> list[Path]:
    """Write the view image ``out`` as the files ``files`` of :func:`output_names` (the six faces of a cube map
    of layout "faces") into ``folder``; the paths written."""
    pieces = view.face_images(out) if view.kind == "cubemap" and view.layout == "faces" else None
    written = []
    for name, face in files:
        write_image(folder / name, out if face is None else pieces[face], fmt)
        written.append(folder / name)
    return written


def run(args: argparse.Namespace) -> int:
    from app.cli_io import (StderrReporter, check_distinct_outputs, check_not_input, check_output_file,
                            check_output_folder, files_under, remove_new_files)
    from core.errors import InputError
    from core.remap import write_tables_npz
    from core.remap.cache import tables_description

    if args.alpha and args.format != "png":
        raise InputError("--alpha needs --format png (JPEG has no transparency)")
    view = build_view(args)
    camera, images, expected_size, own_files = load_calibration(args)
    inputs = [*own_files, *images]
    check_output_folder(args.out, "--out")
    names = output_names(images, view, args.format)
    check_distinct_outputs({f"output for image {img}": args.out / n for img, files in zip(images, names)
                            for n, _ in files} | ({"--maps": args.maps} if args.maps else {}))
    for files in names:
        for name, _ in files:
            check_not_input(args.out / name, inputs)
    if args.maps is not None:
        check_output_file(args.maps, inputs, "--maps")
    reporter = StderrReporter(args.quiet)
    before = files_under(args.out)
    args.out.mkdir(exist_ok=True)
    written, tables = [], None
    try:
        for k, (path, files) in enumerate(zip(images, names)):
            reporter.update(k / len(images), f"{view.kind} view of {path}")
            out, tables = undistort_image(path, camera, view, expected_size, args.interpolation,
                                          not args.no_antialias, args.alpha)
            written += write_view_files(args.out, files, out, view, args.format)
        if args.maps is not None:
            write_tables_npz(args.maps, tables, tables_description(camera, view, tables.image_size))
    except BaseException:
        remove_new_files(args.out, before)
        raise
    W, H = view.output_size
    seen = 100.0 * float(tables.mask.mean())
    print(f"{view.kind} {W} x {H}: {len(images)} image(s) -> {args.out} ({len(written)} files, "
          f"{seen:.1f} % of the view seen by the camera)" + (f"; maps: {args.maps}" if args.maps else ""))
    return 0
