"""Reader of the Oxford VGG multi-view line data layout (``*.P``, ``*.lines``, ``*nview-lines``).

A folder holds one ``<view>.P`` (3x4 camera, pixel frame with the origin at the top-left pixel) and one
``<view>.lines`` (a segment ``x0 y0 x1 y1`` per row; extra columns, as in model_house, are ignored) per view,
with view names such as ``house.000``, ``bt.000`` or ``001`` (sorted by name), and one ``*nview-lines`` file:
a row per 3D line, column k the 0-based row index into view k's ``.lines`` file, ``*`` or -1 where the line
is not seen. Malformed input raises :class:`core.errors.InputError` naming the file and line number.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.errors import InputError


@dataclass(frozen=True)
class VggLineData:
    """view_names (V,), P (V, 3, 4), segments (M, V, 4) pixels (0 where unseen), visible (M, V) bool,
    dropped: rows of the nview file seen in fewer than 2 views (not included)."""

    folder: Path
    view_names: tuple[str, ...]
    P: np.ndarray
    segments: np.ndarray
    visible: np.ndarray
    dropped: int = 0


def _read_rows(path: Path) -> list[tuple[int, list[str]]]:
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    return [(i + 1, line.split()) for i, line in enumerate(text.splitlines()) if line.strip()]


def _floats(path: Path, lineno: int, tokens: list[str], count: int | None, minimum: int = 0) -> list[float]:
    if count is not None and len(tokens) != count:
        raise InputError(f"{path}:{lineno}: expected {count} numbers, got {len(tokens)}")
    if len(tokens) < minimum:
        raise InputError(f"{path}:{lineno}: expected at least {minimum} numbers, got {len(tokens)}")
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        raise InputError(f"{path}:{lineno}: not a number in {' '.join(tokens)!r}") from None
    if not all(np.isfinite(values)):
        raise InputError(f"{path}:{lineno}: non-finite number in {' '.join(tokens)!r}")
    return values


def read_camera(path: Path) -> np.ndarray:
    """A 3x4 camera matrix from a ``.P`` file."""
    rows = _read_rows(path)
    if len(rows) != 3:
        raise InputError(f"{path}: expected 3 rows of 4 numbers, got {len(rows)} rows")
    P = np.array([_floats(path, n, tok, 4) for n, tok in rows])
    if np.linalg.matrix_rank(P) < 3:
        raise InputError(f"{path}: the camera matrix has rank < 3")
    return P


def read_segments(path: Path) -> np.ndarray:
    """Segments (S, 4) from a ``.lines`` file (the first 4 columns of each row)."""
    rows = _read_rows(path)
    return np.array([_floats(path, n, tok, None, 4)[:4] for n, tok in rows]).reshape(-1, 4)


def _find_nview(folder: Path) -> Path:
    found = sorted(p for p in folder.glob("*nview-lines") if p.is_file())
    if not found:
        raise InputError(f"{folder}: no '*nview-lines' file")
    if len(found) > 1:
        raise InputError(f"{folder}: several '*nview-lines' files: {', '.join(p.name for p in found)}")
    return found[0]


def read_vgg_lines(folder: str | Path) -> VggLineData:
    """Read a VGG line data set from ``folder`` (see the module docstring)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder")
    cams = sorted(p for p in folder.glob("*.P") if p.is_file())
    if len(cams) < 2:
        raise InputError(f"{folder}: need at least 2 '*.P' camera files, found {len(cams)}")
    names = tuple(p.name[:-2] for p in cams)
    P = np.stack([read_camera(p) for p in cams])
    segs = []
    for name in names:
        path = folder / f"{name}.lines"
        if not path.is_file():
            raise InputError(f"{path}: missing segment file for view {name}")
        segs.append(read_segments(path))
    nview = _find_nview(folder)
    V = len(names)
    index_rows = []
    for lineno, tokens in _read_rows(nview):
        if len(tokens) != V:
            raise InputError(f"{nview}:{lineno}: expected {V} columns (one per view), got {len(tokens)}")
        row = []
        for k, tok in enumerate(tokens):
            if tok == "*":
                row.append(-1)
                continue
            try:
                idx = int(tok)
            except ValueError:
                raise InputError(f"{nview}:{lineno}: column {k + 1} is neither an index nor '*': {tok!r}") from None
            if idx < -1 or idx >= len(segs[k]):
                raise InputError(f"{nview}:{lineno}: index {idx} out of range for {names[k]}.lines "
                                 f"({len(segs[k])} segments)")
            row.append(idx)
        index_rows.append(row)
    if not index_rows:
        raise InputError(f"{nview}: no line correspondences")
    idx = np.array(index_rows)
    seen = idx >= 0
    keep = seen.sum(axis=1) >= 2
    idx, seen = idx[keep], seen[keep]
    if not len(idx):
        raise InputError(f"{nview}: no line is seen in 2 or more views")
    segments = np.zeros(idx.shape + (4,))
    for k in range(V):
        rows = seen[:, k]
        segments[rows, k] = segs[k][idx[rows, k]]
    return VggLineData(folder, names, P, segments, seen, int((~keep).sum()))
