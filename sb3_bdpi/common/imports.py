"""Objects named by ``"module:attr"`` strings, so that YAML files and ``-params`` can carry them."""

from __future__ import annotations

import importlib
from typing import Any


def import_object(target: str) -> Any:
    """Import ``attr`` (dotted attributes allowed) from ``module``, given as ``"module:attr"``."""
    module_name, sep, attr = target.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"{target!r} is not a 'module:attr' import path")
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as error:
        raise ValueError(f"cannot import module {module_name!r} (from {target!r}): {error}") from error
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"module {module_name!r} has no attribute {attr!r} (from {target!r})")
        obj = getattr(obj, part)
    return obj
