"""Projective cameras from line correspondences: the linear trifocal tensor and the registration of triplets.

Bartoli & Sturm §6.2 ('books'): trifocal tensors of image triplets by the linear method (Hartley & Zisserman
§15.2 / §16.2), cameras from each tensor (HZ §15.1, Algorithm 15.1), triplets registered into one projective
frame, then QLIN2 over all views and the projective MLE (:mod:`core.pipeline.lines.from_scratch`).

* Tensor: with cameras P = [I | 0], P' = [A | a4], P'' = [B | b4], T_i = a_i b4ᵀ − a4 b_iᵀ (HZ eq. 15.1) and a
  line seen as l, l', l'' satisfies l_i ∝ l'ᵀ T_i l'' (HZ eq. 15.3). Rather than [l]x (l'ᵀ T_i l'') = 0 with the
  measured line l of view 1, each of its two measured endpoints x gives xᵀ (l'ᵀ T_i l'')_i = 0 (two linear
  equations per line, as LIN's endpoint rows of eq. 9), so >= 13 lines determine T: min ‖A t‖, ‖t‖ = 1 (SVD),
  in coordinates normalised per image (centroid of the endpoints at 0, RMS distance √2; HZ §4.4.4).
  Measured on VGG merton1 (3 views, 295 lines), after QLIN2 with the tensor's cameras: 3.43 px with the
  line-line-line rows and algebraic refinement, 0.305 px with the endpoint rows (given cameras: 0.272 px).
  The tensor is then made geometrically valid by algebraic minimisation (HZ Algorithm 16.2).
* Cameras (HZ Algorithm 15.1): epipoles e' ⊥ the left null vectors of T_1, T_2, T_3, e'' ⊥ their right null
  vectors (unit norm); P' = [[T1, T2, T3] e'' | e'], P'' = [(e'' e''ᵀ − I)[T1ᵀ, T2ᵀ, T3ᵀ] e' | e''].
* Registration: a triplet (i, j, k) with i, j already in the common frame gives cameras P^B in its own frame;
  H (4 x 4) minimises Σ_m ‖P^B_m H − λ_m P^A_m‖² over m = i, j (both cameras normalised to unit norm in
  normalised image coordinates; a linear least-squares problem in (H, λ_i, λ_j)), and P_k = P^B_k H. Two
  cameras fix the projective frame. Views are added in order along consecutive triplets (k−2, k−1, k); when
  that triplet shares fewer than ``min_lines`` lines or its lines are degenerate (rank-deficient system, e.g.
  13 lines of which two are dependent, seen on VGG model_house), the registered pairs sharing the most lines
  with k are tried; of the triplets that give a camera, the one whose camera best reprojects the lines already
  triangulated in the registered views is kept (with ``compare_resection`` the camera resected from those lines
  competes too; measured after the MLE, model_house / corridor: 0.3700 / 0.2716 px with it, 0.3629 / 0.2713
  px without, so it is off by default), and views that cannot be reached yet are retried after the others.
* Resection (when no triplet reaches a view, e.g. VGG model_house view 7 sees only 12 lines): the lines seen in
  >= 2 registered views are triangulated (QLIN2) and the camera follows linearly from >= 6 of them
  (two points X of each 3D line give lᵀ P X = 0).
* The initial triplet's cameras can be given (``initial``), e.g. the best of several tensors of random line
  subsets (:func:`triplet_cameras` with a ``line_mask``; the multi-start of
  :mod:`core.pipeline.lines.from_scratch`): the 3-view line MLE has several minima.
* Registration errors accumulate along a chain of triplets (measured on VGG model_house: QLIN2 24.5 px after
  chaining 10 views, MLE stuck at 8.1 px): an optional ``refine`` callback re-estimates the registered cameras
  after every added view.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from core.errors import EstimationError, InputError
from core.geometry.lines import LineGeometryError, points_from_plucker
from core.solvers.line_triangulation import reprojection_rms, triangulate_lines

MIN_LINES = 13
MIN_RESECTION_LINES = 6


@dataclass(frozen=True)
class TrifocalOptions:
    min_lines: int = MIN_LINES
    algebraic: bool = True          # algebraic minimisation after the linear tensor (HZ Algorithm 16.2)
    compare_resection: bool = False  # a resected camera competes with the triplet cameras (module doc)
    initial_triplet: tuple[int, int, int] = (0, 1, 2)   # the views whose tensor starts the chain

    def __post_init__(self) -> None:
        if not (isinstance(self.min_lines, int) and self.min_lines >= MIN_LINES):
            raise InputError(f"min_lines must be an integer >= {MIN_LINES}, got {self.min_lines!r}")
        t = tuple(self.initial_triplet)
        if len(t) != 3 or len(set(t)) != 3 or not all(isinstance(v, (int, np.integer)) and v >= 0 for v in t):
            raise InputError(f"initial_triplet must be 3 distinct view indices, got {self.initial_triplet!r}")


@dataclass(frozen=True)
class CamerasFromLines:
    """Cameras P (V, 3, 4) in one projective frame (pixels), the triplets used (i, j, k) per added view
    (k the added view; the first entry holds the initial triplet), and the RMS algebraic residual of each
    triplet's tensor fit; views added by resection instead (no triplet of enough lines)."""

    P: np.ndarray
    triplets: tuple[tuple[int, int, int], ...]
    tensor_residuals: tuple[float, ...]
    resected: tuple[int, ...] = ()


