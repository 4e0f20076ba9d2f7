"""The hierarchies of steps per camera family and ``--camera auto`` (Mičušík–Pajdla §4.2.2).

* shared: zero-parameter (equi-angular) -> one-parameter linear (eq. 16, 9-point QEP);
* fish-eye: -> one-parameter nonlinear (eq. 17, 9-point QEP) -> two-parameter (eq. 15, 15-point QEP);
* para-catadioptric: -> para-catadioptric (9-point quartic PEP, §4.1.1);
* hyperbolic: -> para-catadioptric -> hyperbolic (unified model, 15-point QEP of the linearisation
  eq. 19 in (xi, gamma)).

The first two steps are shared by all three families, the para-catadioptric step by the last two. After the
zero-parameter step the motion is checked (:mod:`core.pipeline.two_view.degeneracy`): a forward translation
adds a warning, a sideways one keeps the central zone out of the later samples. ``auto`` runs all
three and keeps the one with the lowest GRIC (:mod:`core.pipeline.two_view.family_choice`).
"""

from __future__ import annotations

from typing import Callable

from core.errors import EstimationError
from core.jobs import NULL_REPORTER, Reporter, SubReporter
from core.pipeline.two_view import steps
from core.pipeline.two_view.degeneracy import check_motion
from core.pipeline.two_view.family_choice import Choice, choose_by_gric
from core.pipeline.two_view.state import TwoViewState
from core.pipeline.two_view.steps import StepOptions

FAMILIES = ("fisheye", "paracatadioptric", "hyperbolic")
CAMERA_CHOICES = ("auto",) + FAMILIES

Step = Callable[[TwoViewState, StepOptions, Reporter], TwoViewState]

FISHEYE_STEPS: tuple[Step, ...] = (steps.one_parameter_nonlinear_step, steps.two_parameter_step)


def run_steps(state: TwoViewState, sequence, options: StepOptions, reporter: Reporter) -> TwoViewState:
    """Apply the steps in order, each with its share of the progress."""
    n = max(len(sequence), 1)
    for i, step in enumerate(sequence):
        reporter.check_cancelled()
        state = step(state, options, SubReporter(reporter, i / n, (i + 1) / n))
        rec = state.steps[-1]
        reporter.update((i + 1) / n, f"{rec['name']}: {rec['model']}, {rec['inliers']} inliers "
                                     f"({rec['seconds']:.2f} s)")
    return state


def shared_start(state: TwoViewState, options: StepOptions, reporter: Reporter = NULL_REPORTER) -> TwoViewState:
    """The zero-parameter step, the motion check (warnings, sideways flag) and the one-parameter
    linear step (eq. 16): the common start of every family."""
    state = steps.zero_parameter_step(state, options, SubReporter(reporter, 0.0, 0.6))
    mask = state.inlier_mask
    check = check_motion(state.t, state.u1[mask], state.u2[mask], state.r_max)
    for w in check.warnings:
        state = state.with_warning(w)
    state = state.evolve(sideways=check.sideways)
    return steps.one_parameter_linear_step(state, options, SubReporter(reporter, 0.6, 1.0))


def run_family(start: TwoViewState, family: str, options: StepOptions, reporter: Reporter = NULL_REPORTER,
               cache: dict | None = None) -> TwoViewState:
    """The family's steps after the shared zero-parameter state; ``cache`` shares the para step."""
    cache = {} if cache is None else cache
    if family == "fisheye":
        return run_steps(start, FISHEYE_STEPS, options, reporter)
    if family in ("paracatadioptric", "hyperbolic"):
        if "paracatadioptric" not in cache:
            cache["paracatadioptric"] = run_steps(start, (steps.paracatadioptric_step,), options,
                                                  reporter if family == "paracatadioptric" else
                                                  SubReporter(reporter, 0.0, 0.5))
        para = cache["paracatadioptric"]
        if family == "paracatadioptric":
            return para
        return run_steps(para, (steps.hyperbolic_step,), options, SubReporter(reporter, 0.5, 1.0))
    raise EstimationError(f"unknown camera family {family!r}; choose one of {', '.join(CAMERA_CHOICES)}")


def autocalibrate_hierarchy(state: TwoViewState, camera: str = "auto", options: StepOptions = StepOptions(),
                            reporter: Reporter = NULL_REPORTER) -> tuple[TwoViewState, Choice | None]:
    """Run the hierarchy of ``camera`` (a family or "auto"); returns (final state, GRIC choice or None).

    For "auto" a family whose steps fail is left out (its error becomes a warning); if all fail the
    last error is raised.
    """
    if camera not in CAMERA_CHOICES:
        raise EstimationError(f"unknown camera {camera!r}; choose one of {', '.join(CAMERA_CHOICES)}")
    start = shared_start(state, options, SubReporter(reporter, 0.0, 0.25))
    if camera != "auto":
        return run_family(start, camera, options, SubReporter(reporter, 0.25, 1.0)), None
    finals: dict[str, TwoViewState] = {}
    cache: dict = {}
    errors = []
    spans = {"fisheye": (0.25, 0.6), "paracatadioptric": (0.6, 0.75), "hyperbolic": (0.75, 1.0)}
    for family in FAMILIES:
        try:
            finals[family] = run_family(start, family, options, SubReporter(reporter, *spans[family]), cache)
        except EstimationError as exc:
            errors.append(f"{family}: {exc}")
    if not finals:
        raise EstimationError("every camera family failed: " + "; ".join(errors))
    choice = choose_by_gric(finals)
    final = choice.state
    for e in errors:
        final = final.with_warning(f"camera family left out: {e}")
    # the record of the other families' steps is kept in the log, the chosen one's in order
    others = [rec for fam, st in finals.items() if fam != choice.family
              for rec in st.steps[len(start.steps):]]
    final = final.evolve(steps=final.steps + tuple(dict(rec, name=f"(not chosen) {rec['name']}")
                                                   for rec in others))
    reporter.update(1.0, choice.reason)
    return final, choice


def family_of(state: TwoViewState) -> str:
    return state.camera.model.family if state.camera is not None else "unknown"


__all__ = ["CAMERA_CHOICES", "FAMILIES", "autocalibrate_hierarchy", "run_family", "shared_start",
           "family_of"]
