"""Atomic file writes: write a temporary file in the same folder, fsync, rename over the target.

A reader sees either the old complete file or the new complete file, never half of one.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable


def fsync_dir(folder: Path) -> None:
    """Flush a folder's entries (the rename) to disk, where the OS allows it."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (this one included)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, owned by another user
        return True
    return True


def remove_stale_temporaries(path: Path) -> int:
    """Delete temporary files an earlier, killed write of ``path`` left beside it; returns how many.

    Temporaries are named ``.<name>.<pid>-<random>.tmp`` (:func:`atomic_write`): those of a process that is
    still running (another writer at work, or this process) are left alone."""
    removed = 0
    for tmp in path.parent.glob(f".{path.name}.*.tmp"):
        pid = tmp.name[len(path.name) + 2:].split("-", 1)[0]
        if pid.isdigit() and _alive(int(pid)):
            continue
        try:
            tmp.unlink()
            removed += 1
        except OSError:
            pass
    return removed


def atomic_write(path: str | Path, write: Callable[[object], None], binary: bool = False) -> None:
    """Call ``write(fileobj)`` on a temporary file beside ``path``, then rename it to ``path``.

    On any error the temporary file is removed and ``path`` is left as it was; temporaries left by an
    earlier write that was killed (no chance to clean up) are removed first, never those of a writer
    still running (the temporary's name holds its process id).
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    remove_stale_temporaries(folder / path.name)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}-", suffix=".tmp", dir=folder)
    try:
        # mkstemp creates 0600; keep the target's mode, or the usual 0644 for a new file
        try:
            mode = path.stat().st_mode & 0o777
        except OSError:
            mode = 0o644
        os.chmod(tmp, mode)
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    fsync_dir(folder)


def atomic_copy(source: str | Path, target: str | Path) -> None:
    """Copy the file ``source`` to ``target`` atomically (complete or absent; timestamps kept)."""
    source = Path(source)
    with open(source, "rb") as src:
        atomic_write(target, lambda f: shutil.copyfileobj(src, f, 1 << 20), binary=True)
    try:
        shutil.copystat(source, target)
    except OSError:
        pass


def os_reason(exc: OSError) -> str:
    """The reason of an OSError without the temporary file name, e.g. 'No space left on device'."""
    return exc.strerror or str(exc) or type(exc).__name__


def os_error_text(exc: OSError) -> str:
    """An OSError as one line naming its file(s) and the reason, e.g. '/data/P: Read-only file system'."""
    names = [str(n) for n in (exc.filename, exc.filename2) if n is not None]
    return f"{' -> '.join(names) or 'a file'}: {os_reason(exc)}"


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write(path, lambda f: f.write(text))


def atomic_write_json(path: str | Path, obj) -> None:
    """Write ``obj`` as indented JSON (NaN and infinity refused: they are not JSON)."""
    text = json.dumps(obj, indent=2, allow_nan=False) + "\n"
    atomic_write_text(path, text)
