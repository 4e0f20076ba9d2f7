"""How long the main window takes to open a 10-image project ("opens in under 2 s").

Builds a project of N 1024 x 1024 JPEGs with a few thousand point tracks in a temporary folder,
then measures, in the same process: (a) ``load_project`` of the folder alone (the baseline) and
(b) ``MainWindow.open_project`` until the window shows the first image and all thumbnails (events
processed, window painted). Prints both times, their ratio, and the slowest functions of (b).

    QT_QPA_PLATFORM=offscreen .venv/bin/python bench/app_open.py [--images 10] [--tracks 3000]
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6.QtCore import QSettings  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from app.main_window import MainWindow  # noqa: E402
from core.io.project import load_project  # noqa: E402
from tests.gui.many_images import write_project  # noqa: E402


def shown(window: MainWindow, n_images: int) -> bool:
    """The first image and every thumbnail are on screen."""
    thumbs = window.thumbnails
    return (thumbs.count() == n_images and window.image_view.has_image
            and all(not thumbs.item(k).icon().isNull() for k in range(n_images)))


def open_and_show(app: QApplication, window: MainWindow, folder: Path, n_images: int) -> float:
    """Seconds from ``open_project`` until :func:`shown` holds and the window has been painted."""
    t0 = time.perf_counter()
    if not window.open_project(folder):
        raise RuntimeError(f"cannot open {folder}")
    while not shown(window, n_images):
        app.processEvents()
        if time.perf_counter() - t0 > 60:
            raise RuntimeError("the project did not show within 60 s")
    window.repaint()
    app.processEvents()
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=10)
    parser.add_argument("--tracks", type=int, default=3000)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    app = QApplication.instance() or QApplication(sys.argv[:1])
    with tempfile.TemporaryDirectory() as tmp:
        QSettings.setDefaultFormat(QSettings.Format.IniFormat)
        QSettings.setPath(QSettings.Format.IniFormat, QSettings.Scope.UserScope, tmp)
        folder = Path(tmp) / "project"
        write_project(folder, n_images=args.images, n_tracks=args.tracks, size=args.size)
        load_s = min(_timed(lambda: load_project(folder)) for _ in range(args.repeats))
        times = []
        for _ in range(args.repeats):
            window = MainWindow(show_3d=False, settings=QSettings(str(Path(tmp) / "s.ini"),
                                                                  QSettings.Format.IniFormat))
            window.resize(1400, 900)
            window.show()
            app.processEvents()
            times.append(open_and_show(app, window, folder, args.images))
            window.close()
            window.deleteLater()
            app.processEvents()
        window = MainWindow(show_3d=False)
        window.resize(1400, 900)
        window.show()
        app.processEvents()
        profile = cProfile.Profile()
        profile.enable()
        open_and_show(app, window, folder, args.images)
        profile.disable()
        window.close()
    open_s = min(times)
    print(f"{args.images} images {args.size}x{args.size}, {args.tracks} tracks")
    print(f"load_project           {1000 * load_s:8.1f} ms (baseline)")
    print(f"open + show in window  {1000 * open_s:8.1f} ms (best of {args.repeats}; "
          f"all: {', '.join(f'{1000 * t:.0f}' for t in times)} ms)")
    print(f"ratio open/load        {open_s / load_s:8.1f}x   target: open < 2000 ms -> "
          f"{'met' if open_s < 2.0 else 'NOT met'}")
    print("slowest functions of one open (cumulative):")
    pstats.Stats(profile).sort_stats("cumulative").print_stats(12)


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()
