"""``omnisfm reconstruct``: many-view reconstruction of a project folder or of PAIRS.json
(``docs/conventions.md``; the pipeline is :mod:`core.pipeline.multi_view.sequence`, then, from a project and
unless ``--no-lines``, the line stage of :mod:`core.pipeline.lines.multi_view_lines`).

From a project the result is saved into the project (calibration, reconstruction, log; atomically per file; where
the joint adjustment of the points and the lines is kept, RESULT.json's camera, theta_of_r, poses and
rms_reprojection_px are its, the points-only RMS in ``lines.joint``)
and, with ``--out``, written as RESULT.json; with ``--pairs`` only to ``--out`` (or stdout). Exit codes: 2 bad
input (one ``error:`` line naming the file or value), 3 estimation failed or its verdict failed (doubtful too
with ``--strict``, e.g. "the calibration is not trustworthy": the view fields, the centre or the pairs' own
calibrations disagree with the result; not saved into the project, RESULT.json still written with the verdict),
130 interrupted. Progress lines go to stderr unless ``--quiet``, and a last "view graph:" line says which pairs
were matched and why (:mod:`core.pipeline.multi_view.pair_selection`). Each image's own view-field detection,
its features and its line arcs (those depend on the calibration too) are kept in the project's cache
(:mod:`core.io.image_cache`, unless ``--no-cache``), which a later run on the same images and options reads instead of
detecting again. The feature detection and the pair matching
run on ``--jobs N`` local processes (default one per core) or, with ``--scheduler ADDRESS``, on a Dask cluster
(:mod:`core.parallel`).

A video (by its suffix, :data:`core.io.video.VIDEO_SUFFIXES`) in place of PROJECT_DIR: its keyframes
(:mod:`core.pipeline.keyframes`; ``--every N`` for every N-th sharp frame) are written as images into the
project folder, ``--save-project DIR`` or else the video's name without its suffix beside it (``walk.mp4`` ->
``walk/``), which must be new or hold no images; that folder of images is then reconstructed as above. An
error or Ctrl+C while the frames are chosen leaves no frame behind; once written they stay (a failed
reconstruction can be rerun on the folder).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from app.cli_io import add_estimation_options
from core.pipeline.keyframes import KeyframeOptions
from core.pipeline.multi_view import STRUCTURES

_KEYFRAME_DEFAULTS = KeyframeOptions()


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "reconstruct", help="reconstruct an image sequence (a project folder or PAIRS.json)",
        description="Of images matched here, by default the best pair autocalibrated (Micusik & Pajdla 2006, "
                    "sec. 4.2) and the other images registered by absolute pose on rays, with global bundle "
                    "adjustments with shared intrinsics; --structure pairwise: every chained pair autocalibrated, "
                    "parameter averaging, chaining with three-view scales and a global bundle adjustment (sec. "
                    "4.1.3), as for PAIRS.json and a project's own tracks.")
    p.add_argument("project", nargs="?", type=Path, metavar="PROJECT_DIR",
                   help="a project folder, or a folder of images (a project of them is created there), or a video "
                        "(its keyframes become the images of a new project)")
    p.add_argument("--pairs", type=Path, metavar="PAIRS.json", help="tentative matches of image pairs instead")
    add_estimation_options(p, "--pairs")
    p.add_argument("--open", action="store_true", help="never close the loop, even when the pair (n-1, 0) is given")
    p.add_argument("--no-lines", action="store_true",
                   help="skip the 3D line segments (by default a project's lines are matched and triangulated "
                        "after the points)")
    p.add_argument("--structure", choices=STRUCTURES, default=STRUCTURES[0],
                   help="of images matched here: incremental (the best pair autocalibrated, the other images "
                        "registered by absolute pose; when an image cannot be registered, the pairwise one runs "
                        "with a warning) or pairwise (every chained pair autocalibrated, averaged, chained); "
                        f"default {STRUCTURES[0]}")
    video = p.add_mutually_exclusive_group()
    video.add_argument("--keyframes", action="store_true",
                       help="of a video: take sharp frames with parallax against the last one (the default)")
    video.add_argument("--every", type=int, metavar="N", help="of a video: take every N-th frame (a blurred one "
                                                               "is replaced by the next sharp frame)")
    p.add_argument("--min-parallax-deg", type=float, metavar="D",
                   help=f"of a video: parallax of a keyframe against the last one (default "
                        f"{_KEYFRAME_DEFAULTS.min_parallax_deg:g} degrees)")
    p.add_argument("--save-project", type=Path, metavar="DIR",
                   help="of a video: the new project folder for its frames (default: the video's name without "
                        "its suffix, beside it); with --rig: the folder the project with its rig is saved to "
                        "(default: PROJECT_DIR)")
    p.add_argument("--refine-centre", action="store_true",
                   help="free the view-field centre in the global adjustments, held by a prior of the detection's "
                        "uncertainty (always so for a lens without a boundary in view, whose centre is a guess)")
    p.add_argument("--rematch", action="store_true",
                   help="of images matched here: when every start of the incremental structure stops with images it "
                        "cannot register, match the pairs again with its calibrated camera and poses and run it "
                        "again before the pairwise one (off by default: measured to make some sets worse)")
    parallel = p.add_argument_group("parallel work", "where the feature detection and the pair matching of a "
                                    "project's images run").add_mutually_exclusive_group()
    parallel.add_argument("--jobs", type=int, metavar="N", help="local worker processes (default: one per core; 1: "
                                                                "all in this process)")
    parallel.add_argument("--scheduler", metavar="ADDRESS", help="a Dask distributed scheduler (tcp://host:8786), "
                          "whose workers run them (the 'cluster' extra); the bundle adjustments stay here")
    p.add_argument("--no-cache", action="store_true",
                   help="neither read nor write the project's cache of each image's view-field detection, "
                        "features and line arcs (PROJECT_DIR/cache/, keyed by the image's pixels and the options, "
                        "the arcs also by the calibration; by default a "
                        "second run on the same images takes them from there)")
    p.add_argument("--out", type=Path, metavar="RESULT.json", help="write the result here")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    from app.commands.rig_reconstruct import add_rig_options

    add_rig_options(p)
    p.set_defaults(func=run)


def read_pairs_file(path: Path, seed: int = 0, warnings: list | None = None):
    """Parse PAIRS.json -> (n_images, image_size, view_field, fov_deg or None, [(i, j, matches (N, 4)), ...]).

    n_images is at most :data:`core.io.limits.MAX_IMAGES`; a pair's matches above
    :data:`core.io.limits.MAX_MATCHES_PER_PAIR` are subsampled with ``seed`` (warnings appended to
    ``warnings``)."""
    from app.cli_io import (fov_field, image_size_field, matches_array, number_list, read_json_input,
                            view_field_field)
    from core.io.limits import MAX_IMAGES, check_count
    from core.errors import InputError

    doc = read_json_input(path, "pairs")
    where = f"pairs file {path}"
    if not isinstance(doc, dict):
        raise InputError(f"{where}: must be a JSON object")
    for key in ("n_images", "image_size", "view_field", "pairs"):
        if key not in doc:
            raise InputError(f"{where}: missing '{key}'")
    n = doc["n_images"]
    if not (isinstance(n, int) and not isinstance(n, bool) and n >= 2):
        raise InputError(f"{where}: n_images must be an integer >= 2, got {json.dumps(n)[:40]}")
    check_count(n, MAX_IMAGES, f"{where}: n_images")
    size = image_size_field(doc["image_size"], where)
    vf = view_field_field(doc["view_field"], size, where)
    fov = fov_field(doc.get("fov_deg"), where)
    entries = doc["pairs"]
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{where}: 'pairs' must be a non-empty list of {{\"i\", \"j\", \"matches\"}}")
    pairs = []
    for p, e in enumerate(entries):
        if not isinstance(e, dict) or not {"i", "j", "matches"} <= set(e):
            raise InputError(f"{where}: pairs[{p}] must be an object with 'i', 'j' and 'matches'")
        i, j = e["i"], e["j"]
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in (i, j)) \
                or not (0 <= i < n and 0 <= j < n and i != j):
            raise InputError(f"{where}: pairs[{p}]: i and j must be distinct image indices in [0, {n}), "
                             f"got {json.dumps(i)[:20]}, {json.dumps(j)[:20]}")
        rows = e["matches"]
        if not isinstance(rows, list) or not rows:
            raise InputError(f"{where}: pairs[{p}].matches must be a non-empty list of [xi, yi, xj, yj]")
        for r, row in enumerate(rows):
            if not isinstance(row, list) or len(row) not in (4, 5):
                raise InputError(f"{where}: pairs[{p}].matches[{r}] must have 4 numbers (or 5 with a score)")
            number_list(row, None, f"pairs[{p}].matches[{r}]", where)
        if len({len(row) for row in rows}) != 1:
            raise InputError(f"{where}: pairs[{p}].matches rows must all have the same length")
        m = matches_array(rows, size, f"pairs[{p}].matches", where, seed, [] if warnings is None else warnings)
        pairs.append((i, j, m[:, :4]))
    return n, size, vf, fov, pairs


def _project_or_images(folder: Path, reporter):
    """The project in ``folder``; a folder of images without ``project.json`` becomes a new project of those
    images in natural name order (saved there with the result, like COLMAP's image folder)."""
    from core.errors import InputError
    from core.io.project import PROJECT_FILE, images_in_folder, load_project, new_project

    if not folder.is_dir() or (folder / PROJECT_FILE).exists():
        return load_project(folder)
    images = images_in_folder(folder)
    if len(images) < 2:
        raise InputError(f"{folder}: no {PROJECT_FILE} and {len(images)} image(s) in the folder; give a project "
                         f"folder or a folder of at least two images")
    reporter.update(0.0, f"no {PROJECT_FILE} in {folder}: a new project of its {len(images)} images "
                         f"({images[0].name} ... {images[-1].name}) is created there")
    return new_project(folder, images)


def _input_images(folder: Path) -> list[Path]:
    """The images a reconstruction of ``folder`` reads (a project's, or a plain folder's), which no output
    may replace; a project that cannot be read yields none here (its error comes when it is loaded)."""
    from core.errors import InputError
    from core.io.project import PROJECT_FILE, images_in_folder, load_project

    if not folder.is_dir():
        return []
    if not (folder / PROJECT_FILE).is_file():
        return images_in_folder(folder)
    try:
        project = load_project(folder, allow_missing_images=True)
    except InputError:
        return []
    return [project.image_path(k) for k in range(len(project.images))]


def _video_input(args: argparse.Namespace) -> Path | None:
    """The video given as PROJECT_DIR (None for a folder); the video options without a video are refused,
    and ``args.project`` becomes the project folder of its frames."""
    from core.errors import InputError
    from core.io.video import is_video_path

    video = args.project if args.project is not None and is_video_path(args.project) else None
    if video is None:
        for option, value in (("--every", args.every), ("--keyframes", args.keyframes or None),
                              ("--min-parallax-deg", args.min_parallax_deg), ("--save-project", args.save_project)):
            if value is not None:
                raise InputError(f"{option} applies to a video input only (PROJECT_DIR "
                                 f"{args.project if args.project is not None else 'not given'} is no video)")
        return None
    if args.every is not None and args.every < 1:
        raise InputError(f"--every must be an integer >= 1, got {args.every}")
    args.project = args.save_project if args.save_project is not None else video.with_suffix("")
    if args.project == video:
        raise InputError(f"video {video}: has no suffix to drop; give --save-project DIR")
    return video


def _frames_of_video(video: Path, args: argparse.Namespace, reporter) -> None:
    """Write the keyframes of ``video`` into ``args.project`` (see the module docstring)."""
    from dataclasses import replace

    from core.errors import InputError
    from core.pipeline.keyframes import video_keyframes_to_folder

    options = replace(_KEYFRAME_DEFAULTS, every=args.every,
                      **({} if args.fov_deg is None else {"fov_deg": float(args.fov_deg)}),
                      **({} if args.min_parallax_deg is None else {"min_parallax_deg": args.min_parallax_deg}))
    try:
        paths, selection = video_keyframes_to_folder(video, args.project, options, reporter=reporter)
    except InputError as exc:
        if str(exc).startswith(f"project folder {args.project}:"):
            raise InputError(f"{exc} (--save-project DIR)") from None
        raise
    for w in selection.warnings:
        reporter.warn(f"video {video}: {w}")
    reporter.update(1.0, f"{len(paths)} keyframes of {selection.n_frames} frames ({len(selection.blurred)} blurred "
                         f"refused) written to {args.project}")


def run(args: argparse.Namespace) -> int:
    """``omnisfm reconstruct`` (module docstring); the executor of ``--jobs`` / ``--scheduler`` serves the points and
    then the lines, and is closed when the command returns."""
    from contextlib import ExitStack

    with ExitStack() as resources:
        return _run(args, resources)


def _run(args: argparse.Namespace, resources) -> int:
    from app.cli_io import (StderrReporter, check_output_file, check_output_folder, estimation_sigma,
                            finish_result, image_without_view_field, verdict_refusal)
    from core.errors import EstimationError, InputError
    from core.pipeline.multi_view.sequence import SequenceOptions, reconstruct_sequence, sequence_result_to_json
    from core.pipeline.multi_view.view_graph import VIEW_GRAPH_STEP
    from core.parallel import make_executor
    from core.pipeline.two_view.autocalibrate import TwoViewOptions

    if args.rig is not None:                              # a camera rig: app/commands/rig_reconstruct.py
        from app.commands.rig_reconstruct import run_rig

        return run_rig(args)
    if args.baseline_m is not None:
        raise InputError("--baseline-m applies to --rig only")
    if (args.project is None) == (args.pairs is None):
        raise InputError("give either a PROJECT_DIR or --pairs PAIRS.json (exactly one)")
    if args.pairs is not None and (args.jobs is not None or args.scheduler is not None):
        raise InputError("--jobs and --scheduler apply to a PROJECT_DIR, whose images are matched here (--pairs "
                         "has its matches)")
    if args.jobs is not None and args.jobs < 1:
        raise InputError(f"--jobs must be an integer >= 1, got {args.jobs}")
    video = _video_input(args)
    sigma = estimation_sigma(args, args.pairs is not None)
    inputs = [args.pairs, video]
    if args.project is not None:
        inputs += [args.project / "project.json", *_input_images(args.project)]
    if args.out is not None:  # every output is refused before the work, not after it
        check_output_file(args.out, inputs)
        if args.project is not None and args.out.resolve().parent == args.project.resolve() \
                and args.out.name.startswith("arrays"):
            raise InputError(f"output {args.out}: refusing to overwrite a project file")
    lock = None
    if args.project is not None and (args.project.is_dir() or video is not None):  # the result is saved into it
        check_output_folder(args.project, "--save-project" if video is not None else "PROJECT_DIR")
    if args.project is not None and args.project.is_dir():
        from core.io.project import ProjectLock
        lock = ProjectLock(args.project)  # one writer at a time: held until run() returns
    options = SequenceOptions(camera=args.camera, seed=args.seed, closed=False if args.open else None,
                              structure=args.structure, refine_centre=args.refine_centre, rematch=args.rematch,
                              two_view=TwoViewOptions(sigma_px=sigma, seed=args.seed))
    reporter = StderrReporter(args.quiet)

    if args.pairs is not None:
        read_warnings: list[str] = []
        n, size, vf, fov, pairs = read_pairs_file(args.pairs, args.seed, read_warnings)
        for w in read_warnings:
            reporter.warn(w)
        fov = args.fov_deg if args.fov_deg is not None else fov
        result = reconstruct_sequence(pairs, n, vf, size, fov, options, reporter)
        names = None
    else:
        from dataclasses import replace

        from core.io.project import save_project
        from core.pipeline.multi_view.sequence_project import reconstruct_project

        if video is not None:
            _frames_of_video(video, args, reporter)
            if lock is None:
                from core.io.project import ProjectLock
                lock = ProjectLock(args.project)  # noqa: F841 (held until run() returns)
        project = _project_or_images(args.project, reporter)
        if args.fov_deg is not None:
            project = replace(project, fov_deg=float(args.fov_deg))
        from core.io.image_cache import ImageCache

        cache = None if args.no_cache else ImageCache(project.folder)
        try:
            executor = resources.enter_context(make_executor(args.jobs, args.scheduler))
            result, updated = reconstruct_project(project, options, reporter, executor, cache=cache)
        except EstimationError as exc:
            raise image_without_view_field(exc, [project.image_path(k) for k, im in enumerate(project.images)
                                                 if im.view_field is None]) from None
        names = [im.path for im in project.images]
    doc = sequence_result_to_json(result, names)
    refusal = verdict_refusal(result.verdict, args.strict)
    if args.project is not None and not args.no_lines and refusal is None:
        from core.pipeline.lines.multi_view_lines import PointAdjustment, add_project_lines

        updated, lines_json = add_project_lines(updated, reporter,
                                                adjustment=PointAdjustment.of_sequence(options, result),
                                                executor=executor, cache=cache)
        for w in lines_json["lines"].get("warnings", []):      # the cache's, of the arcs (a damaged entry)
            reporter.warn(w)
        doc.update(lines_json)
        joint = lines_json["lines"].get("joint", {})
        if joint.get("kept"):          # the lens, poses and points the project now holds
            from dataclasses import replace

            rec = updated.reconstruction
            joint_result = replace(result, camera=updated.calibration, poses=rec.cams_from_world,
                                   rms_reprojection_px=float(joint["points_rms_px_after"]))
            doc.update({k: v for k, v in sequence_result_to_json(joint_result, names).items()
                        if k in ("camera", "theta_of_r", "poses", "rms_reprojection_px")})
    def save() -> None:
        save_project(updated, args.project)
        reporter.update(1.0, f"project saved to {args.project}")

    finish_result(doc, args.out, inputs, refusal, save if args.project is not None else None)
    if not args.quiet:
        gaps = ", ".join(f"{k} {100 * g.relative:.2f} %" for k, g in result.gaps.items())
        print(f"{result.camera.model.name}: {result.n_images} views, {len(result.points3d)} points, RMS "
              f"{result.rms_reprojection_px:.3f} px, {result.seconds:.1f} s"
              + (f"; end-point gap (of the path) {gaps}" if gaps else "")
              + (f" -> {args.out}" if args.out else ""), file=sys.stderr)
        graph = next((s for s in result.steps if s["name"] == VIEW_GRAPH_STEP), None)
        if graph is not None:
            print(f"view graph: {graph['message']}", file=sys.stderr)
        for w in result.warnings:
            print(f"warning: {w}", file=sys.stderr)
    if args.out is None and args.pairs is not None:
        json.dump(doc, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    return 0
