"""Structure and motion from lines alone (Bartoli & Sturm §6.2, the 'books' sequence).

Steps: (0) multi-start of the initial triplet: its cameras from the tensor of all its lines and from
``restarts`` tensors of random subsets of ``restart_lines`` of its lines (seeded), each followed by QLIN2 and a
short projective MLE (``incremental_iterations``) on the triplet; the start with the lowest error is kept.
The 3-view line MLE has several minima and the tensor of all lines can sit in a poor basin (measured on VGG
corridor views 0, 1, 2: 0.0745 px from all lines, 0.0681 px from the given cameras, 0.0610 px best of 20 subsets
of 30 lines); (1) linear trifocal tensors of image triplets and their cameras, registered into one projective
frame (:func:`core.solvers.trifocal_lines.cameras_from_lines`); with ``incremental`` (default), after every added view
the registered views are refined by QLIN2 + a short projective MLE over the lines seen in >= 2 of them
(``incremental_iterations`` LM iterations), which stops the registration error from accumulating; (2) QLIN2 over
all views with these cameras
(:func:`core.solvers.line_triangulation.triangulate_lines`); (3) the MLE over lines and projective cameras
(:func:`core.optim.line_ba.bundle_adjust_lines`, ``camera_model="projective"``). The result is projective:
cameras and lines are defined up to a 4 x 4 transformation, the reprojection error is not.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from core.errors import EstimationError, InputError
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.optim.line_ba import LineBAOptions, bundle_adjust_lines, camera_parameter_count
from core.solvers.line_triangulation import TriangulationOptions, reprojection_rms, triangulate_lines
from core.solvers.trifocal_lines import TrifocalOptions, cameras_from_lines, triplet_cameras


@dataclass(frozen=True)
class LinesFromScratchOptions:
    trifocal: TrifocalOptions = field(default_factory=TrifocalOptions)
    # QLIN2 here initialises a short MLE from registered (still rough) cameras: converge it fully (the default
    # early stop of TriangulationOptions left model_house's chain in a local minimum, MLE 0.3704 vs 0.3629 px)
    triangulation: TriangulationOptions = field(
        default_factory=lambda: TriangulationOptions(error_tol=1e-3, stop_on_halving=False))
    ba: LineBAOptions = field(default_factory=lambda: LineBAOptions(camera_model="projective"))
    incremental: bool = True
    incremental_iterations: int = 30
    restarts: int = 0             # random line subsets tried for the initial triplet (0: all lines only)
    restart_lines: int = 30       # lines per subset (>= the tensor's 13; all lines when fewer are shared)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.ba.camera_model != "projective":
            raise InputError("cameras from lines are projective: use LineBAOptions(camera_model='projective')")
        if not (isinstance(self.restarts, int) and self.restarts >= 0):
            raise InputError(f"restarts must be an integer >= 0, got {self.restarts!r}")
        if not (isinstance(self.restart_lines, int) and self.restart_lines >= self.trifocal.min_lines):
            raise InputError(f"restart_lines must be an integer >= {self.trifocal.min_lines}, got "
                             f"{self.restart_lines!r}")
        if not (isinstance(self.incremental_iterations, int) and self.incremental_iterations >= 1):
            raise InputError(f"incremental_iterations must be a positive integer, got "
                             f"{self.incremental_iterations!r}")


@dataclass(frozen=True)
class LinesFromScratchResult:
    """Cameras P (V, 3, 4) and unit Plücker lines (M, 6) after the MLE (projective frame); RMS reprojection
    errors in px (over all line, view, endpoint) after registration + QLIN2 and after the MLE; the triplets
    used; MLE iterations; N scalar residuals and d = 4 M + 11 V − 15 for the bound σ √((N − d)/N); the
    initial triplet's RMS after its short MLE for the start kept and for the tensor of all its lines (None
    without restarts)."""

    P: np.ndarray
    lines: np.ndarray
    rms_qlin2_px: float
    rms_px: float
    triplets: tuple[tuple[int, int, int], ...]
    iterations: int
    n_residuals: int
    n_params: int
    P_registered: np.ndarray
    rms_initial_triplet_px: float | None = None
    rms_initial_all_lines_px: float | None = None


def _overall_rms(per_line: np.ndarray, visible: np.ndarray) -> float:
    n = 2 * visible.sum(axis=1)
    return float(np.sqrt(np.sum(per_line ** 2 * n) / n.sum()))


def lines_from_scratch(segments: np.ndarray, visible: np.ndarray,
                       options: LinesFromScratchOptions = LinesFromScratchOptions(),
                       reporter: Reporter = NULL_REPORTER) -> LinesFromScratchResult:
    """Cameras and lines from segments (M, V, 4) (pixels) and visibility (M, V) only (module docstring).
    Raises InputError / EstimationError from the steps (e.g. a view sharing fewer than 13 lines with every
    registered pair)."""
    segments, visible = np.asarray(segments, float), np.asarray(visible, bool)
    reporter.update(0.0, "trifocal tensors and triplet registration")
    def refine(P: np.ndarray, views: np.ndarray) -> np.ndarray:
        reporter.check_cancelled()
        sub_vis = visible[:, views]
        use = sub_vis.sum(axis=1) >= 2
        sub_seg = segments[use][:, views]
        tri = triangulate_lines(P, sub_seg, sub_vis[use], "qlin2", options.triangulation)
        lm = replace(options.ba.lm, max_iterations=options.incremental_iterations)
        return bundle_adjust_lines(P, sub_seg, sub_vis[use], tri.lines, replace(options.ba, lm=lm)).P

    first = tuple(int(v) for v in options.trifocal.initial_triplet)
    if visible.ndim != 2 or max(first) >= visible.shape[1]:
        raise InputError(f"initial_triplet {first} is out of range for visibility of shape {visible.shape}")
    best, rms_all = _initial_triplet(segments, visible, first, options, reporter)
    cams = cameras_from_lines(segments, visible, options.trifocal, refine if options.incremental else None,
                              initial=best[1:])
    reporter.check_cancelled()
    reporter.update(0.2, "QLIN2 over all views")
    tri = triangulate_lines(cams.P, segments, visible, "qlin2", options.triangulation)
    reporter.check_cancelled()
    ba = bundle_adjust_lines(cams.P, segments, visible, tri.lines, options.ba, SubReporter(reporter, 0.3, 1.0))
    M, V = visible.shape
    rms = _overall_rms(reprojection_rms(ba.P, ba.lines, segments, visible), visible)
    reporter.update(1.0, f"lines from scratch: {rms:.3g} px")
    return LinesFromScratchResult(ba.P, ba.lines, _overall_rms(tri.rms_px, visible), rms, cams.triplets,
                                  ba.iterations, int(2 * visible.sum()),
                                  4 * M + camera_parameter_count("projective", V), cams.P, best[0], rms_all)


def _initial_triplet(segments, visible, views, options: LinesFromScratchOptions, reporter: Reporter):
    """(rms or None, pixel cameras (3, 3, 4) of the tensor, tensor residual) of the best start of the initial triplet
    (module docstring, step 0; scored after QLIN2 + a short MLE on the triplet's lines, the tensor's cameras
    are returned so that the start from all lines is exactly the unmodified chain), and the rms of the start
    from all its lines (None without restarts)."""
    views = list(views)
    shared = visible[:, views].all(axis=1)
    sub_seg, sub_vis = segments[shared][:, views], visible[shared][:, views]
    n_shared = int(shared.sum())
    rng = np.random.default_rng(options.seed)
    masks = [None]
    for _ in range(options.restarts if n_shared > options.restart_lines else 0):
        mask = np.zeros(len(shared), bool)
        mask[rng.choice(np.flatnonzero(shared), options.restart_lines, replace=False)] = True
        masks.append(mask)
    lm = replace(options.ba.lm, max_iterations=options.incremental_iterations)
    best, rms_all = None, None
    for k, mask in enumerate(masks):
        reporter.check_cancelled()
        try:
            P, residual = triplet_cameras(segments, visible, tuple(views), mask, options.trifocal)
            if len(masks) == 1:           # nothing to compare: no scoring needed
                return (None, P, residual), None
            tri = triangulate_lines(P, sub_seg, sub_vis, "qlin2", options.triangulation)
            rms = float(bundle_adjust_lines(P, sub_seg, sub_vis, tri.lines, replace(options.ba, lm=lm)).rms_px)
        except EstimationError:
            if mask is None:
                raise
            continue                      # a degenerate subset: next one
        if mask is None:
            rms_all = rms
        if best is None or rms < best[0]:
            best = (rms, P, residual)
        reporter.update(0.1 * (k + 1) / len(masks), f"initial triplet {views}: start {k + 1}/{len(masks)}, "
                                                     f"best {best[0]:.3g} px")
    return best, rms_all
