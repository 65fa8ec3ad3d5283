"""Names of a package that load with their module on first use (PEP 562).

A package whose modules import torch (or another slow import) can still be imported
by a process that needs none of them: its ``__init__`` names what it offers and where
each lives, and :func:`lazy_getattr` gives it the module ``__getattr__`` that imports
a name's module the first time the name is asked for (and keeps the value).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_getattr"]


def lazy_getattr(package: str, module_of: Mapping[str, str]) -> Callable[[str], Any]:
    """The ``__getattr__`` of ``package`` for the names of ``module_of`` ({name: the
    submodule that defines it}): ``__getattr__ = lazy_getattr(__name__, {...})``."""

    def __getattr__(name: str) -> Any:
        module = module_of.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        setattr(sys.modules[package], name, value)  # asked once: a plain attribute after
        return value

    return __getattr__
