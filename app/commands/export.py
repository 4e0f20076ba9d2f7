"""``omnisfm export PROJECT_DIR [--ply OUT.ply] [--obj OUT.obj] [--colmap OUT_DIR]``.

PLY: the 3D points coloured from the images, the camera centres and the 3D line segments (end points
and edges); ``--segments OUT.txt``: the segments as plain text; OBJ: points as ``v x y z r g b``, 3D line
segments as ``l``, with ``--obj-cameras`` the camera frusta as ``l`` sets; COLMAP: ``cameras.txt``,
``images.txt``, ``points3D.txt`` (the OPENCV_FISHEYE
approximation, valid below 90 deg). Also ``--calibration OUT.json`` (camera + theta_of_r) and
``--opencv OUT.json`` (cv2.fisheye K, D). A project with a calibrated camera rig (``omnisfm reconstruct FOLDER
--rig ...``): ``--colmap-rig OUT_DIR`` (COLMAP's ``rig_config.json``, and each lens's images cut out of shared
frame files) and ``--opencv-stereo OUT.yaml`` (K1 D1 K2 D2 R T, lenses under 180 deg). Formats:
:mod:`core.io.export`. Exit 2 with one ``error:`` line when the project is unreadable, has no reconstruction (no
calibrated rig for the rig formats), or an output would overwrite one of the project's own files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("export", help="export a reconstructed project (PLY, OBJ, COLMAP)",
                              description="Export the reconstruction of PROJECT_DIR.")
    p.add_argument("project_dir", type=Path, metavar="PROJECT_DIR", help="a project folder")
    p.add_argument("--ply", type=Path, metavar="OUT.ply",
                   help="3D points (coloured from the images) and camera centres, binary PLY")
    p.add_argument("--obj", type=Path, metavar="OUT.obj", help="points as v x y z r g b, 3D line segments as l")
    p.add_argument("--obj-cameras", action="store_true",
                   help="also write each camera into the OBJ file as a frustum (a set of l records)")
    p.add_argument("--segments", type=Path, metavar="OUT.txt",
                   help="3D line segments as plain text: track_id X0 Y0 Z0 X1 Y1 Z1 per line")
    p.add_argument("--colmap", type=Path, metavar="OUT_DIR",
                   help="COLMAP text model (cameras.txt, images.txt, points3D.txt) in OUT_DIR")
    p.add_argument("--calibration", type=Path, metavar="OUT.json",
                   help="the camera and its theta(r) table as JSON")
    p.add_argument("--opencv", type=Path, metavar="OUT.json",
                   help="OpenCV fish-eye approximation (K, D, image size, rms) as JSON")
    p.add_argument("--colmap-rig", type=Path, metavar="OUT_DIR",
                   help="the camera rig as COLMAP 3.12+ reads it: OUT_DIR/rig_config.json (and, for a shared frame "
                        "file, each lens's images in OUT_DIR/<lens>/)")
    p.add_argument("--opencv-stereo", type=Path, metavar="OUT.yaml",
                   help="the rig's two lenses as an OpenCV stereo calibration (cv2.FileStorage YAML: K1 D1 K2 D2 "
                        "R T); lenses under 180 deg only")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from app.cli_io import check_distinct_outputs, check_not_input, check_output_file, check_output_folder
    from core.errors import InputError
    from core.io import export
    from core.io.project import load_project

    outputs = {"ply": args.ply, "obj": args.obj, "segments": args.segments, "colmap": args.colmap,
               "calibration": args.calibration, "opencv": args.opencv, "colmap-rig": args.colmap_rig,
               "opencv-stereo": args.opencv_stereo}
    if all(v is None for v in outputs.values()):
        raise InputError("export: nothing to do: give at least one of --ply, --obj, --segments, --colmap, "
                         "--calibration, --opencv, --colmap-rig, --opencv-stereo")
    check_distinct_outputs({f"--{k}": v for k, v in outputs.items()})
    project = load_project(args.project_dir)
    own = export.project_files(project)
    for key, out in outputs.items():  # every output is checked before the first one is written
        if out is None:
            continue
        option = f"--{key}"
        if key in ("colmap", "colmap-rig"):
            check_output_folder(out, option)
            for target in (out / name for name in (export.COLMAP_FILES if key == "colmap"
                                                   else (export.RIG_CONFIG_FILE,))):
                check_not_input(target, own)
        else:
            check_output_file(out, own, option)
    needs_reconstruction = any(outputs[k] is not None for k in ("ply", "obj", "segments", "colmap"))
    if needs_reconstruction:
        export.require_reconstruction(project)
    if args.colmap is not None or args.calibration is not None or args.opencv is not None:
        export.require_calibration(project)

    if args.colmap_rig is not None or args.opencv_stereo is not None:
        export.require_calibrated_rig(project)
    if args.opencv_stereo is not None:  # a rig it cannot hold is refused before any other output is written
        export.opencv_stereo_yaml(project)
    if project.model_used == "noncentral" and (args.colmap or args.calibration or args.opencv) is not None:
        print("warning: the project uses a noncentral lens + mirror rig (project.json \"noncentral\"); these "
              "formats describe central cameras only, so they get its central camera", file=sys.stderr)
    colors, n_sampled = None, 0
    summaries = []
    if args.ply is not None or args.obj is not None or args.colmap is not None:
        colors, n_sampled = export.track_colors(project)
    if args.ply is not None:
        summaries.append(("PLY", export.write_ply(project, args.ply, colors, n_sampled)))
    if args.obj is not None:
        summaries.append(("OBJ", export.write_obj(project, args.obj, colors, cameras=args.obj_cameras)))
    if args.segments is not None:
        summaries.append(("segments", export.write_segments(project, args.segments)))
    if args.colmap is not None:
        summaries.append(("COLMAP", export.write_colmap(project, args.colmap, colors)))
    if args.calibration is not None:
        summaries.append(("calibration", export.write_calibration_json(project, args.calibration)))
    if args.opencv is not None:
        summaries.append(("OpenCV fish-eye", export.write_opencv_fisheye_json(project,
                                                                                  args.opencv)))
    if args.colmap_rig is not None:
        summaries.append(("COLMAP rig", export.write_colmap_rig(project, args.colmap_rig)))
    if args.opencv_stereo is not None:
        summaries.append(("OpenCV stereo", export.write_opencv_stereo_yaml(project, args.opencv_stereo)))
    for kind, s in summaries:
        counts = ", ".join(f"{n} {what}" for n, what in ((s.points, "points"),
                                                         (s.cameras, "cameras"),
                                                         (s.lines, "line segments")) if n)
        where = s.paths[0].parent if kind in ("COLMAP", "COLMAP rig") else s.paths[0]
        print(f"{kind}: {where}" + (f" ({counts})" if counts else ""))
    return 0
