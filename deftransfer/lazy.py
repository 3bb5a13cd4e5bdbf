"""Package attributes imported on first use (PEP 562): a package's ``__getattr__`` and
``__dir__`` made from a table of its public names, so that importing the package (and
``deftransfer --help``) loads none of the modules behind them.

>>> ns = {}
>>> getattr_, dir_ = lazy_attributes("deftransfer", ns, {"errors": ("ConfigError",)})
>>> getattr_("ConfigError").__name__, "ConfigError" in ns, "ConfigError" in dir_()
('ConfigError', True, True)
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping
from typing import Any


def lazy_attributes(
    package: str, namespace: dict[str, Any], modules: Mapping[str, Iterable[str]],
    aliases: Mapping[str, tuple[str, str]] | None = None,
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of ``package`` (whose globals are
    ``namespace``): each name that ``modules`` lists under a module (relative to
    ``package``, e.g. ``"transfer"`` or ``"..mesh"``) is imported from it when first
    asked for, and kept in ``namespace``; ``aliases`` give other names to ``(module,
    attribute)``."""
    module_of = {name: module for module, names in modules.items() for name in names}
    aliases = dict(aliases or {})

    def __getattr__(name: str) -> Any:
        module, attribute = aliases.get(name, (module_of.get(name), name))
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        if not module.startswith("."):
            module = f".{module}"
        value = namespace[name] = getattr(importlib.import_module(module, package), attribute)
        return value

    def __dir__() -> list[str]:
        return sorted({*namespace, *module_of, *aliases})

    return __getattr__, __dir__


def public_names(modules: Mapping[str, Iterable[str]]) -> list[str]:
    """The names a table of :func:`lazy_attributes` lists, in its order (a package's
    ``__all__``)."""
    return [name for names in modules.values() for name in names]
