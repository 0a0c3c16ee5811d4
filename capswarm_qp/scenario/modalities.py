"""Capability modalities in scenario files: ``[[modalities]]``, ``units[i].capabilities``
and per-modality ``objectives[j].desired`` (schema: ``scenarios/README.md``, section
"Several modalities"; model: :mod:`capswarm_qp.model.modalities`).

A file without ``[[modalities]]`` has one implicit modality carried by every unit with
the per-unit G, A, k and the scenario-wide M of today's schema; :class:`ModalityReader`
then reads ``desired`` exactly as before and the record's ``modalities`` is None.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..document import DocumentReader, clean_key, join
from ..model.modalities import ModalityModel
from ..settings import CapabilitySettings, SettingError, check_value, kind_name
from .profile import DesiredProfile, read_profile

#: Keys of a ``[[modalities]]`` entry.
_MODALITY_KEYS = {"name", "G", "A", "k", "M"}
#: Keys of a unit's ``capabilities.<name>`` table (per-unit overrides).
_OVERRIDE_KEYS = ("G", "A", "k")


@dataclass(frozen=True)
class Modality:
    """One declared modality and the defaults of its capability function (eq. 1, 2).

    Attributes:
        name: Name, as used in ``units[i].capabilities`` and ``objectives[j].desired``.
        G / A / k: Defaults of the per-unit values [capability units], [1/m], [m].
        M: Exponent of the near branch for this modality [-].
    """

    name: str
    G: float
    A: float
    k: float
    M: float

    def to_table(self) -> dict[str, Any]:
        return {"name": self.name, "G": self.G, "A": self.A, "k": self.k, "M": self.M}


@dataclass(frozen=True, eq=False)
class Modalities:
    """The declared modalities of a scenario, who carries which, and the asked pairs.

    Attributes:
        kinds: The ``[[modalities]]`` entries in file order (K of them).
        model: Per-(modality, unit) parameters and the task pairs (numeric model).
    """

    kinds: tuple[Modality, ...]
    model: ModalityModel

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(kind.name for kind in self.kinds)

    def unit_table(self, i: int) -> dict[str, dict[str, float]]:
        """``units[i].capabilities`` as a document: every carried modality's values."""
        mdl = self.model
        return {kind.name: {"G": float(mdl.G[mu, i]), "A": float(mdl.A[mu, i]),
                            "k": float(mdl.k[mu, i])}
                for mu, kind in enumerate(self.kinds) if mdl.carries[mu, i]}

    def desired_table(self, j: int, profiles: tuple[DesiredProfile, ...] | list[Any]
                      ) -> dict[str, Any]:
        """``objectives[j].desired`` as a document from one profile (or document value)
        per task pair."""
        mdl = self.model
        return {self.kinds[int(mu)].name: _document(profiles[p])
                for p, (jj, mu) in enumerate(zip(mdl.pair_objective, mdl.pair_modality,
                                                 strict=True)) if jj == j}


def _document(value: Any) -> Any:
    return value.to_document() if isinstance(value, DesiredProfile) else value


