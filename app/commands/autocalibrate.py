"""``omnisfm autocalibrate``: two-view autocalibration from two images or from MATCHES.json
(``docs/conventions.md``; the pipeline is :mod:`core.pipeline.two_view.autocalibrate`).

Exit codes: 2 bad input (one ``error:`` line naming the file or value), 3 estimation failed or its verdict
failed (doubtful too with ``--strict``; RESULT.json, with ``--out``, is still written with the verdict).
The result goes to ``--out`` (atomically, never over an input file) or stdout; progress lines go to
stderr unless ``--quiet``. ``--save-project DIR`` writes a project the GUI opens: the images (copied in
when given), the matches as point tracks with their inlier flags, the calibration, the two-view
reconstruction and the step log.

A catadioptric result is compared with the noncentral lens + mirror rig refined from it (the walkthrough's
"noncentral" row, :func:`core.pipeline.two_view.noncentral.compare_with_noncentral`; ``--no-noncentral`` skips
it): RESULT.json's ``"model_used"`` says which model the result uses ("central": ``"camera"``, R, t; or
"noncentral": the rig of ``"noncentral"`` with its own R, t) and the other is kept for comparison; the saved
project records the same (``core.scene.project.NoncentralCalibration``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from app.cli_io import add_estimation_options


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "autocalibrate", help="calibrate a very wide camera from two images (or their matches)",
        description="Hierarchical two-view autocalibration (Micusik & Pajdla 2006): view-field fit, "
                    "matching, RANSAC over the model hierarchy, triangulation, bundle adjustment.")
    p.add_argument("images", nargs="*", type=Path, metavar="IMAGE", help="two images (IMAGE1 IMAGE2)")
    p.add_argument("--matches", type=Path, metavar="MATCHES.json", help="tentative matches instead of images")
    add_estimation_options(p, "--matches")
    p.add_argument("--max-iterations", type=int, default=None, metavar="N",
                   help="most RANSAC samples of the zero-parameter step (default 3000)")
    p.add_argument("--out", type=Path, metavar="RESULT.json", help="write the result here (else to stdout)")
    p.add_argument("--save-project", type=Path, metavar="DIR", help="also save a project folder")
    p.add_argument("--no-noncentral", action="store_true",
                   help="do not compare a catadioptric camera with the noncentral lens + mirror rig")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)


def read_matches_file(path: Path, seed: int = 0, warnings: list | None = None):
    """Parse MATCHES.json -> (matches (N, 4), scores (N,) or None, image_size, view_field or None, fov).

    More matches than :data:`core.io.limits.MAX_MATCHES_PER_PAIR` are subsampled with ``seed`` (the
    warning is appended to ``warnings``)."""
    from app.cli_io import (fov_field, image_size_field, matches_array, number_list, read_json_input,
                            view_field_field)
    from core.errors import InputError

    doc = read_json_input(path, "matches")
    where = f"matches file {path}"
    if not isinstance(doc, dict):
        raise InputError(f"{where}: must be a JSON object")
    if "image_size" not in doc:
        raise InputError(f"{where}: missing 'image_size'")
    size = image_size_field(doc["image_size"], where)
    if "matches" not in doc or not isinstance(doc["matches"], list):
        raise InputError(f"{where}: missing 'matches' (a list of [x1, y1, x2, y2] rows)")
    rows = doc["matches"]
    if not rows:
        raise InputError(f"{where}: 'matches' is empty")
    width = len(rows[0]) if isinstance(rows[0], list) else 0
    if width not in (4, 5):
        raise InputError(f"{where}: matches[0] must have 4 or 5 numbers, got {json.dumps(rows[0])[:80]}")
    for i, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != width:
            raise InputError(f"{where}: matches[{i}] must have {width} numbers like matches[0]")
        number_list(row, width, f"matches[{i}]", where)
    m = matches_array(rows, size, "matches", where, seed, [] if warnings is None else warnings)
    scores = m[:, 4] if width == 5 else None
    vf = None if doc.get("view_field") is None else view_field_field(doc["view_field"], size, where)
    return m[:, :4], scores, size, vf, fov_field(doc.get("fov_deg"), where)


def _read_image(path: Path):
    from core.io.images import read_image

    return read_image(path)


def noncentral_comparison(result, options, reporter, skip: bool = False):
    """The noncentral comparison of a catadioptric two-view ``result`` (a
    :class:`core.pipeline.two_view.noncentral.NoncentralChoice`, or None: not a mirror camera, a failed result,
    ``skip``, or a refinement that failed) and the warning of a failed one (else None)."""
    from core.errors import EstimationError
    from core.pipeline.two_view.hierarchy import noncentral_options
    from core.pipeline.two_view.noncentral import applies_to, compare_with_noncentral
    from core.pipeline.verdict import FAILED

    if skip or not applies_to(result.camera.model.name) or result.verdict is None or result.verdict.status == FAILED:
        return None, None
    try:
        return compare_with_noncentral(result, noncentral_options(options, result.family), reporter), None
    except EstimationError as exc:
        return None, f"{exc}; the central model is used"


def noncentral_json(choice) -> dict:
    """RESULT.json's ``"noncentral"``: the comparison and the rig
    (:meth:`core.scene.project.NoncentralCalibration.to_dict`) with the rig's relative pose R (3, 3), t (3,)
    (|t| the baseline, m), its RMS reprojection error (px per coordinate), how far its rays miss one viewpoint
    (mm), its θ(r) table [[r px, θ rad], ...] and the matches it reprojected."""
    r = choice.refined
    return dict(choice.calibration().to_dict(), R=[[float(v) for v in row] for row in r.R],
                t=[float(v) for v in r.t], rms_reprojection_px=float(r.rms_reprojection_px),
                viewpoint_spread_mm=float(r.viewpoint_spread_mm),
                theta_of_r=[[float(a), float(b)] for a, b in r.theta_of_r], matches_used=int(len(r.match_index)))


def _save_project(result, folder: Path, image_paths, noncentral=None) -> None:
    """--save-project: the project folder whole or not at all. A new (or empty) folder is made as a
    temporary sibling and renamed into place, so that an interruption (Ctrl+C, a kill) leaves no half-made
    project; into a folder with files, what this run wrote is removed again on any failure. A full disk or
    a read-only folder is an InputError naming the folder."""
    import os
    import shutil

    from app.cli_io import files_under, remove_new_files
    from core.errors import InputError
    from core.io.atomic import os_reason
    from core.io.project import save_project
    from core.pipeline.two_view.project_export import two_view_project

    staged = not folder.exists() or not any(folder.iterdir())
    target = folder.parent / f".{folder.name}.{os.getpid()}.tmp" if staged else folder
    before = None if staged else files_under(folder)
    try:
        project = two_view_project(result, target, image_paths, name=folder.name)
        save_project(replace(project, noncentral=noncentral), target)
        if staged:
            os.replace(target, folder)  # rename(2) replaces an empty folder
    except BaseException as exc:
        if staged:
            shutil.rmtree(target, ignore_errors=True)
        else:
            remove_new_files(folder, before)
        if isinstance(exc, OSError):
            raise InputError(f"--save-project {folder}: cannot be written: {os_reason(exc)}") from None
        if isinstance(exc, InputError):
            raise InputError(f"--save-project {folder}: {exc}") from None
        raise


def run(args: argparse.Namespace) -> int:
    from app.cli_io import (StderrReporter, check_output_file, check_output_folder, estimation_sigma,
                            image_without_view_field, verdict_refusal, write_json_output)
    from core.errors import EstimationError, InputError
    from core.pipeline.two_view.autocalibrate import (TwoViewOptions, autocalibrate_images, autocalibrate_two_view,
                                        result_to_json)

    images = list(args.images)
    if args.matches is None and len(images) != 2:
        raise InputError(f"give two images or --matches MATCHES.json (got {len(images)} image(s))")
    if args.matches is not None and images:
        raise InputError("give either two images or --matches, not both")
    sigma = estimation_sigma(args, args.matches is not None)
    inputs = [args.matches] + images
    if args.out is not None:  # every output is refused before the work, not after it
        check_output_file(args.out, inputs)
    if args.save_project is not None:
        for inp in inputs:
            if inp is not None and Path(inp).resolve() in (args.save_project.resolve() / "project.json",):
                raise InputError(f"--save-project {args.save_project}: would overwrite the input {inp}")
        check_output_folder(args.save_project, "--save-project")
    from core.pipeline.two_view.steps import StepOptions
    if args.max_iterations is not None and args.max_iterations < 1:
        raise InputError(f"--max-iterations must be >= 1, got {args.max_iterations}")
    steps = StepOptions() if args.max_iterations is None else StepOptions(max_iterations=args.max_iterations)
    options = TwoViewOptions(sigma_px=sigma, seed=args.seed, steps=steps)
    reporter = StderrReporter(args.quiet)

    if args.matches is not None:
        read_warnings: list[str] = []
        matches, scores, size, vf, fov = read_matches_file(args.matches, args.seed, read_warnings)
        for w in read_warnings:
            reporter.warn(w)
        if vf is None:
            raise InputError(f"matches file {args.matches}: missing 'view_field' (needed without images)")
        fov = args.fov_deg if args.fov_deg is not None else fov
        result = autocalibrate_two_view(matches, size, vf, None, fov, args.camera, args.seed, reporter,
                                        scores=scores, options=options)
        imgs = None
    else:
        imgs = [_read_image(p) for p in images]
        try:
            result = autocalibrate_images(imgs[0], imgs[1], args.fov_deg, args.camera, args.seed, reporter,
                                          options=options)
        except EstimationError as exc:
            raise image_without_view_field(exc, images) from None
    choice, failure = noncentral_comparison(result, options, reporter, args.no_noncentral)
    if failure is not None:
        result = replace(result, warnings=result.warnings + (failure,))
    if choice is not None:
        result = replace(result, verdicts={**result.verdicts, "noncentral": choice.verdict})
    doc = result_to_json(result)
    doc["model_used"] = "central" if choice is None else choice.kept
    if choice is not None:
        doc["noncentral"] = noncentral_json(choice)
    try:
        json.dumps(doc, allow_nan=False)
    except ValueError as exc:
        raise EstimationError(f"the result holds a non-finite number ({exc})") from None
    if args.out is not None:
        write_json_output(args.out, doc, inputs)
    refusal = verdict_refusal(result.verdict, args.strict)
    if refusal is not None:      # RESULT.json holds the verdict; no project of a refused result
        raise refusal
    if args.save_project is not None:
        _save_project(result, args.save_project, images if imgs is not None else None,
                      None if choice is None else choice.calibration(pair=(0, 1)))
        reporter.update(1.0, f"project saved to {args.save_project}")
    if not args.quiet:
        print(f"{result.camera.model.name} ({result.family}): {len(result.inliers)} inliers of "
              f"{len(result.matches)}, RMS {result.rms_reprojection_px:.3f} px, {result.seconds:.2f} s"
              + (f" -> {args.out}" if args.out else ""), file=sys.stderr)
        if choice is not None:
            print(choice.verdict.reasons[0], file=sys.stderr)
        for w in result.warnings:
            print(f"warning: {w}", file=sys.stderr)
    if args.out is None:
        json.dump(doc, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    return 0
