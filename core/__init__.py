"""OmniSfM core library: numpy, scipy and OpenCV only (no Qt, no VTK)."""

__version__ = "0.1.0"
