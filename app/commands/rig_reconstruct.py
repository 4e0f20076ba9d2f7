"""``omnisfm reconstruct FOLDER --rig side-by-side|dual-fisheye|files:PATTERN [--baseline-m L] [--save-project DIR]``:
the autocalibration of a camera rig from its own frames (:func:`core.pipeline.rig.rig_project.calibrate_project_rig`,
the function the app's rig job calls too).

FOLDER is a project folder or a folder of images (the frame files; with ``files:PATTERN`` one file per lens, the
pattern holding ``{sensor}``). The view fields of the project's rig are used when it has one of that layout, else
detected. The project with the calibrated rig (project format 6) is saved into ``--save-project DIR`` (the images
copied there), else into FOLDER, atomically per file; ``--out RESULT.json`` gets the result with its ``"rig"`` list
(:func:`core.pipeline.rig.rig_project.rig_result_json`). The options are
:func:`core.pipeline.rig.rig_project.image_rig_options` of ``--camera``, ``--seed``, ``--baseline-m``,
``--refine-centre`` and ``--sigma-px`` (those of the app's File > Calibrate the camera rig); the lenses' matching
runs on ``--jobs N`` / ``--scheduler``. Exit codes as the rest of ``reconstruct``: 2 bad input (one ``error:`` line
naming the file or value), 3 the calibration failed or its verdict failed (doubtful too with ``--strict``; then
nothing is saved into the project, RESULT.json is still written with the verdict), 130 interrupted.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path


def add_rig_options(parser) -> None:
    """``--rig`` and ``--baseline-m`` of ``omnisfm reconstruct``."""
    parser.add_argument("--rig", metavar="LAYOUT",
                        help="the frames are a camera rig's: side-by-side (two lenses in the halves of one frame), "
                             "dual-fisheye (two circles in a 2:1 frame) or files:PATTERN (one file per lens, "
                             "PATTERN holding {sensor}, e.g. files:cam{sensor}_*.png); the rig is calibrated "
                             "(lenses and sensor_from_rig transforms; each lens by the incremental structure)")
    parser.add_argument("--baseline-m", type=float, metavar="L",
                        help="with --rig: the distance between lens 0 and lens 1 in metres (the rig's scale; "
                             "default: up to scale, |t_1| = 1)")


def rig_options(args: argparse.Namespace):
    """The RigOptions of ``omnisfm reconstruct FOLDER --rig ...``:
    :func:`core.pipeline.rig.rig_project.image_rig_options` of ``--camera``, ``--seed``, ``--baseline-m``,
    ``--refine-centre`` and ``--sigma-px`` (default 1 px: matches found in images). InputError naming a bad
    ``--baseline-m``, ``--sigma-px``, ``--seed`` or ``--fov-deg``."""
    from app.cli_io import estimation_sigma
    from core.errors import InputError
    from core.pipeline.rig.rig_project import image_rig_options

    if args.baseline_m is not None and not (math.isfinite(args.baseline_m) and args.baseline_m > 0):
        raise InputError(f"--baseline-m must be a length > 0 in metres, got {args.baseline_m}")
    return image_rig_options(args.camera, args.seed, args.baseline_m, args.refine_centre,
                             estimation_sigma(args, False))


def run_rig(args: argparse.Namespace) -> int:
    """The ``--rig`` path of ``omnisfm reconstruct`` (module docstring)."""
    from dataclasses import replace

    from app.cli_io import StderrReporter, check_output_file, check_output_folder, finish_result, verdict_refusal
    from app.commands.reconstruct import _input_images, _project_or_images
    from core.errors import InputError
    from core.io.project import ProjectLock, save_project
    from core.parallel import make_executor
    from core.pipeline.rig.rig_project import calibrate_project_rig, rig_result_json
    from core.scene.rig import parse_rig_layout

    if args.project is None or args.pairs is not None:
        raise InputError("--rig needs a FOLDER of the rig's frames (a project or a folder of images), not --pairs")
    for option, value in (("--every", args.every), ("--keyframes", args.keyframes or None),
                          ("--min-parallax-deg", args.min_parallax_deg)):
        if value is not None:
            raise InputError(f"{option} applies to a video input only, not to --rig")
    if not args.project.is_dir():
        raise InputError(f"{args.project}: is not a folder (--rig reads a folder of frames)")
    layout, pattern = parse_rig_layout(args.rig)
    options = rig_options(args)
    executor = make_executor(args.jobs, args.scheduler)   # the lenses' matching: checked here, started on first use
    inputs = [args.project / "project.json", *_input_images(args.project)]
    if args.out is not None:                            # every output is refused before the work, not after it
        check_output_file(args.out, inputs)
    target = args.save_project if args.save_project is not None else args.project
    check_output_folder(target, "--save-project" if args.save_project is not None else "FOLDER")
    locks = [ProjectLock(args.project)]                 # one writer at a time: held until run_rig() returns
    if args.save_project is not None and args.save_project.is_dir() \
            and args.save_project.resolve() != args.project.resolve():
        locks.append(ProjectLock(args.save_project))
    reporter = StderrReporter(args.quiet)
    project = _project_or_images(args.project, reporter)
    if args.fov_deg is not None:
        project = replace(project, fov_deg=float(args.fov_deg))
    with executor:
        run = calibrate_project_rig(project, layout, pattern, options, reporter, executor)
    doc = rig_result_json(run)
    refusal = verdict_refusal(run.calibration.verdict, args.strict)
    def save() -> None:
        if args.save_project is not None:
            Path(args.save_project).mkdir(exist_ok=True)
        save_project(run.project, target)
        reporter.update(1.0, f"project with its rig saved to {target}")

    finish_result(doc, args.out, inputs, refusal, save)
    if not args.quiet:
        cal = run.calibration
        s1 = cal.sensors[1]
        print(f"rig ({layout}): {len(cal.sensors)} lenses, {cal.n_frames} frames, {len(cal.points3d)} points, RMS "
              f"{cal.rms_reprojection_px:.3f} px, baseline {float(sum(v * v for v in s1.sensor_from_rig.t)) ** 0.5:.4g}"
              f" {'m' if cal.scale_given else '(up to scale)'}, verdict {cal.verdict.status}, {cal.seconds:.1f} s"
              + (f" -> {args.out}" if args.out else ""), file=sys.stderr)
        for w in cal.warnings:
            print(f"warning: {w}", file=sys.stderr)
    del locks
    return 0
