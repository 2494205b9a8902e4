"""Old names keep working after a rename: modules that moved and functions that were renamed.

Scripts written against an earlier layout (``import slam.mapstore``, ``landmarks.place``,
``slam.graph.optimise``) still run, with a :class:`DeprecationWarning` naming the new home.  The
packages register their own tables (``slam.MOVED_MODULES``, ``landmarks.MOVED_MODULES``); this
module holds the mechanism, at the bottom of the dependency order so that both can use it.
"""

from __future__ import annotations

import importlib
import importlib.machinery
import sys
import warnings
from collections.abc import Callable

__all__ = ["alias_modules", "renamed_attributes"]


class _MovedModules:
    """A meta path finder and its loader: an old module name imports as the module at its new home
    (the same object, so that ``slam.mapstore.load_map is slam.map.store.load_map``).  No
    ``importlib.abc`` base classes: importing them costs every process about 20 ms."""

    def __init__(self, moved: dict[str, str]) -> None:
        self.moved = moved
        self._specs: dict[str, importlib.machinery.ModuleSpec] = {}

    def find_spec(self, name, path=None, target=None):
        if name not in self.moved:
            return None
        # a package when some other moved name lies below it (slam.readers -> slam.readers.tum)
        package = any(other.startswith(name + ".") for other in self.moved)
        return importlib.machinery.ModuleSpec(name, self, is_package=package)

    def create_module(self, spec):
        new = self.moved[spec.name]
        warnings.warn(f"{spec.name} is now {new}", DeprecationWarning, stacklevel=2)
        module = importlib.import_module(new)
        self._specs[spec.name] = module.__spec__
        return module

    def exec_module(self, module):
        # the import system set the module's __spec__ to the old name's: give it back its own
        module.__spec__ = self._specs.pop(module.__spec__.name)


def alias_modules(moved: dict[str, str]) -> None:
    """Import each old module name (key) as its new module (value) from now on.

    The finder goes first on ``sys.meta_path``: the path finder would otherwise load a second
    copy of ``old.package.module`` from the new package's folder.
    """
    if not any(isinstance(f, _MovedModules) and f.moved is moved for f in sys.meta_path):
        sys.meta_path.insert(0, _MovedModules(moved))


def renamed_attributes(module: str, renamed: dict[str, str]) -> Callable[[str], object]:
    """A module ``__getattr__`` (PEP 562) that answers each old name with the new object.

    ``renamed`` maps an old name to the new name in the same module, or to ``"pkg.mod:name"``
    where the object moved to another module.
    """

    def __getattr__(name: str):
        try:
            target = renamed[name]
        except KeyError:
            raise AttributeError(f"module {module!r} has no attribute {name!r}") from None
        where, _, new = target.rpartition(":")
        where = where or module
        warnings.warn(f"{module}.{name} is now {where}.{new}", DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(where), new)

    return __getattr__
