"""``omnisfm gui [PROJECT_DIR]``: open the main window (on a project, or on the start page)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("gui", help="open the desktop application",
                              description="Open the OmniSfM window, on PROJECT_DIR if given.")
    p.add_argument("project_dir", nargs="?", metavar="PROJECT_DIR", type=Path,
                   help="a project folder (with project.json)")
    p.add_argument("--no-3d", dest="show_3d", action="store_false",
                   help="leave out the 3D pane (for machines without OpenGL)")
    p.set_defaults(func=run)


def display_problem(environ=os.environ, platform: str = sys.platform) -> str | None:
    """Why no window can open here (None when one can): on Linux, Qt's default platform plugin (xcb) aborts the
    process when there is no X server, so a missing DISPLAY / WAYLAND_DISPLAY is said before Qt starts, unless
    QT_QPA_PLATFORM names another plugin (offscreen, wayland, vnc, ...)."""
    if not platform.startswith("linux"):
        return None
    qpa = environ.get("QT_QPA_PLATFORM", "")
    if qpa and not qpa.startswith("xcb"):
        return None
    if environ.get("DISPLAY") or (environ.get("WAYLAND_DISPLAY") and not qpa):
        return None
    return ("no display to open a window on (DISPLAY is not set): run it in a desktop session, or under "
            "'xvfb-run -a omnisfm gui', or with QT_QPA_PLATFORM=offscreen")


def run(args: argparse.Namespace) -> int:
    from core.errors import InputError
    from core.io.project import load_project

    # a bad folder is reported on the command line (exit 2) before any window opens; missing image
    # files are not: the window opens the project with them marked missing
    project = (load_project(args.project_dir, allow_missing_images=True)
               if args.project_dir is not None else None)
    problem = display_problem()
    if problem is not None:
        raise InputError(problem)
    from app.main_window import run_app

    return run_app(project, show_3d=args.show_3d)
