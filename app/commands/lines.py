"""``omnisfm lines PROJECT_DIR``: the line stage of ``omnisfm reconstruct`` on a reconstructed project; ``omnisfm
lines --vgg DIR``: line triangulation and bundle adjustment on a VGG data set (Bartoli & Sturm).

PROJECT_DIR: a project with a calibration and two or more posed images (``omnisfm reconstruct`` made them). Its
images' great-circle arcs are detected, matched and triangulated with its own line tracks, the poses and the lens
held fixed (:func:`core.pipeline.lines.multi_view_lines.add_project_lines`); the line tracks, the 3D segments and a
"lines" log record are saved into the project and, with ``--out``, RESULT.json gets ``lines3d``, ``line_rms_px``
and ``lines`` as ``omnisfm reconstruct`` writes them. Exit codes: 2 bad input (one ``error:`` line: not a project,
no calibration, fewer than two posed images), 3 the line stage failed to estimate (the project is not changed;
RESULT.json still written with the error), 130 interrupted. Progress lines go to stderr unless ``--quiet``.

--vgg DIR:

``lin``, ``qlin1``, ``qlin2`` triangulate with the given cameras fixed; ``nlin`` refines each line from
``qlin2`` (LM over the orthonormal representation); ``mle`` starts from ``qlin2`` and refines cameras and
lines together. ``--perturb-cameras SIGMA_PX`` first replaces each camera P_i by P_i + e_i E_i (E_i a seeded
Gaussian 3x4 matrix, rows scaled by the row norms of P_i) with e_i chosen so that the RMS displacement of the
projections of the scene points is SIGMA_PX pixels in that view; the scene points are the endpoints of the
3D segments that ``qlin2`` triangulates with the unperturbed cameras.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


#: the options that only the VGG layout reads, and their defaults
DEFAULTS = {"method": "qlin2", "perturb_cameras": 0.0, "camera_model": "metric", "shared_intrinsics": False,
            "seed": 0}
VGG_ONLY = tuple(DEFAULTS)


def register(subparsers) -> None:
    p = subparsers.add_parser("lines", help="3D line segments of a reconstructed project, or of a VGG data set",
                              description="The line stage of omnisfm reconstruct on a reconstructed project "
                              "(PROJECT_DIR), or line structure from motion (Bartoli & Sturm) on the Oxford VGG "
                              "layout: *.P, *.lines and *nview-lines in --vgg DIR.")
    p.add_argument("project", nargs="?", type=Path, metavar="PROJECT_DIR",
                   help="a project with a calibration and posed images (made by omnisfm reconstruct)")
    p.add_argument("--vgg", type=Path, metavar="DIR", help="folder in the VGG layout")
    p.add_argument("--method", default=DEFAULTS["method"], choices=("lin", "qlin1", "qlin2", "nlin", "mle"))
    p.add_argument("--perturb-cameras", type=float, default=DEFAULTS["perturb_cameras"], metavar="SIGMA_PX",
                   help="perturb the cameras first: RMS reprojection displacement of the scene in pixels")
    p.add_argument("--camera-model", default=DEFAULTS["camera_model"], choices=("metric", "projective"),
                   help="camera parametrisation of mle (default: metric K [R | t] per view)")
    p.add_argument("--shared-intrinsics", action="store_true",
                   help="mle with the metric model: one K for all views (default: K per view)")
    p.add_argument("--seed", type=int, default=DEFAULTS["seed"], help="seed of the camera perturbation")
    p.add_argument("--out", type=Path, metavar="RESULT.json",
                   help="write the result here (else, of --vgg, to stdout)")
    p.add_argument("--quiet", action="store_true", help="PROJECT_DIR: no progress lines on stderr")
    p.set_defaults(func=run)



def run_project(args: argparse.Namespace) -> int:
    """``omnisfm lines PROJECT_DIR`` (module docstring)."""
    from app.cli_io import StderrReporter, check_output_file, check_output_folder, write_json_output
    from core.errors import EstimationError, InputError
    from core.io.project import PROJECT_FILE, ProjectLock, load_project, save_project
    from core.pipeline.lines.multi_view_lines import add_project_lines

    folder = args.project
    if not (folder / PROJECT_FILE).is_file():
        raise InputError(f"PROJECT_DIR {folder}: no {PROJECT_FILE} (give a project folder; omnisfm reconstruct "
                         f"makes one of a folder of images)")
    project = load_project(folder)
    inputs = [folder / PROJECT_FILE, *(project.image_path(k) for k in range(len(project.images)))]
    if args.out is not None:
        check_output_file(args.out, inputs)
        if args.out.resolve().parent == folder.resolve() and args.out.name.startswith("arrays"):
            raise InputError(f"output {args.out}: refusing to overwrite a project file")
    if project.calibration is None:
        raise InputError(f"PROJECT_DIR {folder}: the project has no calibration (run omnisfm reconstruct first)")
    rec = project.reconstruction
    posed = 0 if rec is None else int(np.sum(rec.pose_valid))
    if posed < 2:
        raise InputError(f"PROJECT_DIR {folder}: the line stage needs 2 posed images, the project has {posed} "
                         f"(run omnisfm reconstruct first)")
    check_output_folder(folder, "PROJECT_DIR")
    lock = ProjectLock(folder)  # noqa: F841  one writer at a time: held until this returns
    reporter = StderrReporter(args.quiet)
    updated, doc = add_project_lines(project, reporter)
    failed = doc["lines"].get("error")
    if failed is None:
        save_project(updated, folder)
        reporter.update(1.0, f"project saved to {folder}")
    if args.out is not None:
        write_json_output(args.out, doc, inputs)
    if failed is not None:
        raise EstimationError(f"the line stage failed: {failed}")
    if not args.quiet:
        print(f"{doc['lines3d']} 3D line segments, RMS {doc['line_rms_px']:.3f} px"
              + (f" -> {args.out}" if args.out else ""), file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    from app.cli_io import check_output_file, write_json_output
    from core.errors import InputError

    if (args.project is None) == (args.vgg is None):
        raise InputError("give either a PROJECT_DIR or --vgg DIR (exactly one)")
    if args.project is not None:
        given = [f"--{name.replace('_', '-')}" for name in VGG_ONLY
                 if getattr(args, name) != DEFAULTS[name]]
        if given:
            raise InputError(f"{', '.join(given)}: only with --vgg DIR, not with a PROJECT_DIR")
        return run_project(args)
    from core.geometry.lines import finite_segments
    from core.io.vgg import read_vgg_lines
    from core.optim.line_ba import LineBAOptions, bundle_adjust_lines, refine_lines
    from core.solvers.line_triangulation import squared_distances, triangulate_lines
    from core.synthetic.lines import perturb_cameras

    if args.out is not None:  # refused before the work, not after it
        check_output_file(args.out, list(Path(args.vgg).glob("*")) if Path(args.vgg).is_dir() else [])
    if args.shared_intrinsics and args.camera_model != "metric":
        raise InputError("--shared-intrinsics needs --camera-model metric")
    if not (np.isfinite(args.perturb_cameras) and args.perturb_cameras >= 0):
        raise InputError(f"--perturb-cameras must be a finite number >= 0, got {args.perturb_cameras}")
    data = read_vgg_lines(args.vgg)
    P = data.P
    if args.perturb_cameras > 0:
        clean = triangulate_lines(P, data.segments, data.visible, "qlin2")
        points = finite_segments(P, clean.lines, data.segments, data.visible).reshape(-1, 3)
        P = perturb_cameras(P, points, args.perturb_cameras, seed=args.seed)

    start = time.perf_counter()
    method = args.method
    tri = triangulate_lines(P, data.segments, data.visible, method if method in ("lin", "qlin1") else "qlin2")
    lines, cameras, iterations = tri.lines, P, int(tri.iterations.max(initial=0))
    if method == "nlin":
        res = refine_lines(P, data.segments, data.visible, tri.lines)
        lines, iterations = res.lines, res.iterations
    elif method == "mle":
        options = LineBAOptions(args.camera_model, shared_intrinsics=args.shared_intrinsics)
        res = bundle_adjust_lines(P, data.segments, data.visible, tri.lines, options)
        lines, cameras, iterations = res.lines, res.P, res.iterations
    seconds = time.perf_counter() - start

    d2 = squared_distances(cameras, lines, data.segments, data.visible)
    rms = float(np.sqrt(d2.sum() / (2 * data.visible.sum())))
    segments3d = finite_segments(cameras, lines, data.segments, data.visible)
    result = {
        "method": method, "rms_px": rms, "lines": int(lines.shape[0]), "views": int(len(data.view_names)),
        "iterations": iterations, "seconds": seconds,
        "lines3d": segments3d.tolist(),
        "view_names": list(data.view_names),
        "perturb_cameras_px": float(args.perturb_cameras),
        "camera_model": args.camera_model if method == "mle" else "fixed",
        "shared_intrinsics": bool(args.shared_intrinsics and method == "mle"),
        "cameras": (cameras / np.linalg.norm(cameras, axis=(1, 2), keepdims=True)).tolist(),
    }
    if args.out is not None:
        write_json_output(args.out, result)
        print(f"{method}: rms {rms:.4f} px over {result['lines']} lines in {result['views']} views, "
              f"{iterations} iterations, {seconds:.3f} s -> {args.out}")
    else:
        json.dump(result, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    return 0
