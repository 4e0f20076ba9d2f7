"""The names a user knows a project's images by: their file names (``Fisheye2_8.jpg``), not the 0-based indices the
code keeps them at (image 7 of the list). Every text the app shows about an image names it so: the walkthrough's
pair and step texts, the pair view's table, the undo texts and the status bar."""

from __future__ import annotations

import re
from pathlib import PurePosixPath

#: "image 3", "images 3 and 5", "images 3, 5 and 7", "images 3–7" in a text that numbers the images by index
_IMAGE_INDICES = re.compile(r"\b(images?) (\d+(?:(?:, | and |–)\d+)*)\b")
#: "pair (6, 14)", "the pairs (6, 14), (3, 4) and (0, 1)": pairs of images by index, as the multi-view texts give them
_PAIR_INDICES = re.compile(r"\b(pairs?) (\(\d+, \d+\)(?:(?:, | and )\(\d+, \d+\))*)")
_ONE_PAIR = re.compile(r"\((\d+), (\d+)\)")


def image_name(project, k: int) -> str:
    """The file name of image ``k`` of ``project`` (its relative path's last part); ``str(k)`` without a project
    or beyond its images (a text about indices only)."""
    if project is None or not 0 <= k < len(project.images):
        return str(k)
    return PurePosixPath(str(project.images[k].path).replace("\\", "/")).name


def image_names(project, n: int | None = None) -> list[str]:
    """The names (:func:`image_name`) of the project's images, or of images 0..n-1 (``n`` given)."""
    count = len(project.images) if n is None and project is not None else (n or 0)
    return [image_name(project, k) for k in range(count)]


def pair_name(project, i: int, j: int) -> str:
    """Images i and j as the user knows them: "Fisheye2_8.jpg and Fisheye2_15.jpg"."""
    return f"{image_name(project, i)} and {image_name(project, j)}"


def with_image_names(text: str, names, first: int = 0) -> str:
    """``text`` with every image number ("image 3", "images 3 and 5", "images 3–7") replaced by the image's name,
    ``names[number - first]`` (first = 1 for a text that numbers the images of a pair 1 and 2); "image" is
    dropped before a name. A pair of numbers after "pair" or "pairs" ("the pairs (6, 14), (3, 4)") becomes the
    two names joined by a dash, as the walkthrough names a pair ("the pairs Fisheye2_7.jpg–Fisheye2_15.jpg,
    Fisheye2_4.jpg–Fisheye2_5.jpg"). A number beyond ``names`` stays as it is."""

    def name_of(s: str) -> str | None:
        k = int(s) - first
        return names[k] if 0 <= k < len(names) else None

    def pairs(m: re.Match) -> str:
        if any(name_of(a) is None or name_of(b) is None for a, b in _ONE_PAIR.findall(m.group(2))):
            return m.group(0)
        return f"{m.group(1)} " + _ONE_PAIR.sub(lambda p: f"{name_of(p.group(1))}–{name_of(p.group(2))}", m.group(2))

    def named(m: re.Match) -> str:
        numbers = re.split(r"(, | and |–)", m.group(2))
        parts = [name_of(s) if i % 2 == 0 else s for i, s in enumerate(numbers)]
        if any(p is None for p in parts):
            return m.group(0)
        return "".join(parts)

    return _PAIR_INDICES.sub(pairs, _IMAGE_INDICES.sub(named, text))
