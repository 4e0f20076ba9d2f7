"""Lazy exports of a package (PEP 562): a name is imported from its module on first use, so importing
the package stays cheap."""

from __future__ import annotations

import sys
from importlib import import_module
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Callable


def lazy_getattr(package: str, modules: dict[str, str]) -> Callable[[str], object]:
    """The module ``__getattr__`` of ``package`` that imports ``name`` from ``package.<modules[name]>`` on
    first use and keeps it in the package's namespace; other names raise AttributeError."""
    namespace = sys.modules[package].__dict__

    def __getattr__(name: str):
        if name not in modules:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(import_module(f"{package}.{modules[name]}"), name)
        namespace[name] = value
        return value

    return __getattr__
