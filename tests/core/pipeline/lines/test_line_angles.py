"""The angles between 3D lines the walkthrough's line step reports (near-parallel pairs from 0°, near-perpendicular
pairs from 90°), on directions whose angles are known by construction."""

from __future__ import annotations

import numpy as np
import pytest

from core.errors import InputError
from core.pipeline.lines.multi_view_lines import line_angle_statistics


def _turned(deg: float) -> np.ndarray:
    """The x axis turned by ``deg`` about z."""
    a = np.radians(deg)
    return np.array([np.cos(a), np.sin(a), 0.0])


def test_angles_of_known_directions():
    # x, x turned 2° (a parallel pair at 2°), z (perpendicular to both: 0°), and -5 y reversed and scaled
    # (perpendicular to x at 0°, to x+2° at 2°; direction sign and length do not matter)
    stats = line_angle_statistics(np.array([[1.0, 0, 0], _turned(2.0), [0, 0, 3.0], [0, -5.0, 0]]))
    assert stats["pairs"] == 6
    assert stats["near_parallel_pairs"] == 1 and stats["median_parallel_deg"] == pytest.approx(2.0)
    assert stats["near_perpendicular_pairs"] == 5
    assert stats["median_perpendicular_deg"] == pytest.approx(0.0, abs=1e-9)   # deviations 0, 0, 0, 0, 2


def test_pairs_between_the_windows_count_in_neither_and_bad_input_is_named():
    stats = line_angle_statistics(np.array([[1.0, 0, 0], _turned(45.0)]))
    assert stats["near_parallel_pairs"] == stats["near_perpendicular_pairs"] == 0
    assert stats["median_parallel_deg"] is None and stats["median_perpendicular_deg"] is None
    with pytest.raises(InputError, match="no length"):
        line_angle_statistics(np.array([[1.0, 0, 0], [0, 0, 0]]))
