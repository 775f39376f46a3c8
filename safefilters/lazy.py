"""Lazy package attributes (PEP 562): a package lists what it exports and the module each comes from,
and a name's module is imported at its first use, so that importing the package stays light."""

from __future__ import annotations

from collections.abc import Callable
from importlib import import_module, metadata
from typing import Any

__all__ = ["lazy_attributes", "distribution_version"]


def distribution_version(name: str = "slide-safefilters") -> str:
    """The installed distribution's version; "0+unknown" when the code runs from a source tree."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "0+unknown"


def lazy_attributes(package: str, table: dict[str, str], namespace: dict[str, Any]) -> tuple[Callable, Callable]:
    """The `__getattr__` and `__dir__` of `package`: `table` maps a name to its module, relative to the
    package (`"tables"` is `package.tables`); `__version__` is the distribution's. A name, once read,
    is kept in the package's `namespace` (its globals), so later reads skip the lookup."""

    def __getattr__(name: str) -> Any:
        if name == "__version__":
            value: Any = distribution_version()
        elif name in table:
            value = getattr(import_module(f"{package}.{table[name]}"), name)
        else:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(namespace.get("__all__", ())))

    return __getattr__, __dir__
