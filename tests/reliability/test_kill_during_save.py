"""Kill during save: a child process saves a project (300 point tracks, a reconstruction) in a loop,
the name carrying a version counter; the parent SIGKILLs it at random moments. After every kill the
folder loads intact, as the last version the child reported saved or the one after it (killed after
the rename, before the report). The child is forked from the test process (no interpreter start-up).
The kill moment follows the child's own progress, not the wall clock (a loaded machine slows the saves,
not the test): after it has reported 1-2 saves, within a random fraction of the time its last save took.
bench/reliability.py runs 200 kills."""

from __future__ import annotations

import os
import signal
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.scene.project import Project
from core.io.project import load_project, save_project
from core.scene.tracks import Tracks

N_POINTS = 300


def start_project(folder: Path) -> Project:
    """The full sample project (three images, line tracks, a log) with 300 point tracks in 3 views."""
    from tests.core.project_samples import full_project

    project = full_project(folder)
    model = make_model("equisolid")  # a registered model instead of the sample's test-only one
    vf = project.calibration.view_field
    rng = np.random.default_rng(0)
    obs = np.column_stack([np.repeat(np.arange(N_POINTS), 3), np.tile(np.arange(3), N_POINTS),
                           rng.uniform(0, 63, (3 * N_POINTS, 2))])
    rec = replace(project.reconstruction, points3d=rng.normal(size=(N_POINTS, 3)),
                  point_colors=rng.integers(0, 256, (N_POINTS, 3)).astype(np.uint8),
                  point_track_ids=np.arange(N_POINTS, dtype=np.int64))
    project = replace(project, name="kill test 0", calibration=Camera(model, model.initial_params(vf.r_max, 1.7), vf),
                      points=Tracks(obs), point_inlier=rng.random(3 * N_POINTS) < 0.8, reconstruction=rec)
    return save_project(project)


def _version(folder: Path) -> int:
    project = load_project(folder)
    assert project.reconstruction is not None and len(project.reconstruction.points3d) == N_POINTS
    assert len(project.points) == 3 * N_POINTS
    return int(project.name.split()[-1])


def _save_forever(project: Project, write_fd: int) -> None:
    version = int(project.name.split()[-1])
    while True:
        version += 1
        project = save_project(replace(project, name=f"kill test {version}"))
        os.write(write_fd, f"{version}\n".encode())


def kill_loop(folder: Path, kills: int, seed: int = 0) -> dict:
    """Fork a saving child ``kills`` times, SIGKILL it after a random delay and load the folder.
    Returns {"versions": [...], "leftover_tmp": kills that left a temporary file behind}."""
    rng = np.random.default_rng(seed)
    project = start_project(folder)
    versions, leftovers = [], 0
    for _ in range(kills):
        read_fd, write_fd = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: save until killed
            os.close(read_fd)
            try:
                _save_forever(project, write_fd)
            finally:
                os._exit(1)
        os.close(write_fd)
        text, started = b"", time.perf_counter()
        seen = int(rng.integers(1, 3))           # saves reported before the kill window opens
        stamps = [started]
        while text.count(b"\n") < seen:
            chunk = os.read(read_fd, 4096)
            if not chunk:
                break                             # the child died on its own: the assertion below says so
            text += chunk
            stamps.append(time.perf_counter())
        per_save = max(stamps[-1] - stamps[-2], 1e-3) if len(stamps) > 1 else 0.05
        time.sleep(float(rng.uniform(0.0, 1.5)) * per_save)
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        with os.fdopen(read_fd, "rb") as pipe:
            reported = [int(v) for v in (text + pipe.read()).split()]
        last = reported[-1] if reported else int(project.name.split()[-1])
        version = _version(folder)
        assert version in (last, last + 1), (version, reported)
        leftovers += any(p.name.endswith(".tmp") for p in folder.iterdir())
        for p in folder.glob(".*.tmp"):
            p.unlink()
        project = replace(load_project(folder), name=f"kill test {version}")
        versions.append(version)
    return {"versions": versions, "leftover_tmp": leftovers}


def test_killed_saves_leave_a_loadable_project(tmp_path):
    out = kill_loop(tmp_path / "project", 20)
    versions = out["versions"]
    assert all(b >= a for a, b in zip(versions, versions[1:]))  # each run saved on top of the last
    assert versions[-1] >= 20  # every child saved before it was killed
