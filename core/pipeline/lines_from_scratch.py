"""Structure and motion from lines alone (Bartoli & Sturm §6.2, the 'books' sequence).

Steps: (1) linear trifocal tensors of image triplets and their cameras, registered into one projective frame
(:func:`core.solvers.trifocal_lines.cameras_from_lines`); with ``incremental`` (default), after every added view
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

from core.errors import InputError
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.optim.line_ba import LineBAOptions, bundle_adjust_lines, camera_parameter_count
from core.solvers.line_triangulation import TriangulationOptions, reprojection_rms, triangulate_lines
from core.solvers.trifocal_lines import TrifocalOptions, cameras_from_lines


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

    def __post_init__(self) -> None:
        if self.ba.camera_model != "projective":
            raise InputError("cameras from lines are projective: use LineBAOptions(camera_model='projective')")
        if not (isinstance(self.incremental_iterations, int) and self.incremental_iterations >= 1):
            raise InputError(f"incremental_iterations must be a positive integer, got "
                             f"{self.incremental_iterations!r}")


@dataclass(frozen=True)
class LinesFromScratchResult:
    """Cameras P (V, 3, 4) and unit Plücker lines (M, 6) after the MLE (projective frame); RMS reprojection
    errors in px (over all line, view, endpoint) after registration + QLIN2 and after the MLE; the triplets
    used; MLE iterations; N scalar residuals and d = 4 M + 11 V − 15 for the bound σ √((N − d)/N)."""

    P: np.ndarray
    lines: np.ndarray
    rms_qlin2_px: float
    rms_px: float
    triplets: tuple[tuple[int, int, int], ...]
    iterations: int
    n_residuals: int
    n_params: int
    P_registered: np.ndarray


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

    cams = cameras_from_lines(segments, visible, options.trifocal, refine if options.incremental else None)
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
                                  4 * M + camera_parameter_count("projective", V), cams.P)
