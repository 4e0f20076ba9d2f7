"""The view-field generalisation bench: the lens zoo (core/synthetic/lens_zoo.py) and the four shared real sets.

Prints ONE table. Per case: the error of the view-field centre (px) and of r_max (px) of

* the per-image detector (core.viewfield.detect.detect_view_field on each image: median / max over the images),
* the old merge of those (core.viewfield.precalibration.shared_view_fields: median / max over the images; a
  detection far from the median keeps its own stray fit),
* the joint detector (core.viewfield.joint.detect_view_field_jointly on all images of the lens),

the number of images the joint detector flags and whether it says the calibration rests on an uncertain view
field. Zoo cases: 8 views moving through the textured room, at 480 and 960 px wide, seeded; the truth is the
rendering camera's view field (a full-frame lens has none in view: there the warning must fire). Real sets:
the centre against OCamCalib's calibration where it exists (ocamcalib_fisheye2, calib_results.txt), else, and
the radius always, against the hand-measured circle of one image (docs/viewfield/README.md). Then the broken
cases: cut-outs of the inside of the images (no boundary in view), where the joint detector must refuse
(no boundary found) or warn.

With ``--reconstruct CASE ...`` it prints a second table instead: the many-view reconstruction
(core.pipeline.multi_view.sequence_project.reconstruct_project, as ``omnisfm reconstruct``) of the named cases
(zoo names at the first width, or ``fisheye2:6,13,14,15`` for those real images), once per way of giving the
view field: the old merge of the per-image fits (the product's; also without the many-view lens choice,
``SequenceOptions.lens_choice=False``, "averaged lens": the baseline before it), the joint view field, and the
joint one with the centre refined in the global adjustments (``SequenceOptions.refine_centre``, a prior of 1 % of
r_max), and "product": the project without view fields, as ``omnisfm reconstruct`` finds them
(core.viewfield.joint.lens_view_fields); ``--variants`` picks some of them, also the broken inputs (BROKEN: the
view field given 100 px off, the wrong camera family, dark occluders over a different part of each image's rim),
where the not-trustworthy warning must fire. ``fisheye2:`` alone names all 15 fisheye2 images. Columns:
the final view-field centre error (px), theta(r) error against the truth (the rendering camera; OCamCalib's
calibration for fisheye2) over a grid of pixels within 0.95 r_max (fisheye2: within the board's 250 px) as
median / max (deg), the same over the grid's pixels inside the frame, the lens model (the ladder rung of the
many-view choice and its message), the relative rotations and translation directions of every pair
against the truth (zoo), where the view field came from (the step "view field (all images)"), whether
the result says "the calibration is not trustworthy" (and its verdict) and the seconds.

Rendered images are cached in bench/out/lens_zoo/ (git-ignored), per case, rendering code (a hash of the case
and of the renderer's source, :func:`render_fingerprint`) and cube-map face size
(core.synthetic.lens_zoo.cubemap_face_size: as fine as the lens; the 128-256 px faces before it put the
clipped lenses' many-view theta about 1 deg off, an error of the renderer, not of the calibration). Run: .venv/bin/python bench/lens_zoo.py
[--views 8] [--widths 480 960] [--no-real] [--reconstruct CASE ...]
"""

from __future__ import annotations

import argparse
import hashlib
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.errors import EstimationError  # noqa: E402
from core.io.ocamcalib import read_ocamcalib  # noqa: E402
from core.synthetic.lens_zoo import cubemap_face_size, lens_zoo, render_lens_views  # noqa: E402
from core.viewfield.detect import detect_view_field  # noqa: E402
from core.viewfield.joint import detect_view_field_jointly  # noqa: E402
from core.viewfield.precalibration import shared_view_fields  # noqa: E402

OMNI = REPO.parent / "shared" / "data" / "omni"
CACHE = REPO / "bench" / "out" / "lens_zoo"
SEED = 16
#: hand-measured circles (centre, radius; docs/viewfield/README.md, "Hand measurements")
HAND = {"ocamcalib_fisheye2": ((384.9, 239.7), 285.5), "ocamcalib_fisheye190": ((358.2, 243.7), 292.6),
        "ocamcalib_kaidan_catadioptric": ((324.7, 246.5), 223.7), "omnidir_catadioptric": ((630.5, 434.5), 529.2)}


