"""The View tab's exports, as jobs of the app's runner: the current view, every image of the project, the maps.

They write what ``omnisfm undistort`` writes for the same virtual camera (``app/commands/undistort.py``: the same
resampling, file names, encoding and ``.npz`` tables), every file atomically. Checks that need no pixels
(outputs that would overwrite the project's own files, a bad format) run before the job starts
(:func:`check_view_target`, :func:`check_images_folder`) and raise InputError naming the file. A job polls for
cancellation between images; cancelled or failed, the export of all images removes the files it added, so a
folder holds either the whole export or none of it.
"""

from __future__ import annotations

from pathlib import Path

from app.cli_io import check_distinct_outputs, check_not_input, check_output_file, check_output_folder, \
    files_under, remove_new_files
from app.commands.undistort import output_names, undistort_image, write_image, write_view_files
from core.errors import InputError
from core.io.export import project_files
from core.remap import cached_remap_tables, write_tables_npz
from core.remap.cache import tables_description
from core.scene.project import Project

#: image formats by file suffix
FORMATS = {".png": "png", ".jpg": "jpg", ".jpeg": "jpg"}


def image_format(path: Path) -> str:
    """"png" or "jpg" from the suffix of ``path``; InputError naming it otherwise."""
    fmt = FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise InputError(f"output {path}: the file name must end in .png or .jpg")
    return fmt


def check_view_target(project: Project, path: Path, maps: bool = False) -> None:
    """A file for one view (``maps``: for the .npz tables): not one of the project's files, in a writable folder,
    with a known suffix."""
    path = Path(path)
    if maps:
        if path.suffix.lower() != ".npz":
            raise InputError(f"output {path}: the maps file name must end in .npz")
    else:
        image_format(path)
    check_output_file(path, project_files(project), "output")


def check_images_folder(project: Project, folder: Path, view, fmt: str = "png") -> list:
    """The output files of every image of the project in ``folder`` (:func:`output_names`), checked: the folder
    can be made, no output is an input or the project's file, no two outputs are one file."""
    folder = Path(folder)
    check_output_folder(folder, "output folder")
    images = [project.image_path(i) for i in range(len(project.images))]
    if not images:
        raise InputError(f"project {project.name}: has no images to export")
    names = output_names(images, view, fmt)
    check_distinct_outputs({f"output for image {img}": folder / n for img, files in zip(images, names)
                            for n, _ in files})
    own = project_files(project)
    for files in names:
        for name, _ in files:
            check_not_input(folder / name, own)
    return names


def export_view(camera, view, image_path, target, interpolation: str = "bilinear", cache=None,
                reporter=None) -> Path:
    """Write the view of ``image_path`` to ``target`` (.png or .jpg), as ``omnisfm undistort`` does (tables from
    ``cache``, a :class:`core.remap.TablesCache`, default the process's)."""
    fmt = image_format(target)
    if reporter is not None:
        reporter.update(0.0, f"{view.kind} view of {Path(image_path).name}")
    out, _ = undistort_image(image_path, camera, view, interpolation=interpolation, cache=cache)
    if reporter is not None:
        reporter.check_cancelled()
    write_image(Path(target), out, fmt)
    return Path(target)


def export_images(camera, view, images, names, folder, expected_size=None, interpolation: str = "bilinear",
                  fmt: str = "png", reporter=None) -> list[Path]:
    """Write the view of every image of ``images`` into ``folder`` under its ``names`` (:func:`check_images_folder`);
    on cancellation or failure the files it added are removed. The paths written."""
    folder = Path(folder)
    before = files_under(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    try:
        for k, (path, files) in enumerate(zip(images, names)):
            if reporter is not None:
                reporter.update(k / len(images), f"{view.kind} view of {Path(path).name} ({k + 1} of {len(images)})")
                reporter.check_cancelled()
            out, _ = undistort_image(path, camera, view, expected_size, interpolation)
            written += write_view_files(folder, files, out, view, fmt)
        if reporter is not None:
            reporter.check_cancelled()
    except BaseException:
        remove_new_files(folder, before)
        raise
    return written


def export_maps(camera, view, image_size, target, cache=None, reporter=None) -> Path:
    """Write the remap tables of ``view`` for ``image_size`` (W, H) images to ``target`` (.npz), the file of
    ``omnisfm undistort --maps``."""
    if reporter is not None:
        reporter.update(0.0, f"remap tables of the {view.kind} view")
    tables = cached_remap_tables(camera, view, image_size, cache)
    if reporter is not None:
        reporter.check_cancelled()
    write_tables_npz(target, tables, tables_description(camera, view, tables.image_size))
    return Path(target)
