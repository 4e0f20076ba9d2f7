"""Lines that views outside their track see without an edge are rejected (LineStageOptions.contradicting_views,
core/pipeline/lines/multi_view_lines.py step 6): fisheye190_room's two rendered views matched with each other only,
with two more views at their poses, once their images again (the edges are where the segments project) and once
blank images (no edge anywhere)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.pipeline.lines.multi_view_lines import LineStageOptions, reconstruct_lines
from tests.core.pipeline.lines.test_multi_view_lines import _posed_sample

SAMPLES = Path(__file__).resolve().parents[4] / "sample_projects"


@pytest.fixture(scope="module")
def posed():
    return _posed_sample(SAMPLES / "fisheye190_room")


def _four_views(posed, blank: bool):
    """Views 0, 1 of the sample and views 2, 3 at their poses showing their images (``blank`` False) or nothing."""
    images, cameras, R, t = posed
    again = [np.full_like(im, 128) for im in images] if blank else [im.copy() for im in images]
    return images + again, cameras + cameras, np.concatenate([R, R]), np.concatenate([t, t])


def _lines(posed, blank: bool, contradicting_views: int):
    return reconstruct_lines(*_four_views(posed, blank), LineStageOptions(contradicting_views=contradicting_views),
                             pairs=[(0, 1)])


def test_views_without_the_edges_reject_the_lines_they_see(posed):
    """Two views seeing the room's place as a uniform grey (as many as the tracks' two views): every line is
    rejected as contradicted; none with the option off."""
    off = _lines(posed, True, 0)
    on = _lines(posed, True, 1)
    assert off.rejected["contradicted"] == 0 and len(off) > 20
    assert on.rejected["contradicted"] >= 0.9 * len(off), (on.rejected, len(off))
    assert len(on) == len(off) - on.rejected["contradicted"]


def test_views_with_the_edges_contradict_almost_nothing(posed):
    """The same two views showing the images of their poses: the edges are where the segments project, so at most
    a few lines (segments whose ends one view alone reached over texture) are rejected."""
    off = _lines(posed, False, 0)
    on = _lines(posed, False, 1)
    assert len(off) > 20
    assert on.rejected["contradicted"] <= 0.1 * len(off), (on.rejected, len(off))
