"""Fuzzing project.json: any mutation of a valid file either loads or raises ProjectError."""

from __future__ import annotations

import json
import re

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.io.project import ProjectError, load_project, save_project
from tests.core.project_samples import full_project, test_model  # noqa: F401
from tests.json_mutation import json_paths, mutate

JUNK = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from([10**400, -1, 0, 2**63]),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.sampled_from(["../../etc/passwd", "/abs.png", "images/a.png", "C:\\x.png", "fisheye", "1"]),
    st.lists(st.integers(-5, 5), max_size=4), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_project_json_loads_or_fails_cleanly(tmp_path_factory, test_model, data):
    folder = tmp_path_factory.getbasetemp() / "fuzz_project"
    if not (folder / "project.json").exists():
        save_project(full_project(folder))
        (folder / "pristine.json").write_text((folder / "project.json").read_text())
    text = (folder / "pristine.json").read_text()
    doc = json.loads(text)
    n_mutations = data.draw(st.integers(1, 3))
    for _ in range(n_mutations):
        paths = list(json_paths(doc))
        path = data.draw(st.sampled_from(paths))
        op = data.draw(st.sampled_from(["drop", "replace", "replace", "duplicate"]))
        doc = mutate(doc, path, op, data.draw(JUNK))
    out = json.dumps(doc)  # may contain NaN / Infinity literals: they must be refused cleanly
    if data.draw(st.integers(0, 3), label="truncate") == 0:
        out = out[: data.draw(st.integers(0, max(0, len(out) - 1)))]
    (folder / "project.json").write_text(out)
    try:
        project = load_project(folder)
    except ProjectError as exc:
        assert re.match(r"^[^:]+: [^:]+: .", str(exc)), str(exc)  # "<file>: <field>: <what>"
        return
    # whatever loaded is a usable, finite project
    assert isinstance(project.name, str)
    for im in project.images:
        assert (folder / im.path).resolve().is_relative_to(folder.resolve())
        if im.view_field is not None:
            assert np.all(np.isfinite(im.view_field.A))
    if project.fov_deg is not None:
        assert np.isfinite(project.fov_deg)
    if project.calibration is not None:
        assert np.all(np.isfinite(project.calibration.params))
