"""The message of ``omnisfm reconstruct`` when the incremental structure stops and the pairwise fallback fails too
(core/pipeline/multi_view/sequence_project.py, :func:`both_structures_failed`): the user reads both reasons, the
incremental one first (the pairwise chain only runs because of it), not the fallback's alone."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from core.errors import EstimationError
from core.io.project import new_project
from core.parallel import SerialExecutor
from core.pipeline.multi_view.sequence import SequenceOptions
from core.pipeline.multi_view.sequence_project import reconstruct_project
from core.viewfield.precalibration import ViewField


def test_unrelated_images_name_why_both_structures_failed(tmp_path):
    # three images of independent noise: no pair shares a scene point, so no initial pair has coherent matches
    # and no chained pair has a geometry
    rng = np.random.default_rng(0)
    paths = []
    for k in range(3):
        paths.append(tmp_path / f"noise_{k}.png")
        cv2.imwrite(str(paths[-1]), cv2.GaussianBlur(rng.integers(0, 256, (180, 240), np.uint8), (0, 0), 1.5))
    project = new_project(tmp_path, paths)
    vf = ViewField.circle(119.5, 89.5, 85.0)
    project = replace(project, images=tuple(replace(im, view_field=vf) for im in project.images))
    with pytest.raises(EstimationError) as failure:
        reconstruct_project(project, SequenceOptions(structure="incremental"), executor=SerialExecutor())
    message = str(failure.value)
    assert message.startswith("the incremental reconstruction stopped: "), message
    first, _, second = message.partition("; the pairwise one run instead failed too: ")
    assert "coherent matches" in first and second, message      # the incremental's reason, then the pairwise one's