#: the modules whose code makes the zoo's images: a change to any of them renders the images again
RENDER_SOURCES = ("core/synthetic/lens_zoo.py", "core/synthetic/render.py", "core/synthetic/scenes.py",
                  "core/synthetic/sequences.py")


def render_fingerprint(case) -> str:
    """Eight hex digits of a hash of the case (its camera, size, sensor) and of the rendering code's source, so
    that the cache never serves images that today's renderer would not make."""
    h = hashlib.sha1(repr(case).encode())
    for rel in RENDER_SOURCES:
        h.update((REPO / rel).read_bytes())
    return h.hexdigest()[:8]


def zoo_images(case, width: int, views: int) -> list[np.ndarray]:
    folder = (CACHE / f"{case.name.replace(' ', '_').replace('/', '-').replace(',', '')}_{width}_{views}v_seed{SEED}"
                      f"_face{cubemap_face_size(case.camera)}_r{render_fingerprint(case)}")
    paths = [folder / f"view_{k}.png" for k in range(views)]
    if all(p.is_file() for p in paths):
        return [cv2.imread(str(p), cv2.IMREAD_COLOR) for p in paths]
    images = render_lens_views(case, views, seed=SEED)
    folder.mkdir(parents=True, exist_ok=True)
    for p, img in zip(paths, images):
        cv2.imwrite(str(p), img)
    return images


def _errors(vfs, centre, radius) -> tuple[np.ndarray, np.ndarray]:
    c = np.array([v.center for v in vfs], float)
    return np.hypot(*(c - centre).T), np.array([v.r_max for v in vfs]) - radius


def _cell(values) -> str:
    v = np.abs(np.asarray(values, float))
    if v.size == 0 or not np.any(np.isfinite(v)):
        return "failed"
    return f"{np.nanmedian(v):.2f} / {np.nanmax(v):.2f}" if v.size > 1 else f"{v[0]:.2f}"


def evaluate(name: str, images, centre, radius, boundary: bool) -> str:
    t0 = time.time()
    dets = []
    for img in images:
        try:
            dets.append(detect_view_field(img))
        except EstimationError:
            dets.append(None)
    found = [d.view_field for d in dets if d is not None]
    row = [name, str(len(images))]
    if found and boundary:
        ce, re = _errors(found, centre, radius)
        old = shared_view_fields(found)
        oce, ore = _errors(old, centre, radius)
        row += [_cell(ce), _cell(re), _cell(oce), _cell(ore)]
    else:
        row += ["(no boundary)" if found else "failed"] * 4
    try:
        joint = detect_view_field_jointly(images, detections=dets)
        if boundary:
            jce, jre = _errors([joint.view_field], centre, radius)
            row += [f"{jce[0]:.2f}", f"{jre[0]:+.2f}"]
        else:
            row += ["(no boundary)"] * 2
        row += [f"{joint.confidence:.2f}", str(sum(1 for a in joint.per_image if a.detection is not None
                                                     and not a.agrees)), "yes" if joint.uncertain else "no"]
    except EstimationError:
        row += ["refused"] * 2 + ["-", "-", "refused"]
    row.append(f"{time.time() - t0:.0f}")
    return "| " + " | ".join(row) + " |"


def cut_outs(images) -> list[np.ndarray]:
    """The middle 40 % x 40 % of each image, enlarged back to the image size: no boundary in view."""
    out = []
    for img in images:
        h, w = img.shape[:2]
        crop = img[int(0.3 * h):int(0.7 * h), int(0.3 * w):int(0.7 * w)]
        out.append(cv2.resize(crop, (w, h), interpolation=cv2.INTER_LINEAR))
    return out


FISHEYE2_CALIB = OMNI / "ocamcalib_fisheye2" / "calib_results.txt"
VARIANTS = ("old merge, averaged lens", "old merge", "joint", "joint, centre refined", "product")
#: broken inputs on which the wrong-answer warning must fire: the view field given 100 px off the detected one,
#: the wrong camera family, and dark occluders over a different part of the rim in each image (the per-image fits
#: scatter; the 90th-percentile envelope does not see them). Measured on the clipped and the inside circle at
#: 480 px: the per-image detector copes, every fit stays within 0.1 px of the joint one, and the clipped lens's
#: reconstruction fails at a pair (too few inliers), no answer rather than a wrong one
BROKEN = ("product, view field shifted 100 px", "product, wrong family", "product, scattered per-image fits")
#: experiments, off in the product: "product, repositioned" re-estimates the camera centres from the pairs' own
#: translation directions when the pose check fires (sequence_project.reconstruct_project(reposition=True))
EXPERIMENTS = ("product, repositioned",)
WRONG_FAMILY = {"fisheye": "paracatadioptric", "paracatadioptric": "fisheye", "hyperbolic": "fisheye"}


