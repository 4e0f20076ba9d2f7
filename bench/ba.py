"""Speed of the point bundle adjustment (core/optim/bundle.py), with baselines measured in the same run.

Problems (fish-eye "fisheye_asin" 190 deg, sigma = 0.5 px, box room; start: poses perturbed by 1.5 deg / 5 %,
intrinsics by 5 %, points by 3 cm):
* 2 views x 2000 points (two_view "general");
* 36 views x 20000 observations (the turntable of Mičušík–Pajdla §4.1.3, 10 deg steps).

Ours: LM + Schur complement on the points, analytic Jacobians, one BLAS thread. Baselines on the same start and
the same residuals (pixel reprojection, same parametrisation and gauge):
* scipy.optimize.least_squares (trust-region reflective, '2-point' finite differences grouped by the exact
  ``jac_sparsity`` pattern, lsmr);
* pycolmap's Ceres bundle adjustment with the OPENCV_FISHEYE model (optional extra "bench"), on the same size
  problems seen by an OpenCV fish-eye (our "kannala_brandt") camera, restricted to rays under 85 degrees
  because COLMAP projects through x/z, y/z.

    .venv/bin/python bench/ba.py

Measured (2026-12-13, quiet 2-core box, best of 3; "before" = the sparse-JᵀJ Schur path with λ₀ = 1e-3):
  vs scipy        2x2000: 11.2x -> 106x faster     36x20000: 24.7x -> 115x faster   (same final cost)
  vs pycolmap     2x2000: 6.5x -> 1.56x its time   36x20000: 4.1x -> 1.02x its time
  (2x2000: 0.218 s / 11 iterations -> 0.054 s / 6; 36x20000: 2.53 s / 19 -> 0.65 s / 13; Ceres: 12 and 30.)
Per iteration 2.3-3.1x from building U, W, V and g straight from the Jacobian blocks (core/optim/schur.py
``NormalEquations``), the rest from the bundle's initial damping λ₀ = 1e-5 (BundleOptions.initial_lambda).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # one BLAS thread for ours and scipy (a shared 2-core box)
import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from core.cameras.base import Camera  # noqa: E402
from core.cameras.registry import make_model  # noqa: E402
from core.geometry.rotations import so3_exp  # noqa: E402
from core.optim.bundle import (BundleEvaluator, BundleOptions, BundleProblem, bundle_adjust,  # noqa: E402
                               gauge_frozen_poses)
from core.synthetic import box_room, observe, turntable, two_view  # noqa: E402
from core.geometry.transforms import Rigid3  # noqa: E402
from core.viewfield.precalibration import ViewField  # noqa: E402

SIGMA = 0.5
#: scipy's budget of function evaluations (it is at our final cost to ~1e-5 by then)
SCIPY_MAX_NFEV = 200
#: ours and pycolmap are timed best of this many runs (a shared machine); scipy once
REPEATS = 3
VF = ViewField((515.3, 508.1), (480.0, 474.0), 15.0)


def fisheye_camera(vf: ViewField = VF) -> Camera:
    model = make_model("fisheye_asin")
    return Camera(model, model.initial_params(vf.r_max, np.radians(95.0)), vf)


def make_problem(kind: str, camera: Camera, seed: int = 0, max_theta_deg: float = 180.0):
    """(truth BundleProblem, perturbed start BundleProblem) of the given kind ("2x2000" or "36x20000")."""
    rng = np.random.default_rng(seed)
    if kind == "2x2000":
        poses = list(two_view("general", 0.6, rng))
        scene = box_room(rng, n_surface=6000, n_clutter=1000)
    else:
        poses = turntable(36, radius=0.3, step_deg=10.0)
        scene = box_room(rng, n_surface=4000, n_clutter=800)
    obs = observe(camera, poses, scene.points, SIGMA, rng)
    vis = obs.visible.copy()
    if max_theta_deg < 180:
        for i, p in enumerate(poses):
            X = p.apply(scene.points)
            vis[i] &= X[:, 2] > np.cos(np.radians(max_theta_deg)) * np.linalg.norm(X, axis=1)
    vis[:, vis.sum(axis=0) < 2] = False
    order = rng.permutation(vis.shape[1])
    if kind == "2x2000":
        keep = order[vis[:, order].all(axis=0)][:2000]
    else:   # points in random order until 20000 observations
        counts = vis[:, order].sum(axis=0)
        keep = order[: int(np.searchsorted(np.cumsum(counts), 20000) + 1)]
    keep = np.sort(keep)
    img, pt = np.nonzero(vis[:, keep])
    observations = np.column_stack([img, pt, obs.pixels[:, keep][img, pt]])
    points = scene.points[keep]
    if kind != "2x2000":
        observations = observations[:20000]
        seen = np.bincount(observations[:, 1].astype(int), minlength=len(keep))
        observations = observations[seen[observations[:, 1].astype(int)] >= 2]
        used = np.flatnonzero(seen >= 2)
        new_index = np.full(len(keep), -1)
        new_index[used] = np.arange(len(used))
        observations[:, 1] = new_index[observations[:, 1].astype(int)]
        points = points[used]
    truth = BundleProblem(camera, poses, points, observations)
    start_poses = [poses[0]]
    for p in poses[1:]:
        axis = rng.normal(size=3)
        dR = so3_exp(np.radians(1.5) * axis / np.linalg.norm(axis))
        start_poses.append(Rigid3(dR @ p.R, p.t + 0.05 * np.linalg.norm(p.t) * rng.normal(size=3) / np.sqrt(3)))
    full = camera.full_params.copy()
    n = len(camera.params)
    full[:n] *= 1 + 0.05 * rng.choice([-1.0, 1.0], size=n)
    full[n:] += 3.0 * rng.choice([-1.0, 1.0], size=2)
    start = BundleProblem(camera.with_full_params(full), start_poses,
                          points + rng.normal(scale=0.03, size=points.shape), observations)
    return truth, start


# ---- scipy baseline -------------------------------------------------------------------------------------

def scipy_bundle(start: BundleProblem, gauge_frozen: np.ndarray):
    """least_squares over the same local parameters (ω, t per pose minus the gauge, full_params, points)."""
    ev = BundleEvaluator(start)
    v0 = ev.initial_values()
    cam0 = start.cameras[0]
    V, P = len(start.poses), len(start.points3d)
    R0 = v0["poses"][:, :9].reshape(V, 3, 3)
    t0 = v0["poses"][:, 9:]
    free_pose = ~gauge_frozen.reshape(-1)
    n_pose, n_cam = int(free_pose.sum()), len(cam0.full_params)
    img, pt, pixels = ev.img, ev.pt, ev.pixels

    def unpack(z):
        local = np.zeros(V * 6)
        local[free_pose] = z[:n_pose]
        local = local.reshape(V, 6)
        R = so3_exp(local[:, :3]) @ R0
        t = t0 + local[:, 3:]
        full = z[n_pose:n_pose + n_cam]
        X = z[n_pose + n_cam:].reshape(P, 3)
        return R, t, full, X

    def fun(z):
        R, t, full, X = unpack(z)
        try:
            cam = cam0.with_full_params(full)
        except ValueError:
            return np.full(2 * len(img), 1e6)
        Xc = np.einsum("mij,mj->mi", R[img], X[pt]) + t[img]
        px, _ = cam.rays_to_pixels(Xc)
        return (px - pixels).ravel()

    # sparsity: rows of observation o touch its pose's free columns, every camera column and its point
    pose_col = np.full(V * 6, -1)
    pose_col[free_pose] = np.arange(n_pose)
    pose_col = pose_col.reshape(V, 6)
    rows, cols = [], []
    M = len(img)
    for k in range(6):                       # vectorised over observations, a loop over 6 + 3 + n_cam columns
        c = pose_col[img, k]
        ok = c >= 0
        for d in range(2):
            rows.append(2 * np.flatnonzero(ok) + d)
            cols.append(c[ok])
    for k in range(n_cam):
        for d in range(2):
            rows.append(2 * np.arange(M) + d)
            cols.append(np.full(M, n_pose + k))
    for k in range(3):
        for d in range(2):
            rows.append(2 * np.arange(M) + d)
            cols.append(n_pose + n_cam + 3 * pt + k)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    n = n_pose + n_cam + 3 * P
    S = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(2 * M, n))
    z0 = np.concatenate([np.zeros(n_pose), cam0.full_params, start.points3d.ravel()])
    t = time.perf_counter()
    res = least_squares(fun, z0, jac_sparsity=S, method="trf", tr_solver="lsmr", x_scale="jac",
                        ftol=1e-9, xtol=1e-12, gtol=1e-12, max_nfev=SCIPY_MAX_NFEV)
    return time.perf_counter() - t, res.cost, res.nfev


# ---- pycolmap baseline ------------------------------------------------------------------------------------

def opencv_fisheye_cost(params, R, t, points, img, pt, pixels) -> float:
    """0.5 Σ |π(R X + t) - p|² with COLMAP's OPENCV_FISHEYE π (fx, fy, cx, cy, k1..k4), theta = atan2(ρ, z)."""
    fx, fy, cx, cy, k1, k2, k3, k4 = params
    Xc = np.einsum("mij,mj->mi", R[img], points[pt]) + t[img]
    rho = np.hypot(Xc[:, 0], Xc[:, 1])
    th = np.arctan2(rho, Xc[:, 2])
    th2 = th * th
    thd = th * (1 + th2 * (k1 + th2 * (k2 + th2 * (k3 + th2 * k4))))
    s = thd / np.maximum(rho, 1e-300)
    px = np.stack([fx * s * Xc[:, 0] + cx, fy * s * Xc[:, 1] + cy], axis=1)
    return 0.5 * float(np.sum((px - pixels) ** 2))


