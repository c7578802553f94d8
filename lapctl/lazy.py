"""Lazy package attributes (PEP 562), so that importing one submodule of a package does not load
its siblings: ``__getattr__ = lazy_attributes(__name__, {"Name": "pkg.module"}, globals())``."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, MutableMapping
from typing import Any


def lazy_attributes(package: str, table: Mapping[str, str],
                    namespace: MutableMapping[str, Any]) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``package``: ``name`` is imported from ``table[name]`` on
    first use and kept in ``namespace``; AttributeError for a name not in ``table``."""

    def getattr_(name: str) -> Any:
        mod = table.get(name)
        if mod is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(mod), name)
        namespace[name] = value
        return value

    return getattr_


__all__ = ["lazy_attributes"]
