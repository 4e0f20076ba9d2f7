"""Autosave recovery files (no Qt): ``<project>/.autosave/project.json`` + ``arrays.npz``.

The recovery copy is the project.json object and side arrays of :mod:`core.io.project`, written
atomically (arrays first, then the json, which names them); images stay where the project has them.
Restoring validates it exactly as a load does (``build_project``) against the project folder.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from core.io.atomic import atomic_write, atomic_write_json
from core.scene.project import Project
from core.io.project import ARRAYS_FILE, PROJECT_FILE, ProjectError, build_project, migrate, project_arrays, project_to_json

RECOVERY_DIR = ".autosave"


def recovery_dir(folder: str | Path) -> Path:
    return Path(folder) / RECOVERY_DIR


def write_recovery(project: Project) -> Path:
    """Write the recovery copy of a project that has a folder; returns the recovery project.json."""
    if project.folder is None:
        raise ProjectError("the project has no folder: nothing to autosave into")
    folder = recovery_dir(project.folder)
    folder.mkdir(parents=True, exist_ok=True)
    arrays = project_arrays(project)
    atomic_write(folder / ARRAYS_FILE, lambda f: np.savez(f, **arrays), binary=True)
    atomic_write_json(folder / PROJECT_FILE, project_to_json(project, ARRAYS_FILE))
    return folder / PROJECT_FILE


def recovery_is_newer(folder: str | Path) -> bool:
    """True if a recovery copy exists that was written after the project's project.json."""
    rec = recovery_dir(folder) / PROJECT_FILE
    main = Path(folder) / PROJECT_FILE
    if not rec.is_file():
        return False
    return not main.is_file() or rec.stat().st_mtime_ns > main.stat().st_mtime_ns


def load_recovery(folder: str | Path) -> Project:
    """The recovered project, bound to the project folder (raises ProjectError if unusable)."""
    folder = Path(folder).resolve()
    rec = recovery_dir(folder)
    try:
        doc = json.loads((rec / PROJECT_FILE).read_text(encoding="utf-8"))
        with np.load(rec / ARRAYS_FILE, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as exc:
        raise ProjectError(f"{rec}: the recovery file cannot be read: {exc}") from None
    if not isinstance(doc, dict):
        raise ProjectError(f"{rec / PROJECT_FILE}: must hold a JSON object")
    return build_project(migrate(doc), folder, arrays, allow_missing_images=True)


def remove_recovery(folder: str | Path) -> None:
    shutil.rmtree(recovery_dir(folder), ignore_errors=True)
