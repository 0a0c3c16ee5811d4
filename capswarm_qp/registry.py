"""One registry for every kind of plug-in: solvers, formulations, obstacle shapes, plants,
secondary fields and limits (:class:`Registry`).

A registry maps names to classes. Its entries come from

- the package's modules, by the class decorator :meth:`Registry.register` or by
  :meth:`Registry.add`;
- lazy entries ``"module:Class"``, imported on first use (the crazyflow plant, whose
  import starts jax);
- the ``importlib.metadata`` entry points of the registry's group, read on first use, so
  that another installed package adds one without editing this one. In its
  ``pyproject.toml``::

      [project.entry-points."capswarm_qp.plants"]
      my_plant = "my_package.plant:MyPlant"

  The groups: ``capswarm_qp.solvers``, ``.formulations``, ``.shapes``, ``.plants``,
  ``.fields`` and ``.limits``. The entry point's name is the registry name, and the class
  must carry it (its ``name``, or ``type_name`` for a shape).

A test adds one for a block with ``with REGISTRY.registered(cls): ...``. A name taken by
another class is an error, never a silent replacement; an entry point whose name the
package already has is left out with a :class:`~capswarm_qp.errors.CapswarmWarning`.
Entries added at run time (``add``, ``registered``) live in their process only: Dask
workers and other processes see the package's own entries and the entry points.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from importlib import metadata
from typing import Any, Generic, TypeVar

from .errors import CapswarmError, CapswarmWarning

T = TypeVar("T")


class Registry(Mapping[str, T], Generic[T]):
    """Names to classes (module docstring); a read-only :class:`~collections.abc.Mapping`.

    Args:
        kind: What the entries are, for messages ("plant").
        group: The entry-point group (``"capswarm_qp.plants"``).
        key: The class attribute that holds its name (``"name"``; ``"type_name"``).
        order: A class attribute that orders the iteration (ascending; ties by
            registration), or None: in the order of registration.
    """

    def __init__(self, kind: str, group: str, key: str = "name",
                 order: str | None = None) -> None:
        self.kind, self.group, self.key, self.order = kind, group, key, order
        self._entries: dict[str, T | str] = {}
        self._plugins_read = False
        self._plugins: set[str] = set()  # the names the entry points gave

    # -- registration ------------------------------------------------------------------
    def add(self, name: str, entry: T | str) -> None:
        """Register ``entry`` (a class, or ``"module:Class"`` to import on first use) as
        ``name``.

        Raises:
            CapswarmError: ``name`` is taken by another entry.
        """
        current = self._entries.get(name)
        if isinstance(current, str) and not isinstance(entry, str) and current == (
                f"{getattr(entry, '__module__', '')}:{getattr(entry, '__qualname__', '')}"):
            current = None  # the lazy entry's own class, registered by its module
        if current is not None and current is not entry and current != entry:
            raise CapswarmError(f"{self.kind} {name!r} registered twice ({self._describe(current)} "
                                f"and {self._describe(entry)})")
        self._entries[name] = entry

    def register(self, cls: Any) -> Any:
        """Class decorator: register ``cls`` under its own name (``key``)."""
        self.add(str(getattr(cls, self.key)), cls)
        return cls

    def remove(self, name: str) -> None:
        """Unregister ``name``.

        Raises:
            CapswarmError: no such entry.
        """
        self._read_plugins()
        if name not in self._entries:
            raise CapswarmError(f"no {self.kind} {name!r} to remove")
        del self._entries[name]

    @contextmanager
    def registered(self, cls: Any, name: str | None = None) -> Iterator[Any]:
        """Register ``cls`` (as ``name``, default its own) for the ``with`` block."""
        key = str(getattr(cls, self.key)) if name is None else name
        self._read_plugins()
        before = self._entries.get(key)
        self.add(key, cls)
        try:
            yield cls
        finally:
            if before is None:
                self._entries.pop(key, None)
            else:  # it was registered already (the same class): it stays
                self._entries[key] = before

    # -- look-up -----------------------------------------------------------------------
    def names(self) -> tuple[str, ...]:
        """Every registered name, without importing a lazy entry (registration order)."""
        self._read_plugins()
        return tuple(self._entries)

    def __contains__(self, name: object) -> bool:
        self._read_plugins()
        return name in self._entries

    def __getitem__(self, name: str) -> T:
        self._read_plugins()
        entry = self._entries[name]  # KeyError, as a Mapping raises
        if isinstance(entry, str):
            entry = self._load(name, entry)
            self._entries[name] = entry
        return entry

    def __iter__(self) -> Iterator[str]:
        names = list(self.names())
        if self.order is not None:
            order = self.order
            names.sort(key=lambda n: getattr(self[n], order))
        return iter(names)

    def __len__(self) -> int:
        return len(self.names())

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self.names())})"

    # -- helpers -----------------------------------------------------------------------
    def _load(self, name: str, target: str) -> T:
        module, _, attr = target.partition(":")
        try:
            loaded: Any = importlib.import_module(module)
            for part in attr.split("."):
                loaded = getattr(loaded, part)
        except (ImportError, AttributeError) as exc:
            raise CapswarmError(f"{self.kind} {name!r} cannot be loaded from {target!r}: "
                                f"{exc}") from exc
        own = getattr(loaded, self.key, None)
        if own != name:
            raise CapswarmError(f"{self.kind} {name!r} loads {target!r}, whose {self.key} is "
                                f"{own!r}: the names must agree")
        out: T = loaded
        return out

    def refresh(self) -> None:
        """Read the entry points again on next use (after a package was installed or
        removed in this process); the names they gave before are dropped."""
        for name in self._plugins:
            self._entries.pop(name, None)
        self._plugins.clear()
        self._plugins_read = False

    def _read_plugins(self) -> None:
        """Add the group's entry points (once; an installed package's own names only)."""
        if self._plugins_read:
            return
        for ep in metadata.entry_points(group=self.group):
            if ep.name in self._plugins:  # a distribution seen twice on the path
                continue
            current = self._entries.get(ep.name)
            if current is not None and current != ep.value:
                dist = getattr(ep.dist, "name", "?")
                warnings.warn(f"entry point {ep.name!r} = {ep.value!r} of {dist} "
                              f"({self.group}) is left out: capswarm_qp has a {self.kind} "
                              f"of that name ({self._describe(current)})", CapswarmWarning,
                              stacklevel=3)
                continue
            self._entries[ep.name] = ep.value
            self._plugins.add(ep.name)
        self._plugins_read = True

    @staticmethod
    def _describe(entry: object) -> str:
        if isinstance(entry, str):
            return entry
        return f"{getattr(entry, '__module__', '?')}.{getattr(entry, '__qualname__', entry)}"


def _with_builtins(registry: Registry[Any], builtins: dict[str, str]) -> Registry[Any]:
    for name, target in builtins.items():
        registry.add(name, target)
    return registry


#: Plants by name (``[dynamics] model``, ``--plant``; entry points:
#: ``capswarm_qp.plants``). The built-in ones are lazy entries here, so that the settings
#: know their names without importing the simulator; ``sim/plants`` registers the classes.
PLANTS: Registry[Any] = _with_builtins(Registry("plant", "capswarm_qp.plants"), {
    "single_integrator": "capswarm_qp.sim.plants.single_integrator:SingleIntegrator",
    "first_order": "capswarm_qp.sim.plants.first_order:FirstOrder",
    "double_integrator": "capswarm_qp.sim.plants.double_integrator:DoubleIntegrator",
    # the crazyflow quadrotor simulator (the 'quadrotor' extra)
    "crazyflow": "capswarm_qp.sim.plants.crazyflow_:CrazyflowPlant",
})

#: QP formulations by name (``--formulation``; entry points:
#: ``capswarm_qp.formulations``), built-in ones lazy as for :data:`PLANTS`.
FORMULATIONS: Registry[Any] = _with_builtins(
    Registry("formulation", "capswarm_qp.formulations"), {
        "strict": "capswarm_qp.backends.qp.formulations.strict:Strict",
        "weighted": "capswarm_qp.backends.qp.formulations.weighted:Weighted",
    })
