"""Names a package exports without importing the modules that define them until first use, so
that reading a light module of a heavy package (``model.config``, ``scis.config``) loads no torch."""

from __future__ import annotations

import importlib


def lazy_exports(package: str, exports: dict[str, str]):
    """A module ``__getattr__`` for ``package`` that returns ``exports[name]``'s ``name``
    (``{name: defining module}``), importing that module on first use (PEP 562)."""

    def __getattr__(name):
        if name in exports:
            return getattr(importlib.import_module(exports[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
