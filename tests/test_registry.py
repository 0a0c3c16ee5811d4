"""The one registry of every plug-in kind (capswarm_qp/registry.py): names, order,
duplicates, lazy entries, a block's registration, and a toy plant and a toy solver that a
second package adds through entry points, named in a scenario file and on a Controller."""

from __future__ import annotations

import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from cases import VALID

import capswarm_qp as cq
from capswarm_qp.backends.qp.solvers import SOLVERS, available_solvers
from capswarm_qp.registry import Registry
from capswarm_qp.sim.plants import PLANTS, plant_names
from capswarm_qp.testing import make_doc


class _A:
    name: ClassVar[str] = "a"
    order: ClassVar[int] = 20


class _B:
    name: ClassVar[str] = "b"
    order: ClassVar[int] = 10


class _OtherA:
    name: ClassVar[str] = "a"
    order: ClassVar[int] = 0


def test_names_order_and_mapping() -> None:
    reg: Registry[type] = Registry("toy", "capswarm_qp.test-none", order="order")
    reg.register(_A)
    reg.register(_B)
    reg.register(_A)  # the same class again: no change
    assert reg.names() == ("a", "b") and list(reg) == ["b", "a"]  # by order
    assert reg["a"] is _A and "b" in reg and "c" not in reg and len(reg) == 2
    assert dict(reg.items()) == {"b": _B, "a": _A} and reg.get("c") is None
    with pytest.raises(cq.CapswarmError, match=r"toy 'a' registered twice .*_A and .*_OtherA"):
        reg.register(_OtherA)
    with reg.registered(_OtherA, name="c"):
        assert list(reg) == ["c", "b", "a"]
    assert "c" not in reg
    reg.remove("a")
    assert reg.names() == ("b",)
    with pytest.raises(cq.CapswarmError, match="no toy 'a' to remove"):
        reg.remove("a")


def test_lazy_entries(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "lazy_toys.py").write_text(textwrap.dedent("""
        class Toy:
            name = "toy"
        class Misnamed:
            name = "other"
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    reg: Registry[type] = Registry("toy", "capswarm_qp.test-none")
    reg.add("toy", "lazy_toys:Toy")
    reg.add("misnamed", "lazy_toys:Misnamed")
    reg.add("missing", "no_such_module_here:Toy")
    assert reg.names() == ("toy", "misnamed", "missing")  # nothing imported yet
    assert reg["toy"].__module__ == "lazy_toys"
    with pytest.raises(cq.CapswarmError, match="whose name is 'other': the names must agree"):
        reg["misnamed"]
    with pytest.raises(cq.CapswarmError,
                       match="toy 'missing' cannot be loaded from 'no_such_module_here:Toy'"):
        reg["missing"]
    # the module's own registration of the class a lazy entry names is no conflict
    import lazy_toys  # type: ignore[import-not-found]

    reg.add("toy", lazy_toys.Toy)


PLUGIN = '''
import numpy as np
from capswarm_qp.backends.qp.solvers.clarabel_ import ClarabelAdapter
from capswarm_qp.sim.plants.base import Plant

WIND = np.array([0.1, 0.0, 0.0])


class WindPlant(Plant):
    """The ideal plant in a steady wind: p+ = p + dt (u + w)."""
    name = "toy_wind"
    model_kind = "single_integrator"

    def step(self, command):
        self.positions = self.positions + self.dt * (command + WIND)
        self.velocities = command + WIND


class ToyClarabel(ClarabelAdapter):
    name = "toy-clarabel"
'''


@pytest.fixture
def plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """A second package, ``toy_plugin``, installed on the path with its entry points."""
    (tmp_path / "toy_plugin.py").write_text(PLUGIN)
    info = tmp_path / "toy_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[capswarm_qp.plants]\ntoy_wind = toy_plugin:WindPlant\n\n"
        "[capswarm_qp.solvers]\ntoy-clarabel = toy_plugin:ToyClarabel\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    PLANTS.refresh()
    SOLVERS.refresh()
    try:
        yield
    finally:
        monkeypatch.undo()  # the path without the package, then read again
        PLANTS.refresh()
        SOLVERS.refresh()
        assert "toy_wind" not in PLANTS and "toy-clarabel" not in SOLVERS


def test_a_second_package_adds_a_plant_and_a_solver(plugin: None, tmp_path: Path) -> None:
    assert "toy_wind" in plant_names() and "toy-clarabel" in available_solvers()
    path = tmp_path / "windy.toml"
    path.write_text(VALID + '[dynamics]\nmodel = "toy_wind"\n')  # named in a scenario file
    sc = cq.load_scenario(path)
    res = cq.simulate(sc, "pinv")
    assert res.meta["plant"] == "toy_wind"
    # the plugin's dynamics flew the commands: each step moved dt (u + w)
    np.testing.assert_allclose(np.diff(res.positions, axis=0),
                               sc.dt * (res.velocities + [0.1, 0.0, 0.0]), atol=1e-12)
    prob = cq.build_step(sc, sc.initial_positions, 0.0)
    toy = cq.Controller(sc, "qp", solver="toy-clarabel", closed_form_shortcut=False).solve(prob)
    ref = cq.Controller(sc, "qp", solver="clarabel", closed_form_shortcut=False).solve(prob)
    assert toy.solver == "toy-clarabel"
    np.testing.assert_allclose(toy.qdot, ref.qdot, atol=1e-12)


def test_an_unknown_plant_in_a_file_names_the_key(tmp_path: Path) -> None:
    P = np.array([[0.0, 0.0, 1.0]])
    doc = make_doc(P, np.array([[1.0, 1.5, 1.0]]), 0.5)
    doc["dynamics"] = {"model": "toy_wind"}
    with pytest.raises(cq.ScenarioError, match=r"dynamics.model.*'toy_wind'.*crazyflow"):
        cq.scenario_from_dict(doc)


def test_a_block_registration_of_a_registered_class_keeps_it() -> None:
    from capswarm_qp.step.fields import FIELDS

    first = FIELDS[next(iter(FIELDS))]
    names = list(FIELDS)
    with FIELDS.registered(first):
        assert list(FIELDS) == names
    assert list(FIELDS) == names  # still registered after the block


def test_an_entry_point_that_takes_a_package_name_is_left_out(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    info = tmp_path / "rogue-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: rogue\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[capswarm_qp.plants]\nsingle_integrator = rogue:Fake\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    PLANTS.refresh()
    try:
        with pytest.warns(cq.CapswarmWarning, match=r"'single_integrator' = 'rogue:Fake' "
                          r"of rogue .* is left out"):
            names = plant_names()
        assert PLANTS["single_integrator"].__module__ == (
            "capswarm_qp.sim.plants.single_integrator")
        assert names.count("single_integrator") == 1
    finally:
        monkeypatch.undo()
        PLANTS.refresh()