def occluded_rims(images, seed: int = SEED) -> list[np.ndarray]:
    """Each image with a dark occluder (grey 10) over a random sector of 70-110 deg of its outer third (about the
    frame centre): a hand, a strap or a shadow at the rim of one image, which moves its own view-field fit."""
    rng = np.random.default_rng(seed)
    out = []
    for img in images:
        h, w = img.shape[:2]
        y, x = np.mgrid[0:h, 0:w]
        r = np.hypot(x - (w - 1) / 2, y - (h - 1) / 2)
        a0, width = rng.uniform(0, 360), rng.uniform(70, 110)
        angle = (np.degrees(np.arctan2(y - (h - 1) / 2, x - (w - 1) / 2)) - a0) % 360
        dark = (angle < width) & (r > 0.3 * min(h, w))
        img = img.copy()
        img[dark] = 10
        out.append(img)
    return out


def compared_pixels(centre, reach_px: float) -> np.ndarray:
    """The pixels (N, 2) where theta(r) is compared with the truth: a grid of 41 x 41 over the square of half
    side ``reach_px`` about ``centre`` (2,), those within ``reach_px`` of it."""
    g = np.mgrid[-1:1.0001:0.05, -1:1.0001:0.05].reshape(2, -1).T * reach_px
    return g[np.hypot(*g.T) <= reach_px] + np.asarray(centre, float)


def relative_rotation_errors_deg(poses, true_poses) -> np.ndarray:
    """The rotation errors (deg) of every pair's relative rotation R_i R_j^T of ``poses`` (V Rigid3
    cam_from_world) against those of ``true_poses`` (V Rigid3), i < j: a wrong pose shows in every pair it is in."""
    from core.geometry.rotations import angle_between_rotations

    V = len(poses)
    return np.degrees([angle_between_rotations(poses[i].R @ poses[j].R.T, true_poses[i].R @ true_poses[j].R.T)
                       for i in range(V) for j in range(i + 1, V)])


def relative_direction_errors_deg(poses, true_poses) -> np.ndarray:
    """The angles (deg) between the translation directions of every pair's relative motion, t_j - R_j R_i^T t_i
    (cam_from_world, i < j), of ``poses`` (V Rigid3) and of ``true_poses`` (V Rigid3): what the relative rotations
    do not show, a camera put in the wrong place (the circle inside at 480 px: rotations 3.1 deg off at most,
    the directions of pairs (2, 3) and (4, 5) over 120 deg)."""
    def directions(ps):
        out = []
        for i in range(len(ps)):
            for j in range(i + 1, len(ps)):
                t = ps[j].t - (ps[j].R @ ps[i].R.T) @ ps[i].t
                out.append(t / max(float(np.linalg.norm(t)), 1e-300))
        return np.array(out)

    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", directions(poses), directions(true_poses)), -1.0, 1.0)))


def write_project(folder, images, fov_deg: float | None):
    """A new project in ``folder`` of ``images`` written as view_0.png, view_1.png, … with the nominal field of
    view ``fov_deg`` (None: the lens family's)."""
    from core.io.project import new_project

    paths = []
    for k, img in enumerate(images):
        paths.append(Path(folder) / f"view_{k}.png")
        cv2.imwrite(str(paths[-1]), img)
    return replace(new_project(folder, paths), fov_deg=fov_deg)


