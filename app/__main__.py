"""``python -m app [PROJECT_DIR]``: the same as ``omnisfm gui [PROJECT_DIR]``."""

import sys

from app.cli import main

if __name__ == "__main__":
    sys.exit(main(["gui", *sys.argv[1:]]))
