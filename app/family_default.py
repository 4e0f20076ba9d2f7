"""The camera family a new project starts on, from its images (:func:`core.viewfield.inner.family_evidence`).

File > New project and opening a project whose family is unknown (:func:`family_unknown`) run
:func:`project_family_evidence` as a job; its result sets the walkthrough's camera
family (the combo box), which the user can still change: an annulus about the camera's dark reflection starts
the walkthrough on the para-catadioptric mirror (the hierarchy's mirror with the fewest parameters, Mičušík–
Pajdla §4.1.1), anything else on the fish-eye.
"""

from __future__ import annotations

import numpy as np

#: the walkthrough family each kind of evidence starts on
EVIDENCE_FAMILY = {"mirror": "paracatadioptric", "fisheye": "fisheye"}
#: at most this many images (evenly spread over the project) are read for the evidence
MAX_EVIDENCE_IMAGES = 12
#: the name of the job that reads the images for the family (a walkthrough run waits for it: app/walkthrough_dock.py)
FAMILY_JOB = "Camera family from the images"
#: what each kind of evidence means for the user, in the status bar
EVIDENCE_WORDS = {"mirror": "they show the camera's dark reflection in their centre, so a mirror camera",
                  "fisheye": "they show no reflection of the camera in their centre (a mirror camera would), so a "
                             "fish-eye lens"}


def family_message(chosen: str, evidence) -> str:
    """The status bar's words on the family the walkthrough starts on: what the images show, how sure, and where to
    change it (the core's measured reason is the camera box's tooltip)."""
    c = evidence.confidence
    sure = "clearly" if c >= 0.8 else "probably" if c >= 0.5 else "perhaps"
    return (f"Walkthrough camera: {chosen}, from the images: {EVIDENCE_WORDS[evidence.family]} ({sure}: confidence "
            f"{c:.0%}). If that is wrong, choose the camera in the walkthrough's Camera box before running a step.")


def project_family_evidence(project, *, reporter):
    """The :class:`core.viewfield.inner.FamilyEvidence` of a project's images (those of the first image's
    size, at most MAX_EVIDENCE_IMAGES), about the first image's view field (detected when not set); None when
    the images give none (unreadable, or no view field found: the walkthrough's own steps will say why, so a
    default needs no error dialog)."""
    from core.errors import EstimationError, InputError

    try:
        return _evidence(project, reporter)
    except (InputError, EstimationError):
        return None


def _evidence(project, reporter):
    from core.io.images import read_image
    from core.viewfield.detect import detect_view_field
    from core.viewfield.inner import family_evidence

    same = [k for k, im in enumerate(project.images) if im.size == project.images[0].size]
    pick = sorted({same[int(i)] for i in np.linspace(0, len(same) - 1, min(len(same), MAX_EVIDENCE_IMAGES))})
    images = []
    for n, k in enumerate(pick):
        reporter.update(0.4 * n / len(pick), f"camera family: reading {project.images[k].path}")
        reporter.check_cancelled()
        images.append(read_image(project.image_path(k)))
    outer = project.images[pick[0]].view_field
    if outer is None:
        reporter.update(0.4, "camera family: detecting the view field")
        outer = detect_view_field(images[0]).view_field
    reporter.check_cancelled()
    return family_evidence(images, outer)


def family_unknown(project) -> bool:
    """Nothing in ``project`` says its camera family: a single lens (no rig) of camera type "auto" whose walkthrough
    never ran. Such a project is started on its images' evidence when created and again whenever it is opened."""
    return project.rig is None and project.camera_type == "auto" and not project.walkthrough_camera


def start_family_evidence(window, note: str | None = None) -> None:
    """Run :func:`project_family_evidence` on the window's project as a job; on its result, start the
    walkthrough on the evidence's family (unless the user chose one or ran a step meanwhile) and say why in
    the status bar, followed by ``note`` (e.g. New project's images of several sizes), which the status bar showed
    before and would otherwise lose a second later."""
    project = window.document.project
    dock = getattr(window, "walkthrough", None)
    if project is None or project.folder is None or not project.images or dock is None:
        return
    family = dock.walk.family

    def apply(evidence) -> None:
        if evidence is None or window.document.project is not project or dock.walk.family != family or \
                any(o is not None for o in dock.walk.outcomes):
            return
        chosen = EVIDENCE_FAMILY[evidence.family]
        if chosen != family:
            dock.panel.family_combo.setCurrentText(chosen)  # as if chosen in the combo: family_changed
        window.statusBar().showMessage(family_message(chosen, evidence) + (f" Note: {note}" if note else ""), 15000)
        dock.panel.family_combo.setToolTip(f"The camera family: the steps of its hierarchy (Mičušík–Pajdla "
                                           f"§4.2.2). Started on {chosen} from the images: {evidence.reasons[0]}")

    window.jobs.start(project_family_evidence, project, name=FAMILY_JOB, on_result=apply)