def pycolmap_bundle(start: BundleProblem, image_size: tuple[int, int]):
    """Ceres BA of pycolmap on the same start, OPENCV_FISHEYE from our kannala_brandt camera (circular view
    field, so fx = fy = f and the same k1..k4); COLMAP refines fx and fy separately (one parameter more).

    Returns (seconds of the solve, final cost 0.5 Σ r² recomputed from COLMAP's result, Ceres summary text:
    iterations, accepted steps, linear solver, threads).
    """
    import pycolmap

    cam = start.cameras[0]
    f, k1, k2, k3, k4 = cam.params
    cx, cy = cam.view_field.center
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="OPENCV_FISHEYE", width=image_size[0],
                                                    height=image_size[1], params=[f, f, cx, cy, k1, k2, k3, k4],
                                                    camera_id=1))
    point_ids = [rec.add_point3D(X, pycolmap.Track()) for X in start.points3d]
    ev = BundleEvaluator(start)
    for i, pose in enumerate(start.poses):
        sel = np.flatnonzero(ev.img == i)
        image = pycolmap.Image(name=f"{i:03d}", keypoints=ev.pixels[sel], camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(pose.R), pose.t))
        for k, o in enumerate(sel):
            rec.add_observation(point_ids[int(ev.pt[o])], pycolmap.TrackElement(i + 1, k))
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_principal_point = True
    options.print_summary = False
    config = pycolmap.BundleAdjustmentConfig()
    for i in range(len(start.poses)):
        config.add_image(i + 1)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    t = time.perf_counter()
    summary = pycolmap.create_default_bundle_adjuster(options, config, rec).solve()
    seconds = time.perf_counter() - t
    poses = [rec.images[i + 1].cam_from_world().matrix() for i in range(len(start.poses))]
    R = np.array([P[:, :3] for P in poses])
    tr = np.array([P[:, 3] for P in poses])
    points = np.array([rec.points3D[j].xyz for j in point_ids])
    cost = opencv_fisheye_cost(np.asarray(rec.cameras[1].params), R, tr, points, ev.img, ev.pt, ev.pixels)
    cs = summary.ceres_summary
    info = (f"{cs.num_successful_steps + cs.num_unsuccessful_steps} iterations ({cs.num_successful_steps} "
            f"accepted), {str(cs.linear_solver_type_used).split('.')[-1]}, {cs.num_threads_used} thread(s)")
    return seconds, cost, info