def reconstruct_row(name: str, images, variant: str, truth_theta, centre, reach_px: float, family: str,
                    fov_deg: float | None, true_poses=None, rematch: bool = False) -> str:
    """One row of the reconstruction table: ``images`` written to a new project whose view fields follow
    ``variant``, reconstructed (``rematch``: with ``SequenceOptions.rematch``, ``omnisfm reconstruct --rematch``);
    truth_theta(pixels (N, 2)) -> rad, the true centre (2,) and the radius (px) of the compared disc about it."""
    import tempfile

    from core.pipeline.multi_view.sequence import SequenceOptions
    from core.pipeline.multi_view.sequence_project import reconstruct_project
    from core.pipeline.two_view.context import TwoViewOptions, default_sigma_px
    from core.viewfield.joint import view_fields_to_use

    # the pixel noise omnisfm reconstruct assumes for matches found in images (app/cli_io.estimation_sigma)
    two_view = TwoViewOptions(sigma_px=default_sigma_px(True))

    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        project = write_project(tmp, images, fov_deg)
        if variant.startswith("product"):      # the view fields as omnisfm reconstruct finds them
            options = SequenceOptions(camera=WRONG_FAMILY[family] if variant.endswith("family") else family,
                                      two_view=two_view, rematch=rematch)
            if variant.endswith("100 px"):
                vf = shared_view_fields([detect_view_field(img).view_field for img in images])[0]
                vf = replace(vf, center=(vf.center[0] + 100.0, vf.center[1]))
                project = replace(project, images=tuple(replace(im, view_field=vf) for im in project.images))
        else:
            dets = [detect_view_field(img) for img in images]
            if variant.startswith("old merge"):
                vfs = shared_view_fields([d.view_field for d in dets])
            else:
                vfs = view_fields_to_use(detect_view_field_jointly(images, detections=dets)).view_fields
            project = replace(project, images=tuple(replace(im, view_field=vf) for im, vf in zip(project.images, vfs)))
            options = SequenceOptions(camera=family, refine_centre=variant.endswith("refined"),
                                      lens_choice=not variant.endswith("averaged lens"), two_view=two_view,
                                      rematch=rematch)
        try:
            result, done = reconstruct_project(project, options, reposition=variant in EXPERIMENTS)
        except EstimationError as exc:
            fired = "yes" if "not trustworthy" in str(exc) else "no"
            return (f"| {name} | {variant} | failed: {str(exc)[:60]} | | | | | | {fired} (failed) | "
                    f"| {time.time() - t0:.0f} |")
    cam = done.calibration
    px = compared_pixels(centre, reach_px)
    theta = np.arccos(np.clip(cam.pixels_to_rays(px)[:, 2], -1.0, 1.0))
    err = np.degrees(np.abs(theta - truth_theta(px)))
    w, h = done.images[0].size
    in_frame = (px[:, 0] >= 0) & (px[:, 0] <= w - 1) & (px[:, 1] >= 0) & (px[:, 1] <= h - 1)
    frame = f"{np.median(err[in_frame]):.2f} / {err[in_frame].max():.2f}"
    c_err = float(np.hypot(*np.subtract(cam.view_field.center, centre)))
    choice = [s for s in result.steps if s["name"].startswith("lens model choice, all views")]
    model = f"{cam.model.name}" + (f" ({choice[-1].get('message', '')})" if choice else "")
    source = next((s.get("source", "") for s in result.steps if s["name"] == "view field (all images)"), "")
    fired = "yes" if any(w.startswith("the calibration is not trustworthy") for w in result.warnings) else "no"
    poses = pose_check(result.steps)
    rotations = "-"
    if true_poses is not None and len(result.poses) == len(true_poses):
        rot = relative_rotation_errors_deg(result.poses, true_poses)
        direction = relative_direction_errors_deg(result.poses, true_poses)
        rotations = f"{np.median(rot):.2f} / {rot.max():.2f}; {np.median(direction):.1f} / {direction.max():.1f}"
    return (f"| {name} | {variant} | {c_err:.2f} | {np.median(err):.2f} / {err.max():.2f} | {frame} | {rotations} "
            f"| {model} | {source} "
            f"| {fired} ({result.verdict.status}) | {poses} | {time.time() - t0:.0f} |")


def pose_check(steps) -> str:
    """The pose check's outcome of a reconstruction's step records
    (:data:`core.pipeline.multi_view.sequence_project.POSES_STEP`): "fired" or "silent" with its pairs' counts
    (agree / disagree / fit both of those measured)."""
    import re

    from core.pipeline.multi_view.sequence_project import POSES_STEP

    message = next((s.get("message", "") for s in steps if s["name"] == POSES_STEP), "")
    counts = re.search(r"of the (\d+) pairs measured on their own, (\d+) agree with the final poses, (\d+) disagree "
                       r"and (\d+) fit both", message)
    words = f"{counts[2]}/{counts[3]}/{counts[4]} of {counts[1]}" if counts else "no pair measured"
    return ("fired: " if message.startswith("the poses disagree") else "silent: ") + words


