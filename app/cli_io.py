"""JSON input and output for the command line: clear errors naming the file, atomic writes,
and never overwriting an input file (``docs/conventions.md``)."""

from __future__ import annotations

import json
import math
import os
import shutil
import stat
import sys
import tempfile
from pathlib import Path

import numpy as np

from core.errors import EstimationError, InputError
from core.io.atomic import atomic_write_json, os_reason
from core.io.limits import (MAX_JSON_BYTES, MAX_SIGMA_PX, check_coordinates, check_image_pixels,
                            check_view_field_in_image, subsample_matches)


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not allowed in JSON")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"number {text} is out of range")
    return value


def read_json_input(path: str | Path, what: str = "input"):
    """Parse a JSON file; NaN, Infinity and numbers overflowing a float are refused.

    Raises :class:`InputError` naming ``what`` and the file, e.g.
    ``matches file m.json: not valid JSON: Expecting value at line 3 column 5``; a file larger than
    :data:`core.io.limits.MAX_JSON_BYTES` (``/dev/zero``) is refused after reading that many bytes.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_JSON_BYTES + 1)
        if len(data) > MAX_JSON_BYTES:
            raise InputError(f"{what} file {path}: is larger than the limit of {MAX_JSON_BYTES >> 20} MiB")
        text = data.decode("utf-8")
    except FileNotFoundError:
        raise InputError(f"{what} file {path}: not found") from None
    except OSError as exc:
        raise InputError(f"{what} file {path}: cannot be read: {os_reason(exc)}") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{what} file {path}: cannot be read: not UTF-8 text ({exc.reason} at byte "
                         f"{exc.start})") from None
    try:
        return json.loads(text, parse_constant=_refuse_constant, parse_float=_finite_float)
    except json.JSONDecodeError as exc:
        raise InputError(f"{what} file {path}: not valid JSON: {exc.msg} at line {exc.lineno} "
                         f"column {exc.colno}") from None
    except (ValueError, RecursionError) as exc:
        raise InputError(f"{what} file {path}: not valid JSON: {exc}") from None


def _resolved(path: Path, what: str) -> Path:
    """``path`` with every link followed; a link loop or an over-long name is an InputError naming ``what``."""
    try:
        return path.resolve()
    except RuntimeError:  # Python 3.11 reports a symbolic-link loop this way
        raise InputError(f"{what}: is a symbolic link loop") from None
    except OSError as exc:
        raise InputError(f"{what}: {os_reason(exc)}") from None


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return _resolved(a, f"output {a}") == _resolved(b, f"input {b}")


def check_not_input(out: str | Path, inputs) -> None:
    """Raise :class:`InputError` if ``out`` is the same file as any of ``inputs`` (None ignored)."""
    out = Path(out)
    for inp in inputs:
        if inp is None:
            continue
        inp = Path(inp)
        if _same_file(out, inp):
            raise InputError(f"output {out}: refusing to overwrite the input file {inp}")


def check_regular_target(path: str | Path, what: str) -> None:
    """An output is written by renaming a complete temporary file over it, which would REPLACE a device, a
    FIFO, a socket or a symbolic link (``/dev/null``, ``/dev/full``, a link to ``/proc/self/fd/1``) by a
    regular file: such targets are refused (InputError naming ``what``); existing regular files, folders
    (checked by the caller) and new names pass."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise InputError(f"{what}: {os_reason(exc)}") from None
    if stat.S_ISLNK(st.st_mode):
        raise InputError(f"{what}: is a symbolic link; give the file it points to (an output is replaced as a "
                         f"whole, which would replace the link)")
    if not (stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode)):
        raise InputError(f"{what}: is not a regular file (a device, FIFO or socket): refusing to replace it")


def check_distinct_outputs(outputs: dict) -> None:
    """Two outputs of one run with the same path (``--ply x --obj x``) would leave only the last one: refused.
    ``outputs`` maps option names to paths (None ignored)."""
    seen: dict[Path, str] = {}
    for option, path in outputs.items():
        if path is None:
            continue
        key = _resolved(Path(path), f"{option} {path}")
        if key in seen:
            raise InputError(f"{option} {path}: the same path as {seen[key]}; give each output its own path")
        seen[key] = option