class ModalityReader:
    """Reads the modality parts of a scenario document, in the loader's order: the
    ``[[modalities]]`` table (at construction), the units, then each objective's
    ``desired``.

    Args:
        r: The document reader (file and key paths in errors).
        doc: The scenario document.
        cap: The file's ``[capability]`` settings: the defaults of every modality.
    """

    def __init__(self, r: DocumentReader, doc: dict[str, Any], cap: CapabilitySettings
                 ) -> None:
        self.r = r
        self.kinds: tuple[Modality, ...] | None = None
        self._carries: NDArray[np.bool_] = np.zeros((0, 0), dtype=bool)
        self._G = self._A = self._k = np.zeros((0, 0))
        self._pairs: list[tuple[int, int]] = []
        if "modalities" not in doc:
            return
        entries = r.array_of_tables(doc, "modalities")
        if not entries:
            raise r.fail("modalities", "at least one [[modalities]] entry is required "
                                       "(or leave the table out: one implicit modality)")
        kinds: list[Modality] = []
        for i, e in enumerate(entries):
            p = f"modalities[{i}]"
            r.keys(e, _MODALITY_KEYS, p)
            name = r.string(e, "name", p)
            if not name or not name.isprintable():
                raise r.fail(join(p, "name"), f"expected a non-empty printable name, got "
                                              f"{name!r}")
            seen = [kind.name for kind in kinds]
            if name in seen:
                raise r.fail(join(p, "name"), f"duplicate modality {name!r} (also "
                                              f"modalities[{seen.index(name)}])")
            values = {key: value for key, value in e.items() if key != "name"}
            try:
                s = CapabilitySettings.from_values({**cap.as_dict(), **values},
                                                   prefix=f"{p}.")
            except SettingError as exc:
                raise r.fail(exc.key, exc.message) from None
            kinds.append(Modality(name, s.G, s.A, s.k, s.M))
        self.kinds = tuple(kinds)

    def read_units(self, units: list[dict[str, Any]]) -> None:
        """Each unit's ``capabilities`` table (refused without ``[[modalities]]``; a unit
        without it carries no modality)."""
        r, kinds = self.r, self.kinds
        if kinds is None:
            for i, u in enumerate(units):
                if "capabilities" in u:
                    raise r.fail(f"units[{i}].capabilities", "needs a [[modalities]] table "
                                 "declaring the modality names")
            return
        K, n = len(kinds), len(units)
        self._carries = np.zeros((K, n), dtype=bool)
        # non-carriers keep the modality's defaults (finite; masked out by the model)
        self._G, self._A, self._k = (
            np.repeat(np.array([getattr(kind, key) for kind in kinds])[:, None], n, axis=1)
            for key in _OVERRIDE_KEYS)
        specs = {key: (spec, kind) for key, spec, kind, _ in CapabilitySettings.declarations()
                 if key in _OVERRIDE_KEYS}
        index = {kind.name: mu for mu, kind in enumerate(kinds)}
        for i, u in enumerate(units):
            p = f"units[{i}]"
            for key in _OVERRIDE_KEYS:
                if key in u:
                    raise r.fail(join(p, key), f"with [[modalities]] a unit's {key} is given "
                                 f"per modality: {p}.capabilities.<name>.{key}")
            caps = r.table(u, "capabilities", join(p, "capabilities"))
            for name, over in caps.items():
                path = f"{p}.capabilities.{clean_key(name)}"
                if name not in index:
                    raise r.fail(path, f"unknown modality (declared: {', '.join(index)})")
                if not isinstance(over, dict):
                    raise r.fail(path, f"expected a table of overrides of G, A, k ({{}} for "
                                       f"the modality's defaults), got {kind_name(over)}")
                r.keys(over, set(_OVERRIDE_KEYS), path)
                mu = index[name]
                self._carries[mu, i] = True
                for key, value in over.items():
                    spec, typ = specs[key]
                    try:
                        checked = float(check_value(spec, typ, value, join(path, key)))
                    except SettingError as exc:
                        raise r.fail(exc.key, exc.message) from None
                    {"G": self._G, "A": self._A, "k": self._k}[key][mu, i] = checked

    def read_desired(self, o: dict[str, Any], path: str, j: int) -> list[DesiredProfile]:
        """The profiles asked by objective ``j`` (table ``o`` at key ``path``), one per
        asked modality in declaration order; records the task pairs."""
        r, kinds = self.r, self.kinds
        full = f"{path}.desired"
        if "desired" not in o:
            raise r.fail(full, "missing required key")
        value = o["desired"]
        if kinds is None:
            if isinstance(value, dict):
                raise r.fail(full, "a table keyed by modality needs a [[modalities]] table "
                                   "declaring the modality names")
            self._pairs.append((j, 0))
            return [read_profile(r, value, full)]
        if not isinstance(value, dict):
            if len(kinds) > 1:
                raise r.fail(full, f"a single value is ambiguous with {len(kinds)} "
                             f"modalities ({', '.join(k.name for k in kinds)}): give a table "
                             f"keyed by modality, e.g. {{ {kinds[0].name} = 1.0 }}")
            value = {kinds[0].name: value}
        if not value:
            raise r.fail(full, "asks for no modality (give at least one, e.g. "
                               f"{{ {kinds[0].name} = 1.0 }})")
        index = {kind.name: mu for mu, kind in enumerate(kinds)}
        for name in value:
            if name not in index:
                raise r.fail(f"{full}.{clean_key(name)}", f"unknown modality (declared: "
                                                          f"{', '.join(index)})")
        asked = sorted(index[name] for name in value)
        self._pairs += [(j, mu) for mu in asked]
        return [read_profile(r, value[kinds[mu].name], f"{full}.{kinds[mu].name}")
                for mu in asked]

    def record(self) -> Modalities | None:
        """The :class:`Modalities` of the document (None without ``[[modalities]]``)."""
        if self.kinds is None:
            return None
        pairs = np.array(self._pairs, dtype=np.intp).reshape(-1, 2)
        model = ModalityModel(
            G=self._G, A=self._A, k=self._k, M=np.array([kind.M for kind in self.kinds]),
            carries=self._carries, pair_objective=pairs[:, 0].copy(),
            pair_modality=pairs[:, 1].copy())
        return Modalities(self.kinds, model)