def opencv_fisheye_camera() -> Camera:
    """Our "kannala_brandt" (= OpenCV fish-eye) 190 deg camera on a circular view field."""
    model = make_model("kannala_brandt")
    vf = ViewField.circle(515.3, 508.1, 480.0)
    return Camera(model, model.initial_params(vf.r_max, np.radians(95.0)), vf)


def best_of(n: int, run):
    """(minimum seconds over n runs, the last result) of run() -> (seconds, result)."""
    times, result = [], None
    for _ in range(n):
        seconds, result = run()
        times.append(seconds)
    return min(times), result


def timed_bundle(start: BundleProblem):
    t = time.perf_counter()
    result = bundle_adjust(start, BundleOptions())
    return time.perf_counter() - t, result


def compare_with_pycolmap() -> None:
    try:
        import pycolmap
    except ImportError as exc:
        print(f"pycolmap: not measured ({exc}); install the optional extra: pip install -e '.[bench]'")
        return
    print(f"pycolmap {pycolmap.__version__} (Ceres, OPENCV_FISHEYE), rays under 85 deg (COLMAP projects "
          f"through x/z), same start, best of {REPEATS} runs each (ours: the whole bundle_adjust call with its "
          f"statistics; pycolmap: building its Ceres problem and the solve):")
    for kind in ("2x2000", "36x20000"):
        _, start = make_problem(kind, opencv_fisheye_camera(), seed=1, max_theta_deg=85.0)
        t_ours, ours = best_of(REPEATS, lambda: timed_bundle(start))
        t_colmap, (cost_colmap, info) = best_of(
            REPEATS, lambda: (lambda s, c, i: (s, (c, i)))(*pycolmap_bundle(start, (1031, 1017))))
        print(f"  {kind}: {len(start.poses)} views, {len(start.points3d)} points, {len(start.observations)} obs")
        print(f"    ours    : {t_ours:7.3f} s  final cost {ours.final_cost:.6f} ({ours.iterations} iterations, "
              f"{ours.termination})")
        print(f"    pycolmap: {t_colmap:7.3f} s  final cost {cost_colmap:.6f} ({info})")
        print(f"    time ratio ours / pycolmap = {t_ours / t_colmap:.2f} (goal <= 3), cost ratio ours / pycolmap = "
              f"{ours.final_cost / cost_colmap:.6f}, difference {ours.final_cost - cost_colmap:.3f} (COLMAP fits fx "
              f"and fy separately: one free parameter more lowers the ML cost by sigma^2 / 2 = "
              f"{SIGMA ** 2 / 2:.3f} on average)")


def main() -> None:
    print("point bundle adjustment: ours (LM + Schur, analytic Jacobians) vs baselines, same start\n")
    for kind in ("2x2000", "36x20000"):
        truth, start = make_problem(kind, fisheye_camera())
        M = len(start.observations)
        t_ours, ours = best_of(REPEATS, lambda: timed_bundle(start))
        t_sp, cost_sp, nfev = scipy_bundle(start, gauge_frozen_poses(start, BundleOptions()))
        print(f"{kind}: {len(start.poses)} views, {len(start.points3d)} points, {M} observations")
        print(f"  ours : {t_ours:7.3f} s  final cost {ours.final_cost:.6f}  RMS {ours.rms_px:.4f} px  "
              f"({ours.iterations} iterations, {ours.termination})")
        print(f"  scipy: {t_sp:7.3f} s  final cost {cost_sp:.6f}  ({nfev} evaluations"
              f"{', the max_nfev budget' if nfev >= SCIPY_MAX_NFEV else ''})")
        print(f"  speed ratio scipy / ours = {t_sp / t_ours:.1f}x (goal >= 10x), cost ratio ours / scipy = "
              f"{ours.final_cost / cost_sp:.6f}\n")
    compare_with_pycolmap()


if __name__ == "__main__":
    main()