def _probe_writable(folder: Path, what: str) -> None:
    """Create and remove a temporary file in ``folder``: a read-only folder (or file system) is refused
    now, before the work, not after it."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".omnisfm-probe.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise InputError(f"{what}: folder {folder} is not writable: {os_reason(exc)}") from None
    os.close(fd)
    os.unlink(tmp)


def check_output_file(path: str | Path, inputs=(), option: str = "output") -> None:
    """Refuse an output file before the work starts: the same file as an input, a folder, in a missing
    or read-only folder, a device, FIFO or link (:func:`check_regular_target`). Raises :class:`InputError`
    naming ``option`` and the path."""
    path = Path(path)
    what = f"{option} {path}"
    check_not_input(path, inputs)
    check_regular_target(path, what)
    if path.is_dir():
        raise InputError(f"{what}: is a folder, not a file")
    if not path.parent.is_dir():
        raise InputError(f"{what}: folder {path.parent} does not exist")
    _probe_writable(path.parent, what)


def check_output_folder(path: str | Path, option: str) -> None:
    """Refuse an output folder before the work starts: an existing file, a missing parent folder, or a
    folder that cannot be written. Raises :class:`InputError` naming ``option`` and the path."""
    path = Path(path)
    what = f"{option} {path}"
    _resolved(path, what)  # a symbolic-link loop or an over-long name is refused here, before the work
    if path.exists() and not path.is_dir():
        raise InputError(f"{what}: is a file, not a folder")
    if not path.exists() and not path.parent.is_dir():
        raise InputError(f"{what}: folder {path.parent} does not exist")
    _probe_writable(path if path.is_dir() else path.parent, what)


def files_under(folder: str | Path) -> set[Path] | None:
    """Every path under ``folder`` (None if it does not exist): the state to go back to on failure."""
    folder = Path(folder)
    return set(folder.rglob("*")) if folder.is_dir() else None


def remove_new_files(folder: str | Path, before: set[Path] | None) -> None:
    """Undo a failed write into ``folder``: remove what is new since ``files_under`` gave ``before``
    (the whole folder if it did not exist then). Files that were there before are left alone."""
    folder = Path(folder)
    if before is None:
        shutil.rmtree(folder, ignore_errors=True)
        return
    for p in sorted(files_under(folder) or (), key=lambda q: len(q.parts), reverse=True):
        if p in before:
            continue
        try:
            p.rmdir() if p.is_dir() and not p.is_symlink() else p.unlink()
        except OSError:
            pass


def write_json_output(path: str | Path, obj, inputs=()) -> None:
    """Write ``obj`` as JSON atomically (complete or absent), never over an input file."""
    path = Path(path)
    check_not_input(path, inputs)
    check_regular_target(path, f"output {path}")
    if path.is_dir():
        raise InputError(f"output {path}: is a folder, not a file")
    if not path.parent.is_dir():
        raise InputError(f"output {path}: folder {path.parent} does not exist")
    try:
        json.dumps(obj, allow_nan=False)
    except ValueError as exc:  # a NaN in a result is a failed estimation, never written
        raise EstimationError(f"output {path}: the result holds a non-finite number ({exc})") from None
    except TypeError as exc:
        raise TypeError(f"output {path}: not JSON-serialisable: {exc}") from None
    try:
        atomic_write_json(path, obj)
    except OSError as exc:
        raise InputError(f"output {path}: cannot be written: {os_reason(exc)}") from None


def finish_result(doc: dict, out, inputs, refusal: EstimationError | None, save=None) -> None:
    """The end of a command that saves a project and writes RESULT.json ``doc``, in the command line's order: a
    result holding a non-finite number is a failed estimation before anything is written; then the project is
    saved (``save()``, when given) unless the result is refused (``refusal``, :func:`verdict_refusal`); ``out`` is
    written, a refused result too (it says why); then the refusal is raised (exit 3)."""
    try:
        json.dumps(doc, allow_nan=False)
    except ValueError as exc:
        raise EstimationError(f"the result holds a non-finite number ({exc})") from None
    if save is not None and refusal is None:
        save()
    if out is not None:
        write_json_output(out, doc, inputs)
    if refusal is not None:
        raise refusal


#: the camera families ``--camera`` accepts (auto chooses by GRIC)
CAMERAS = ("auto", "fisheye", "paracatadioptric", "hyperbolic", "spherical")


def add_estimation_options(parser, what: str) -> None:
    """The options every estimating command shares: --camera, --fov-deg, --seed, --sigma-px, --strict.

    ``what`` names the matches input for the --sigma-px default, e.g. "--matches" or "--pairs"."""
    parser.add_argument("--camera", default="auto", choices=CAMERAS,
                        help="camera family (default: auto, by GRIC)")
    parser.add_argument("--fov-deg", type=float, metavar="F", help="nominal field of view in degrees")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--sigma-px", type=float, default=None, metavar="S",
                        help=f"assumed pixel noise of the matches (default 0.5 for {what}, 1.0 for images)")
    parser.add_argument("--strict", action="store_true",
                        help="exit 3 on a doubtful verdict too (a failed one always exits 3)")


def verdict_refusal(verdict, strict: bool) -> EstimationError | None:
    """The EstimationError (exit 3) to raise when ``verdict`` (:class:`core.pipeline.verdict.Verdict`) failed, or
    is doubtful with ``--strict`` (its message gives the first reasons, the worst first); None otherwise."""
    from core.pipeline.verdict import DOUBTFUL, FAILED

    if verdict is None or not (verdict.status == FAILED or strict and verdict.status == DOUBTFUL):
        return None
    return EstimationError(f"the result is {verdict.status}"
                          + (" (--strict)" if verdict.status == DOUBTFUL else "") + ": "
                          + "; ".join(verdict.reasons[:3]))


def estimation_sigma(args, matches_given: bool) -> float:
    """Check the shared options of :func:`add_estimation_options` (--fov-deg in [30, 360), --seed >= 0,
    --sigma-px > 0) and return the pixel noise: --sigma-px, else 0.5 for matches files, 1.0 for images."""
    if args.fov_deg is not None and not (math.isfinite(args.fov_deg) and 30 <= args.fov_deg < 360):
        raise InputError(f"--fov-deg must be in [30, 360), got {args.fov_deg}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    from core.pipeline.two_view.context import default_sigma_px

    sigma = args.sigma_px if args.sigma_px is not None else default_sigma_px(not matches_given)
    if not (math.isfinite(sigma) and 0 < sigma <= MAX_SIGMA_PX):
        raise InputError(f"--sigma-px must be > 0 and at most {MAX_SIGMA_PX:g} px, got {sigma:g}")
    return float(sigma)


class StderrReporter:
    """Job reporter of the commands: progress lines on stderr, only when the message changes, without the
    chatty per-iteration messages; nothing with ``quiet``. Never cancelled (Ctrl+C is exit 130)."""

    QUIET_PREFIXES = ("RANSAC:", "refining", "LM iteration")

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.last = ""

    def update(self, fraction: float, message: str = "") -> None:
        if self.quiet or not message or message == self.last or message.startswith(self.QUIET_PREFIXES):
            return
        self.last = message
        print(f"[{100 * min(max(fraction, 0.0), 1.0):3.0f}%] {message}", file=sys.stderr, flush=True)

    def warn(self, message: str) -> None:
        """A ``warning:`` line on stderr (unless quiet)."""
        if not self.quiet:
            print(f"warning: {message}", file=sys.stderr, flush=True)

    def check_cancelled(self) -> None:
        pass


def image_without_view_field(exc: Exception, paths) -> Exception:
    """``exc`` (an EstimationError of the pipeline), naming the image when it says that no view-field
    boundary was found (a black or flat image): the first of ``paths`` whose detection fails is named."""
    if "no view-field boundary" not in str(exc):
        return exc
    from core.io.images import read_image
    from core.viewfield.detect import detect_view_field

    for path in paths:
        try:
            detect_view_field(read_image(path))
        except EstimationError as found:
            return EstimationError(f"image {path}: {found}")
    return exc


def image_size_field(value, where: str) -> tuple[int, int]:
    """The ``image_size`` of a JSON input: two positive integers (width, height), else an InputError."""
    size = number_list(value, 2, "image_size", where)
    if any(v <= 0 or v != int(v) for v in size):
        raise InputError(f"{where}: image_size must be two positive integers, got {size}")
    check_image_pixels(int(size[0]), int(size[1]), f"{where}: image_size")
    return int(size[0]), int(size[1])


def view_field_field(value, size: tuple[int, int], where: str):
    """The ``view_field`` of a JSON input as a ViewField whose centre lies in the image ``size``."""
    from core.viewfield.precalibration import ViewField, ViewFieldError

    try:
        vf = ViewField.from_dict(value)
    except (ViewFieldError, TypeError, KeyError, ValueError) as exc:
        raise InputError(f"{where}: view_field: {exc}") from None
    check_view_field_in_image(vf.center, vf.semi_axes, size, f"{where}: view_field")
    return vf


def matches_array(rows: list, size: tuple[int, int], what: str, where: str, seed: int, warnings: list):
    """The checked rows (lists of equal length, numbers checked by :func:`number_list`) of a JSON matches
    list as an (N, 4 or 5) float array: coordinates far outside the ``size`` image are refused
    (:func:`core.io.limits.check_coordinates`), and more rows than
    :data:`core.io.limits.MAX_MATCHES_PER_PAIR` are subsampled with ``seed`` (a warning appended to
    ``warnings``)."""
    m = np.asarray(rows, float)
    check_coordinates(m[:, :4], size, f"{where}: {what}")
    keep = subsample_matches(len(m), seed)
    if keep is not None:
        warnings.append(f"{where}: {what}: {len(m)} matches are more than the limit of {len(keep)}; "
                        f"a random subsample of {len(keep)} (seed {seed}) is used")
        m = m[keep]
    return m


def fov_field(value, where: str) -> float | None:
    """The optional ``fov_deg`` of a JSON input: None or a number in [30, 360)."""
    if value is None:
        return None
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 30 <= value < 360):
        raise InputError(f"{where}: fov_deg must be a number in [30, 360), got {value!r}")
    return float(value)


def number_list(value, n: int | None, what: str, where: str) -> list:
    """``value`` if it is a JSON list of (``n``) finite numbers, else an InputError naming ``where`` and ``what``.

    Finite means below 1e300 in magnitude: a huge JSON integer (10**400) would overflow a float later."""
    if not isinstance(value, list) or (n is not None and len(value) != n) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) < 1e300 for v in value):
        count = f"{n} " if n is not None else ""
        raise InputError(f"{where}: {what} must be a list of {count}finite numbers, got {json.dumps(value)[:80]}")
    return value