def image_normalisations(segments: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Similarities T (V, 3, 3) taking each view's visible endpoints to centroid 0 and RMS distance √2."""
    segments, visible = np.asarray(segments, float), np.asarray(visible, bool)
    M, V = visible.shape
    pts = segments.reshape(M, V, 2, 2)
    w = np.repeat(visible[:, :, None], 2, axis=2).astype(float)
    n = np.maximum(w.sum(axis=(0, 2)), 1.0)
    centroid = np.einsum("mve,mvek->vk", w, pts) / n[:, None]
    rms = np.sqrt(np.einsum("mve,mve->v", w, ((pts - centroid[None, :, None]) ** 2).sum(-1)) / n)
    s = np.sqrt(2.0) / np.where(rms > 0, rms, 1.0)
    T = np.tile(np.eye(3), (V, 1, 1))
    T[:, 0, 0] = T[:, 1, 1] = s
    T[:, :2, 2] = -s[:, None] * centroid
    return T


def image_lines(segments: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Unit image lines (M, 3) through the endpoints of segments (M, 4) after the similarity T (3, 3)."""
    h = np.concatenate([segments.reshape(-1, 2, 2), np.ones((len(segments), 2, 1))], axis=2) @ T.T
    l = np.cross(h[:, 0], h[:, 1])
    norm = np.linalg.norm(l, axis=1, keepdims=True)
    if np.any(norm <= 1e-12):
        raise InputError("a segment has coincident endpoints: it defines no image line")
    return l / norm


def trifocal_from_lines(x1: np.ndarray, l2: np.ndarray, l3: np.ndarray
                        ) -> tuple[np.ndarray, float, np.ndarray]:
    """Linear trifocal tensor T (3, 3, 3), T[i] = T_i, from M >= 13 lines: both endpoints (M, 2, 3)
    (homogeneous) of each line in view 1 and its image lines (M, 3) in views 2 and 3 (normalised coordinates).
    Each endpoint x gives the point-line-line incidence x^i l'_j l''_k T_i^{jk} = 0 (HZ Table 15.1), i.e. x lies
    on the transferred line l'ᵀ T_i l''. Returns T, the RMS algebraic residual and the system A (2M, 27).
    Raises InputError for too few lines, EstimationError when the system is rank deficient (e.g. dependent
    lines)."""
    x1, l2, l3 = (np.asarray(v, float) for v in (x1, l2, l3))
    M = l2.shape[0]
    if M < MIN_LINES or x1.shape != (M, 2, 3) or l2.shape != (M, 3) or l3.shape != (M, 3):
        raise InputError(f"the linear trifocal tensor needs >= {MIN_LINES} lines: endpoints (M, 2, 3) and lines "
                         f"(M, 3), got {x1.shape}, {l2.shape}, {l3.shape}")
    outer = np.einsum("mj,mk->mjk", l2, l3).reshape(M, 9)
    A = np.einsum("mei,mk->meik", x1, outer).reshape(2 * M, 27)
    padded = np.vstack([A, np.zeros((max(0, 27 - A.shape[0]), 27))])     # 13 lines: 26 rows, null vector 27th
    _, s, Vt = np.linalg.svd(padded, full_matrices=False)
    if s[-2] <= 1e-9 * s[0]:
        raise EstimationError("the lines do not determine the trifocal tensor (rank-deficient system)")
    return Vt[-1].reshape(3, 3, 3), float(s[-1] / np.sqrt(A.shape[0])), A


def epipoles(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit epipoles e' (3,), e'' (3,) of a trifocal tensor (HZ Algorithm 15.1 (i)): e' ⊥ the left and e'' ⊥
    the right null vectors of T_1, T_2, T_3."""
    U = np.stack([np.linalg.svd(T[i])[0][:, -1] for i in range(3)], axis=1)
    Vn = np.stack([np.linalg.svd(T[i])[2][-1] for i in range(3)], axis=1)
    return np.linalg.svd(U.T)[2][-1], np.linalg.svd(Vn.T)[2][-1]


def algebraic_refinement(A: np.ndarray, T: np.ndarray, rounds: int = 3) -> tuple[np.ndarray, float]:
    """Geometrically valid tensor by algebraic minimisation (HZ Algorithm 16.2 (ii)–(iii)) with the epipoles
    of the current tensor: t = E m with m = (A, B) of P' = [A | e'], P'' = [B | e''] (T_i = a_i e''ᵀ − e' b_iᵀ),
    min ‖A t‖ subject to ‖t‖ = 1 over the range of E; repeated ``rounds`` times with the new epipoles."""
    residual = float(np.linalg.norm(A @ T.ravel()) / np.sqrt(A.shape[0]))
    for _ in range(rounds):
        e2, e3 = epipoles(T)
        E = np.zeros((27, 18))
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    E[9 * i + 3 * j + k, 3 * j + i] += e3[k]          # a_i^j e''^k
                    E[9 * i + 3 * j + k, 9 + 3 * k + i] -= e2[j]      # - e'^j b_i^k
        U, sv, _ = np.linalg.svd(E, full_matrices=False)
        Ur = U[:, sv > 1e-10 * sv[0]]
        x = np.linalg.svd(A @ Ur, full_matrices=False)[2][-1]
        T = (Ur @ x).reshape(3, 3, 3)
        residual = float(np.linalg.norm(A @ T.ravel()) / np.sqrt(A.shape[0]))
    return T, residual


def cameras_from_trifocal(T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cameras P = [I | 0], P', P'' (3, 4) each, of a trifocal tensor (3, 3, 3) (HZ Algorithm 15.1)."""
    T = np.asarray(T, float)
    e2, e3 = epipoles(T)
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.column_stack([T[0] @ e3, T[1] @ e3, T[2] @ e3, e2])
    P3 = np.column_stack([(np.outer(e3, e3) - np.eye(3)) @ (T[i].T @ e2) for i in range(3)] + [e3])
    return P1, P2, P3


def register_cameras(P_ref: np.ndarray, P_new: np.ndarray) -> np.ndarray:
    """H (4, 4) with P_new[m] H ~ P_ref[m] for m = 0, 1 (least squares with one scale per camera, both
    (2, 3, 4) sets normalised to unit norm); raises EstimationError when H is singular."""
    A_rows = []
    n = len(P_ref)
    for m in range(n):
        Pa = P_ref[m] / np.linalg.norm(P_ref[m])
        Pb = P_new[m] / np.linalg.norm(P_new[m])
        block = np.zeros((12, 16 + n))
        block[:, :16] = np.kron(Pb, np.eye(4))             # vec_row(Pb H)
        block[:, 16 + m] = -Pa.ravel()
        A_rows.append(block)
    x = np.linalg.svd(np.vstack(A_rows))[2][-1]
    H = x[:16].reshape(4, 4)
    sv = np.linalg.svd(H, compute_uv=False)
    if sv[-1] <= 1e-9 * sv[0]:
        raise EstimationError("triplet registration gave a singular transformation")
    return H


def _triplet_cameras(segments, visible, T, views, min_lines, algebraic):
    i, j, k = views
    common = visible[:, i] & visible[:, j] & visible[:, k]
    if common.sum() < min_lines:
        raise EstimationError(f"views {views} share {int(common.sum())} lines, fewer than {min_lines}")
    x1 = np.concatenate([segments[common, i].reshape(-1, 2, 2), np.ones((int(common.sum()), 2, 1))], 2) @ T[i].T
    tensor, residual, A = trifocal_from_lines(x1, image_lines(segments[common, j], T[j]),
                                              image_lines(segments[common, k], T[k]))
    if algebraic:
        tensor, residual = algebraic_refinement(A, tensor)
    return cameras_from_trifocal(tensor), residual


RefineFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _check_segments(segments, visible) -> tuple[np.ndarray, np.ndarray]:
    segments, visible = np.asarray(segments, float), np.asarray(visible, bool)
    if visible.ndim != 2 or segments.shape != visible.shape + (4,):
        raise InputError(f"segments (M, V, 4) and visible (M, V) expected, got {segments.shape}, {visible.shape}")
    return segments, visible


def triplet_cameras(segments: np.ndarray, visible: np.ndarray, views: tuple[int, int, int],
                    line_mask: np.ndarray | None = None, options: TrifocalOptions = TrifocalOptions()
                    ) -> tuple[np.ndarray, float]:
    """Pixel cameras (3, 3, 4) of ``views`` from the linear tensor (+ algebraic refinement) of the lines seen
    in all three, restricted to ``line_mask`` (M,) if given (a random subset: the multi-start of
    :mod:`core.pipeline.lines.from_scratch`), and the tensor's RMS algebraic residual. The image
    normalisations are those of all lines, as in :func:`cameras_from_lines`. Raises EstimationError for fewer
    than ``min_lines`` lines or a rank-deficient system."""
    segments, visible = _check_segments(segments, visible)
    views = tuple(int(v) for v in views)
    if len(set(views)) != 3 or min(views) < 0 or max(views) >= visible.shape[1]:
        raise InputError(f"views {views} must be 3 distinct indices below {visible.shape[1]} (out of range)")
    T = image_normalisations(segments, visible)
    vis = visible if line_mask is None else visible & np.asarray(line_mask, bool)[:, None]
    cams, residual = _triplet_cameras(segments, vis, T, views, options.min_lines, options.algebraic)
    return np.linalg.inv(T[list(views)]) @ np.stack(cams), residual


def cameras_from_lines(segments: np.ndarray, visible: np.ndarray, options: TrifocalOptions = TrifocalOptions(),
                       refine: RefineFunction | None = None,
                       initial: tuple[np.ndarray, float] | None = None) -> CamerasFromLines:
    """Projective cameras (V, 3, 4) of all views from line segments (M, V, 4) (pixels) and visibility (M, V)
    (module docstring). ``refine(P (n, 3, 4) pixel cameras, views (n,)) -> P (n, 3, 4)``, if given, is called
    after every added view with the registered views (e.g. an incremental bundle adjustment, see
    :mod:`core.pipeline.lines.from_scratch`), so that registration errors do not accumulate.
    ``initial`` = (pixel cameras (3, 3, 4) of ``options.initial_triplet``, their tensor's residual), as
    returned by :func:`triplet_cameras`, replaces the tensor of all its lines (e.g. the best of a multi-start).
    Raises EstimationError when a view cannot be reached through any triplet of >= ``min_lines`` lines,
    InputError for malformed input or fewer than 3 views."""
    segments, visible = _check_segments(segments, visible)
    M, V = visible.shape
    if V < 3:
        raise InputError(f"cameras from lines need at least 3 views, got {V}")
    first = tuple(int(v) for v in options.initial_triplet)
    if max(first) >= V:
        raise InputError(f"initial_triplet {first} is out of range for {V} views")
    T = image_normalisations(segments, visible)
    if initial is None:
        cams0, res0 = _triplet_cameras(segments, visible, T, first, options.min_lines, options.algebraic)
    else:
        P0, res0 = np.asarray(initial[0], float), float(initial[1])
        if P0.shape != (3, 3, 4) or not np.all(np.isfinite(P0)) or not np.isfinite(res0):
            raise InputError(f"initial cameras must be finite (3, 3, 4) with a finite residual, got {P0.shape}")
        cams0 = T[list(first)] @ P0
        cams0 = cams0 / np.linalg.norm(cams0, axis=(1, 2), keepdims=True)
    Pn = np.zeros((V, 3, 4))              # normalised image coordinates
    Pn[list(first)] = cams0
    done = np.zeros(V, bool)
    done[list(first)] = True
    triplets, residuals, resected = [first], [res0], []
    pending = [k for k in range(V) if k not in first]
    while pending:
        progress = False
        for k in list(pending):
            candidates = []
            for i, j in _pairs_for(k, done, visible, options.min_lines):
                try:
                    (Pi, Pj, Pk), res = _triplet_cameras(segments, visible, T, (i, j, k), options.min_lines,
                                                         options.algebraic)
                    H = register_cameras(np.stack([Pn[i], Pn[j]]), np.stack([Pi, Pj]))
                except EstimationError:      # a degenerate set of lines (e.g. dependent ones): next pair
                    continue
                candidates.append(((i, j, k), res, Pk @ H))
            if not candidates:
                continue
            if len(candidates) > 1 or options.compare_resection:
                scores, resected_camera = _view_errors(segments, visible, T, Pn, done, k,
                                                       [c[2] for c in candidates], options.compare_resection)
                if scores is not None:       # keep the camera that best reprojects the known lines
                    best = int(np.argmin(scores))
                    if best == len(candidates):
                        Pn[k] = resected_camera
                        done[k] = True
                        pending.remove(k)
                        resected.append(k)
                        progress = True
                        _refine_registered(refine, Pn, T, done)
                        continue
                    candidates = [candidates[best]]
            views, res, Pn[k] = candidates[0]
            done[k] = True
            pending.remove(k)
            triplets.append(views)
            residuals.append(res)
            progress = True
            _refine_registered(refine, Pn, T, done)
        if not progress:
            added = _resect_pending(segments, visible, T, Pn, done, pending)
            if not added:
                raise EstimationError(f"views {pending} share fewer than {options.min_lines} lines with any pair "
                                      f"of registered views and see fewer than {MIN_RESECTION_LINES} lines "
                                      f"triangulated in them")
            resected.extend(added)
            _refine_registered(refine, Pn, T, done)
    P = np.linalg.inv(T) @ Pn
    P = P / np.linalg.norm(P, axis=(1, 2), keepdims=True)
    if not np.all(np.isfinite(P)):
        raise EstimationError("cameras from lines are not finite")
    return CamerasFromLines(P, tuple(triplets), tuple(residuals), tuple(resected))


def _view_errors(segments, visible, T, Pn, done, k, cameras_n, with_resection):
    """RMS pixel errors in view k, one per candidate normalised camera (and, with ``with_resection``, last the
    camera resected from these lines), of the lines triangulated (QLIN2) in the registered views; (None, None)
    when fewer than 6 such lines are seen in k. Returns (errors, resected camera or None)."""
    reg = np.flatnonzero(done)
    use = (visible[:, reg].sum(axis=1) >= 2) & visible[:, k]
    if use.sum() < MIN_RESECTION_LINES:
        return None, None
    P_reg = np.linalg.inv(T[reg]) @ Pn[reg]
    lines3d = triangulate_lines(P_reg, segments[use][:, reg], visible[use][:, reg], "qlin2").lines
    cameras_n = list(cameras_n)
    resected = None
    if with_resection:
        try:
            resected = resect_camera(lines3d, image_lines(segments[use, k], T[k]))
            cameras_n.append(resected)
        except (EstimationError, LineGeometryError):
            resected = None
    P_k = np.linalg.inv(T[k]) @ np.stack(cameras_n)
    ones = np.ones((int(use.sum()), 1), bool)
    errors = np.array([float(np.sqrt(np.mean(reprojection_rms(P[None], lines3d, segments[use][:, [k]], ones) ** 2)))
                       for P in P_k])
    return errors, resected


def _refine_registered(refine, Pn, T, done) -> None:
    if refine is None:
        return
    views = np.flatnonzero(done)
    P = refine(np.linalg.inv(T[views]) @ Pn[views], views)
    if P.shape != (len(views), 3, 4) or not np.all(np.isfinite(P)):
        raise EstimationError("the refinement of the registered cameras failed")
    Pn[views] = T[views] @ P


def resect_camera(lines3d: np.ndarray, image_lines_: np.ndarray) -> np.ndarray:
    """Camera P (3, 4) from >= 6 world lines (K, 6) (finite Plücker) and their image lines (K, 3): two points
    X of each line give lᵀ P X = 0 (DLT, in a world frame normalised by the points: centroid 0, RMS √3)."""
    X0, X1 = points_from_plucker(lines3d)
    pts = np.concatenate([X0, X1])
    c = pts.mean(axis=0)
    s = np.sqrt(3.0) / max(float(np.sqrt(((pts - c) ** 2).sum(axis=1).mean())), 1e-300)
    H = np.diag([s, s, s, 1.0])
    H[:3, 3] = -s * c
    Xh = np.concatenate([pts, np.ones((len(pts), 1))], axis=1) @ H.T
    l = np.concatenate([image_lines_, image_lines_])
    A = np.einsum("nr,nc->nrc", l, Xh).reshape(len(l), 12)
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    if len(sv) < 12 or sv[-2] <= 1e-9 * sv[0]:
        raise EstimationError("the lines do not determine the camera (rank-deficient resection)")
    return Vt[-1].reshape(3, 4) @ H


def _resect_pending(segments, visible, T, Pn, done, pending) -> list[int]:
    """Resect every pending view seeing >= 6 lines triangulated (QLIN2) in the registered views."""
    reg = np.flatnonzero(done)
    vis_reg = visible[:, reg]
    usable = vis_reg.sum(axis=1) >= 2
    if usable.sum() < MIN_RESECTION_LINES:
        return []
    P_reg = np.linalg.inv(T[reg]) @ Pn[reg]
    lines3d = triangulate_lines(P_reg, segments[usable][:, reg], vis_reg[usable], "qlin2").lines
    added = []
    for k in list(pending):
        sel = visible[usable, k]
        if sel.sum() < MIN_RESECTION_LINES:
            continue
        try:
            Pn[k] = resect_camera(lines3d[sel], image_lines(segments[usable][sel, k], T[k]))
        except (EstimationError, LineGeometryError):
            continue
        done[k] = True
        pending.remove(k)
        added.append(k)
    return added


def _pairs_for(k: int, done: np.ndarray, visible: np.ndarray, min_lines: int) -> list[tuple[int, int]]:
    """Registered pairs to add view k with: the consecutive pair (k−2, k−1) first, then the others by the
    number of lines they share with k (most first), all with at least ``min_lines`` shared lines."""
    reg = np.flatnonzero(done)
    scored = []
    for a in range(len(reg)):
        for b in range(a + 1, len(reg)):
            i, j = int(reg[a]), int(reg[b])
            count = int((visible[:, i] & visible[:, j] & visible[:, k]).sum())
            if count >= min_lines:
                scored.append((-(10 ** 9) if (i, j) == (k - 2, k - 1) else -count, i, j))
    return [(i, j) for _, i, j in sorted(scored)]