def theta_errors_deg(camera, truth, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """|theta error| (deg) of ``camera`` against the truth camera ``truth`` over a grid of pixels within ``reach``
    (px) of the true centre, and which of those pixels lie inside the frame (the same grid as the reconstruction
    table)."""
    px = compared_pixels(np.array(truth.view_field.center), reach)
    theta = np.arccos(np.clip(camera.pixels_to_rays(px)[:, 2], -1.0, 1.0))
    true = np.arccos(np.clip(truth.pixels_to_rays(px)[:, 2], -1.0, 1.0))
    return np.degrees(np.abs(theta - true)), px


def rim_theta_std_deg(result) -> float:
    """The standard error (deg) of a two-view result's theta at 0.95 r_max over its inliers, the larger of its
    adjustment's and the block jackknife's (:func:`core.pipeline.two_view.influence.theta_influence`; the
    coefficients its ladder rung holds at 0 fixed)."""
    from core.pipeline.multi_view.lens_choice import ladder_rung
    from core.pipeline.two_view.influence import theta_influence

    cam = result.camera
    rung = ladder_rung(cam)
    m = result.matches[result.point_match_index]
    influence = theta_influence(cam, result.R, result.t, result.points3d, m[:, :2], m[:, 2:],
                                () if rung is None else rung[1], result.camera2(),
                                radii=np.array([0.95 * cam.r_max]))
    return float(np.degrees(influence.theta_std[0]))


#: two-view goal of issue 16: theta within this (deg), else a warning saying why not
TWO_VIEW_GOAL_DEG = 0.5


def pair_cases(names: list[str], widths: list[int], views: int, n_pairs: int) -> None:
    """The two-view table: per zoo case and width, the ``n_pairs`` image pairs with the most tentative matches
    (those a user would pick), each through ``omnisfm autocalibrate --camera auto``'s route
    (:func:`core.pipeline.two_view.autocalibrate.autocalibrate_images`, seed 0): inliers, centre error, theta error
    within 0.95 r_max (median / max, deg), the verdict and whether it is within TWO_VIEW_GOAL_DEG or warned."""
    from core.features.guided import STRONG_FEATURES
    from core.features.points import detect_features, match_features
    from core.pipeline.two_view.autocalibrate import autocalibrate_images

    print("| case | pair | tentative | inliers | model | centre err px | theta err median / max deg "
          "| theta std at 0.95 r_max deg | verdict | warnings | goal (theta <= 0.5 or warned) | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for width in widths:
        zoo = {c.name: c for c in lens_zoo(width)}
        for name in names:
            case = zoo[name]
            images = zoo_images(case, width, views)
            vf = case.camera.view_field
            feats = [detect_features(img, vf, STRONG_FEATURES) for img in images]
            counts = {(i, j): len(match_features(feats[i], feats[j], STRONG_FEATURES).xy)
                      for i in range(views) for j in range(i + 1, views)}
            for (i, j) in sorted(counts, key=lambda k: -counts[k])[:n_pairs]:
                t0 = time.time()
                label = f"| {name}, {width} px | ({i}, {j}) | {counts[(i, j)]} |"
                try:
                    res = autocalibrate_images(images[i], images[j], camera="auto", seed=0)
                except EstimationError as exc:
                    print(f"{label} failed: {str(exc)[:80]} | | | | | | | yes (failed) | {time.time() - t0:.0f} |",
                          flush=True)
                    continue
                err, _px = theta_errors_deg(res.camera, case.camera, 0.95 * case.camera.r_max)
                se = rim_theta_std_deg(res)
                c_err = float(np.hypot(*np.subtract(res.camera.view_field.center, vf.center)))
                # a result off the goal must say so: a verdict other than good, whose reasons name why, or the warning
        # that two views do not determine theta(r) to the goal (core.pipeline.two_view.influence)
                precision = next((w for w in res.warnings if w.startswith("two views do not determine")), None)
                goal = ("yes" if float(err.max()) <= TWO_VIEW_GOAL_DEG else
                        f"yes ({res.verdict.status}: {res.verdict.reasons[0][:80]})" if res.verdict.status != "good"
                        else f"yes (warned: {precision[:70]})" if precision is not None else "NO")
                print(f"{label} {len(res.inliers)} | {res.camera.model.name} | {c_err:.2f} "
                      f"| {np.median(err):.2f} / {err.max():.2f} | {se:.2f} | {res.verdict.status} | {len(res.warnings)}: "
                      f"{'; '.join(w[:90] for w in res.warnings)[:240]} | {goal} | {time.time() - t0:.0f} |",
                      flush=True)

def true_matches(case, width: int, views: int, images=None):
    """The product's tentative matches of every pair of a zoo case's images against the truth: each match's pixel in
    the first image cast along the rendering camera's ray to the room's box (the true 3D point), projected into
    the second image through its true pose. Returns the images' true cam_from_world poses (V Rigid3), and per
    pair (i, j, matches (M, 4), true points (M, 3), the distance (M,) px of the second pixel from the true
    projection, its component (M,) px away from the centre, visible (M,) bool). ``images``: the case's rendered views
    (None: :func:`zoo_images`)."""
    from core.geometry.transforms import Rigid3
    from core.parallel import SerialExecutor
    from core.pipeline.multi_view.sequence_project import detect_all, match_all_pairs
    from core.synthetic.lens_zoo import zoo_poses
    from core.synthetic.scenes import RoomGeometry

    room = RoomGeometry()
    half = np.array([room.width, room.height, room.depth]) / 2
    images = zoo_images(case, width, views) if images is None else images
    cam = case.camera
    vfs = [cam.view_field] * views
    feats = detect_all(images, vfs, executor=SerialExecutor())
    matches = match_all_pairs(images, vfs, views, features=feats, executor=SerialExecutor())
    poses = zoo_poses(views, SEED, room)
    out = []
    for (i, j), m in matches.items():
        if len(m) == 0:
            continue
        (ci, Ri), (cj, Rj) = poses[i], poses[j]
        d = cam.pixels_to_rays(m[:, :2]) @ Ri.T                        # world directions of image i's rays
        with np.errstate(divide="ignore", invalid="ignore"):
            t_axis = np.where(d > 0, (half - ci) / d, np.where(d < 0, (-half - ci) / d, np.inf))
        X = ci + t_axis.min(axis=1)[:, None] * d
        px, visible = cam.rays_to_pixels((X - cj) @ Rj)                 # Rj^T (X - cj), row-wise
        outward = m[:, 2:] - np.asarray(cam.view_field.center)
        outward /= np.maximum(np.linalg.norm(outward, axis=1, keepdims=True), 1e-12)
        out.append((i, j, m, X, np.hypot(*(m[:, 2:] - px).T), np.sum((m[:, 2:] - px) * outward, axis=1), visible))
    return [Rigid3(R.T, -R.T @ c) for c, R in poses], out


def floor_case(name: str, width: int, views: int, inlier_px: float = 2.0) -> None:
    """What the images support, without the pipeline: the renderer and matcher against the truth
    (:func:`true_matches`: the share of the tentative matches within ``inlier_px`` of their true projection, their
    median error and mean outward offset per ring of r / r_max), then the many-view adjustment of those matches
    started from the truth (true poses and points; fisheye_asin, which holds the zoo's equi-angular lenses at
    b = 0, started at b = 0.02; a lens without a boundary from the product's start instead: the image centre,
    half the diagonal and the default nominal field of view), with the centre fixed and free (prior 1 % of r_max,
    or the product's guessed-centre prior), Cauchy loss at 1 px. theta against the truth over the pixels of
    :func:`compared_pixels` (within 0.95 r_max; a lens without a boundary: over the frame)."""
    from core.cameras.base import Camera
    from core.cameras.registry import make_model
    from core.optim.bundle import BundleOptions, BundleProblem, CentrePrior, bundle_adjust
    from core.pipeline.multi_view.sequence_project import GUESSED_CENTRE_STD_FRACTION
    from core.pipeline.two_view.context import DEFAULT_FOV_DEG
    from core.viewfield.joint import SYSTEMATIC_FRACTION, nominal_view_field

    case = {c.name: c for c in lens_zoo(width)}[name]
    cam = case.camera
    poses, pairs = true_matches(case, width, views)
    error = np.concatenate([p[4] for p in pairs])
    outward = np.concatenate([p[5] for p in pairs])
    visible = np.concatenate([p[6] for p in pairs])
    ring = cam.view_field.precalibrated_radius(np.concatenate([p[2][:, 2:] for p in pairs])) / cam.r_max
    good = visible & (error < inlier_px)
    print(f"{name}, {width} px: {len(error)} tentative matches, {good.mean():.2f} within {inlier_px:g} px of the "
          f"truth; of those median {np.median(error[good]):.3f} px, {np.mean(error[good] < 1.0):.2f} within 1 px")
    for lo, hi in ((0.0, 0.5), (0.5, 0.8), (0.8, 0.9), (0.9, 0.95), (0.95, 1.01)):
        sel = good & (ring >= lo) & (ring < hi)
        if sel.sum() > 1:
            print(f"  r / r_max {lo:.2f}-{hi:.2f}: {sel.sum()} matches, median {np.median(error[sel]):.3f} px, "
                  f"mean outward {outward[sel].mean():+.3f} +- {outward[sel].std() / np.sqrt(sel.sum()):.3f} px")
    points, obs, n_points = [], [], 0
    for i, j, m, X, e, _, vis in pairs:         # each true match is a point seen by its two images
        ok = vis & (e < inlier_px)
        k = n_points + np.arange(int(ok.sum()))
        n_points += len(k)
        points.append(X[ok])
        obs.append(np.column_stack([np.full(len(k), i), k, m[ok, :2]]))
        obs.append(np.column_stack([np.full(len(k), j), k, m[ok, 2:]]))
    points, obs = np.concatenate(points), np.concatenate(obs)
    if case.boundary_visible:
        theta_max = float(cam.theta_of_r(np.array([cam.r_max]))[0])
        start = Camera(make_model("fisheye_asin"), np.array([cam.r_max / theta_max, 0.02]), cam.view_field)
        prior_px, reach = SYSTEMATIC_FRACTION * cam.r_max, 0.95 * cam.r_max
    else:
        vf = nominal_view_field(*case.image_size)
        start = Camera(make_model("fisheye_asin"), np.array([vf.r_max / math.radians(DEFAULT_FOV_DEG / 2), 0.02]), vf)
        prior_px, reach = GUESSED_CENTRE_STD_FRACTION * vf.r_max, None
    for free in (False, True):
        prior = CentrePrior([start.view_field.center], prior_px, 0.5) if free else None
        res = bundle_adjust(BundleProblem(start, poses, points, obs, centre_prior=prior),
                            BundleOptions(loss="cauchy", loss_scale_px=1.0, pose_std=False,
                                          freeze_intrinsics=() if free else ("centre",)))
        fitted = res.cameras[0]
        if reach is None:
            W, H = case.image_size
            px = np.mgrid[0:W:4, 0:H:4].reshape(2, -1).T.astype(float)
            err = np.degrees(np.abs(np.arccos(np.clip(fitted.pixels_to_rays(px)[:, 2], -1, 1))
                                    - np.arccos(np.clip(cam.pixels_to_rays(px)[:, 2], -1, 1))))
        else:
            err, _px = theta_errors_deg(fitted, cam, reach)
        c_err = float(np.hypot(*np.subtract(fitted.view_field.center, cam.view_field.center)))
        print(f"  adjusted from the truth, centre {'free (prior %.1f px)' % prior_px if free else 'fixed'}: "
              f"{len(obs)} observations, RMS {res.rms_px:.3f} px, centre err {c_err:.2f} px, theta err median / max "
              f"{np.median(err):.3f} / {err.max():.3f} deg {'over the frame' if reach is None else 'within 0.95 r_max'}"
              f", {fitted.model.name} {np.round(fitted.params, 4).tolist()}")


def reconstruct_cases(names: list[str], width: int, views: int, variants=VARIANTS, rematch: bool = False) -> None:
    print("| case | view field | final centre err px | theta err median / max deg | the same in the frame "
          "| relative rotations; translation directions err median / max deg | model | view field source | not-trustworthy warning (verdict) "
          "| pose check (pairs agree / disagree / fit both) | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    zoo = {c.name: c for c in lens_zoo(width)}
    for name in names:
        if name.startswith("fisheye2:"):
            numbers = [int(v) for v in name.split(":", 1)[1].split(",") if v]
            images = [cv2.imread(str(OMNI / "ocamcalib_fisheye2" / f"Fisheye2_{k}.jpg"), cv2.IMREAD_UNCHANGED)
                      for k in (numbers or range(1, 16))]
            row_c, col_c = read_ocamcalib(FISHEYE2_CALIB).center_rc
            ocam = read_ocamcalib(FISHEYE2_CALIB)
            truth = lambda px: np.arccos(np.clip(ocam.pixels_to_rays(px)[:, 2], -1.0, 1.0))  # noqa: E731
            args = (truth, np.array([col_c, row_c]), 250.0, "fisheye", 180.0)
            label = f"ocamcalib_fisheye2 images {','.join(map(str, numbers))} (vs OCamCalib)"
        else:
            case = zoo[name]
            images = zoo_images(case, width, views)
            cam = case.camera
            truth = (lambda c: lambda px: np.arccos(np.clip(c.pixels_to_rays(px)[:, 2], -1.0, 1.0)))(cam)
            from core.geometry.transforms import Rigid3
            from core.synthetic.lens_zoo import zoo_poses

            true_poses = [Rigid3(R.T, -R.T @ c) for c, R in zoo_poses(views, SEED)]
            args = (truth, np.array(cam.view_field.center), 0.95 * cam.r_max, cam.model.family, None, true_poses)
            label = f"{name}, {width} px, {views} views"
        for variant in variants:
            shown = occluded_rims(images) if variant.endswith("scattered per-image fits") else images
            print(reconstruct_row(label, shown, variant, *args, rematch=rematch), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--widths", type=int, nargs="+", default=[480, 960])
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--reconstruct", nargs="+", metavar="CASE", help="the reconstruction table of these cases")
    ap.add_argument("--pairs", nargs="+", metavar="CASE", help="the two-view table of these zoo cases")
    ap.add_argument("--floor", nargs="+", metavar="CASE", help="what the images of these zoo cases support "
                    "(the renderer and matcher against the truth, the adjustment started from the truth)")
    ap.add_argument("--n-pairs", type=int, default=2, help="pairs per case and width of the two-view table")
    ap.add_argument("--variants", nargs="+", choices=VARIANTS + BROKEN + EXPERIMENTS, default=list(VARIANTS),
                    help="the view-field variants of the reconstruction table")
    ap.add_argument("--rematch", action="store_true", help="the reconstructions with SequenceOptions.rematch "
                    "(omnisfm reconstruct --rematch)")
    args = ap.parse_args()
    if args.floor:
        for width in args.widths:
            for name in args.floor:
                floor_case(name, width, args.views)
        return
    if args.pairs:
        pair_cases(args.pairs, args.widths, args.views, args.n_pairs)
        return
    if args.reconstruct:
        for width in args.widths:
            reconstruct_cases(args.reconstruct, width, args.views, args.variants, args.rematch)
        return
    print("| case | images | per-image centre err (median / max) px | per-image r err px | old merge centre err px "
          "| old merge r err px | joint centre err px | joint r err px | joint confidence | flagged | uncertain "
          "warning | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    broken = []
    for width in args.widths:
        for case in lens_zoo(width):
            images = zoo_images(case, width, args.views)
            vf = case.camera.view_field
            print(evaluate(f"{case.name}, {width} px", images, np.array(vf.center), vf.r_max,
                           case.boundary_visible), flush=True)
            if case.boundary_visible and width == args.widths[0]:
                broken.append((f"cut-outs of {case.name}, {width} px", cut_outs(images)))
    if not args.no_real:
        for folder, (hand_c, hand_r) in HAND.items():
            paths = sorted((OMNI / folder).glob("*.jpg"))
            images = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in paths]
            centre, what = np.array(hand_c), "hand circle"
            calib = OMNI / folder / "calib_results.txt"
            if calib.is_file():
                row_c, col_c = read_ocamcalib(calib).center_rc
                centre, what = np.array([col_c, row_c]), "OCamCalib centre"
            print(evaluate(f"{folder} (real, vs {what})", images, centre, hand_r, True), flush=True)
            broken.append((f"cut-outs of {folder} (real)", cut_outs(images)))
    for name, images in broken:
        print(evaluate(name, images, np.zeros(2), math.nan, False), flush=True)


if __name__ == "__main__":
    main()
