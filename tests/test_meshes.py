"""Mesh obstacles (issue 12): a box written as OBJ, STL, PLY and GLB against the closed-form
box, the shipped site mesh against python-fcl and an independent inside test, segment
tests, the broad phase, and one-line errors for bad files."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from cases import VALID

import capswarm_qp as cq
from capswarm_qp.testing import make_doc

SITE = Path(__file__).resolve().parent.parent / "scenarios" / "meshes" / "site.ply"


def with_obstacles(tables: list[dict[str, Any]], base: Path | None = None) -> cq.Scenario:
    doc = make_doc(np.array([[50.0, 50.0, 50.0]]), np.array([[60.0, 60.0, 60.0]]), 0.5,
                   obstacles=tables)
    from capswarm_qp.scenario.loader import scenario_from_dict

    return scenario_from_dict(doc, source=str(base / "x.toml") if base else "<memory>",
                              base_dir=base)


@pytest.mark.parametrize("ext", ["obj", "stl", "ply", "glb"])
def test_a_box_mesh_is_the_closed_form_box(tmp_path: Path, rng: np.random.Generator,
                                           ext: str) -> None:
    trimesh.creation.box(extents=[2.0, 1.0, 3.0]).export(str(tmp_path / f"b.{ext}"))
    pose = {"yaw": 30.0, "translation": [1.0, -0.5, 1.5]}
    sc = with_obstacles([{"type": "mesh", "file": f"b.{ext}", "scale": [1.0, 2.0, 1.0],
                          **pose},
                         {"type": "box", "center": [1.0, -0.5, 1.5], "size": [2.0, 2.0, 3.0],
                          "yaw": 30.0}], tmp_path)
    P = rng.uniform(-2, 4, (600, 3))
    d, n = sc.obstacles.surface_distance(P)
    away = np.abs(d[:, 1]) > 1e-6
    np.testing.assert_allclose(d[away, 0], d[away, 1], atol=1e-9)
    # normals agree except inside on the box's medial planes (equidistant faces)
    inside_ties = (d[:, 1] < 0)
    ok = away & ~inside_ties
    np.testing.assert_allclose(n[ok, 0], n[ok, 1], atol=1e-6)
    assert (d[:, 1] < 0).sum() > 10
    np.testing.assert_array_equal((d[:, 0] < 0)[away], (d[:, 1] < 0)[away])
    a, b = rng.uniform(-3, 5, (300, 3)), rng.uniform(-3, 5, (300, 3))
    blocked = sc.obstacles.blocks_segment(a, b)
    np.testing.assert_array_equal(blocked[:, 0], blocked[:, 1])
    assert blocked[:, 1].sum() > 30


def winding_number(tri: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Generalised winding number of closed triangle meshes at points (solid angles,
    Van Oosterom and Strackee): ~1 inside, ~0 outside."""
    a = tri[None, :, 0] - P[:, None]
    b = tri[None, :, 1] - P[:, None]
    c = tri[None, :, 2] - P[:, None]
    la, lb, lc = (np.linalg.norm(v, axis=2) for v in (a, b, c))
    num = np.einsum("pfa,pfa->pf", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("pfa,pfa->pf", a, b) * lc
           + np.einsum("pfa,pfa->pf", b, c) * la + np.einsum("pfa,pfa->pf", c, a) * lb)
    return np.arctan2(num, den).sum(axis=1) / (2 * np.pi)


def closest_on_triangles(tri: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Distance from points to the nearest of the triangles, brute force over all of them
    (Ericson, Real-Time Collision Detection 5.1.5, vectorised)."""
    A, B, C = (tri[None, :, k] for k in range(3))
    p = P[:, None]
    ab, ac, ap = B - A, C - A, p - A
    d1, d2 = np.einsum("pfa,pfa->pf", ab, ap), np.einsum("pfa,pfa->pf", ac, ap)
    bp, cp = p - B, p - C
    d3, d4 = np.einsum("pfa,pfa->pf", ab, bp), np.einsum("pfa,pfa->pf", ac, bp)
    d5, d6 = np.einsum("pfa,pfa->pf", ab, cp), np.einsum("pfa,pfa->pf", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(invalid="ignore", divide="ignore"):
        den = va + vb + vc
        v, w = vb / den, vc / den
        face = A + v[..., None] * ab + w[..., None] * ac
        t_ab = np.clip(d1 / (d1 - d3), 0, 1)
        t_ac = np.clip(d2 / (d2 - d6), 0, 1)
        t_bc = np.clip((d4 - d3) / ((d4 - d3) + (d5 - d6)), 0, 1)
    cands = [face, A + t_ab[..., None] * ab, A + t_ac[..., None] * ac,
             B + t_bc[..., None] * (C - B)]
    inside = (va >= 0) & (vb >= 0) & (vc >= 0)
    dist = [np.linalg.norm(q - p, axis=2) for q in cands]
    best = np.where(inside, dist[0], np.minimum.reduce([np.nan_to_num(x, nan=np.inf)
                                                       for x in dist[1:]]))
    return best.min(axis=1)


def test_the_site_mesh_against_fcl_and_an_independent_inside_test(
        rng: np.random.Generator) -> None:
    import fcl

    sc = with_obstacles([{"type": "mesh", "file": str(SITE), "translation": [0, 0, 0]}])
    (mesh_set,) = sc.obstacles.groups
    mesh = mesh_set.meshes[0]
    assert len(mesh.faces) == 5120
    P = rng.uniform([-4, -3, -0.5], [4, 3, 4.5], (300, 3))
    d, n = sc.obstacles.surface_distance(P)
    # inside: the winding number (solid angles: independent of the ray parity)
    inside_ref = winding_number(mesh.tri, P) > 0.5
    np.testing.assert_array_equal(d[:, 0] < 0, inside_ref)
    assert 30 < inside_ref.sum() < 270
    # distances: brute force over every triangle (independent of python-fcl's BVH)
    np.testing.assert_allclose(np.abs(d[:, 0]), closest_on_triangles(mesh.tri, P), atol=1e-9)
    # normals: the gradient of the distance, by central differences
    out = d[:, 0] > 1e-3
    h = 1e-6
    grad = np.stack([(sc.obstacles.surface_distance(P[out] + h * e)[0][:, 0]
                      - sc.obstacles.surface_distance(P[out] - h * e)[0][:, 0]) / (2 * h)
                     for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(n[out, 0], grad, atol=1e-6)
    assert isinstance(sc.obstacles.fcl_objects()[0], fcl.CollisionObject)


def test_the_broad_phase_only_queries_near_points(monkeypatch: pytest.MonkeyPatch,
                                                  rng: np.random.Generator) -> None:
    sc = with_obstacles([{"type": "mesh", "file": str(SITE)}])
    mesh = sc.obstacles.groups[0].meshes[0]
    asked: list[int] = []
    exact = type(mesh).exact
    monkeypatch.setattr(type(mesh), "exact",
                        lambda self, p: (asked.append(len(p)), exact(self, p))[1])
    P = rng.uniform(-30, 30, (500, 3))
    d, _ = sc.obstacles.surface_distance(P, within=1.5)
    d_all, _ = sc.obstacles.surface_distance(P)
    near = d_all[:, 0] < 1.5
    np.testing.assert_array_equal(d[near], d_all[near])  # exact where it matters
    assert np.all(d[~near, 0] >= 1.5 - 1e-12) and np.all(d <= d_all + 1e-12)
    assert asked[0] < 60 and asked[1] == 500  # the broad phase skipped most points
    # beyond the range, the bounding box's own distance and normal (closed form by clamping)
    box = np.clip(P, mesh.lo, mesh.hi)
    gap = np.linalg.norm(P - box, axis=1)
    far = gap >= 1.5
    assert far.sum() > 300
    np.testing.assert_allclose(d[far, 0], gap[far], rtol=1e-12)
    _, n = sc.obstacles.surface_distance(P, within=1.5)
    np.testing.assert_allclose(n[far, 0], (P - box)[far] / gap[far, None], atol=1e-12)


def test_a_mesh_without_near_points_does_not_end_the_query(tmp_path: Path) -> None:
    """The first mesh of a group has no point in range: the next one is still queried
    exactly (a point inside it is at a negative distance, not its box's zero)."""
    trimesh.creation.box(extents=[2.0, 2.0, 2.0]).export(str(tmp_path / "b.stl"))
    sc = with_obstacles([{"type": "mesh", "file": "b.stl", "translation": [20.0, 0.0, 2.0]},
                         {"type": "mesh", "file": "b.stl", "translation": [0.0, 0.0, 2.0]}],
                        tmp_path)
    d, n = sc.obstacles.surface_distance(np.array([[0.0, 0.0, 2.5], [19.0, 0.0, 6.0]]),
                                         within=1.5)
    np.testing.assert_allclose(d, [[19.0, -0.5], [3.0, np.hypot(18.0, 3.0)]], atol=1e-9)
    np.testing.assert_allclose(n[0, 1], [0.0, 0.0, 1.0], atol=1e-9)


def test_mesh_line_of_sight_matches_sampling(rng: np.random.Generator) -> None:
    sc = with_obstacles([{"type": "mesh", "file": str(SITE)}])
    a = rng.uniform([-6, -5, 0], [6, 5, 4], (150, 3))
    b = rng.uniform([-6, -5, 0], [6, 5, 4], (150, 3))
    blocked = sc.obstacles.blocks_segment(a, b)[:, 0]
    t = np.linspace(0, 1, 801)
    pts = a[:, None] + t[None, :, None] * (b - a)[:, None]
    d = sc.obstacles.surface_distance(pts.reshape(-1, 3))[0].reshape(150, -1).min(axis=1)
    clear = np.abs(d) > 0.02
    np.testing.assert_array_equal(blocked[clear], (d < 0)[clear])
    assert blocked.sum() > 20
    grown = sc.obstacles.blocks_segment(a, b, 0.3)[:, 0]
    assert np.all(grown >= blocked) and grown.sum() > blocked.sum()


def test_bad_mesh_files_give_one_line_errors(tmp_path: Path) -> None:
    (tmp_path / "junk.stl").write_bytes(b"\x00\x01garbage" * 10)
    (tmp_path / "empty.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    cases = [
        ({"file": "missing.stl"}, r"obstacles\[0\]\.file: mesh file not found"),
        ({"file": "junk.stl"}, r"obstacles\[0\]\.file: "),
        ({"file": "empty.obj"}, r"obstacles\[0\]\.file: .*no triangles"),
        ({"file": "nan.obj"}, r"obstacles\[0\]\.file: .*NaN or infinite"),
        ({"file": "flat.obj"}, r"obstacles\[0\]\.file: .*degenerate"),
        ({"file": str(SITE), "scale": -1}, r"obstacles\[0\]\.scale: must be > 0"),
        ({"file": str(SITE), "scale": [1, 0, 1]}, r"obstacles\[0\]\.scale: must be > 0"),
        ({"file": str(SITE), "translation": [1, 2]}, r"obstacles\[0\]\.translation"),
        ({"file": str(SITE), "quaternion": [2, 0, 0, 0]}, r"obstacles\[0\]\.quaternion"),
        ({"file": str(SITE), "size": 3}, r"obstacles\[0\]\.size: unknown key"),
        ({"file": 3}, r"obstacles\[0\]\.file: expected a string"),
    ]
    for extra, message in cases:
        with pytest.raises(cq.ScenarioError, match=message) as info:
            with_obstacles([{"type": "mesh", **extra}], tmp_path)
        assert "\n" not in str(info.value), extra


def test_a_mesh_scenario_round_trips(tmp_path: Path) -> None:
    sc = with_obstacles([{"type": "mesh", "file": str(SITE), "scale": 0.5, "yaw": 10.0}])
    again = cq.scenario_from_dict(sc.to_dict())
    assert again == sc
    P = np.random.default_rng(1).uniform(-4, 4, (50, 3))
    np.testing.assert_array_equal(again.obstacles.surface_distance(P)[0],
                                  sc.obstacles.surface_distance(P)[0])


def l_prism(height: float = 1.5) -> trimesh.Trimesh:
    """A concave closed mesh by hand: the L-shaped prism over [0,1]x[0,2] u [0,2]x[0,1],
    its caps fanned from the corner (0, 0) (diagonals through the reflex corner)."""
    ring = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)
    k = len(ring)
    verts = np.vstack([np.c_[ring, np.zeros(k)], np.c_[ring, np.full(k, height)]])
    faces = [[0, a + 1, a] for a in range(1, k - 1)]  # bottom, facing down
    faces += [[k, k + a, k + a + 1] for a in range(1, k - 1)]  # top, facing up
    for a in range(k):
        b = (a + 1) % k
        faces += [[a, b, k + b], [a, k + b, k + a]]  # walls, facing out (ring is CCW)
    return trimesh.Trimesh(verts, np.array(faces), process=False)


def _grid(lo: float, hi: float, step: float) -> np.ndarray:
    g = np.arange(lo, hi + 1e-9, step)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


def test_the_mesh_inside_test_is_exact_where_rays_meet_shared_edges_and_vertices(
        tmp_path: Path) -> None:
    """Points whose vertical ray passes through a face diagonal, an edge shared by two
    triangles or a vertex get the right sign, against closed forms (issue 24: the ray
    parity with strict edge tests gave +1 m at the centre of a 2 m box mesh)."""
    cases: list[tuple[trimesh.Trimesh, np.ndarray, np.ndarray, np.ndarray]] = []
    box = trimesh.creation.box(extents=[2.0, 2.0, 2.0])
    P = _grid(-1.5, 1.5, 0.125)  # every vertex, edge and diagonal coordinate of the box
    a = np.abs(P)
    cases.append((box, P, np.all(a < 1, axis=1), np.any(a > 1, axis=1)))
    ico = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    tri = np.asarray(ico.vertices)[np.asarray(ico.faces)]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    edges = np.asarray(ico.vertices)[np.asarray(ico.edges_unique)].mean(axis=1)
    over = np.vstack([np.asarray(ico.vertices), edges])[:, :2]  # rays through both
    z = np.linspace(-1.2, 1.2, 25)
    Q = np.vstack([_grid(-1.25, 1.25, 0.25),
                   np.c_[np.repeat(0.9 * over, z.size, axis=0), np.tile(z, len(over))]])
    side = np.einsum("fa,pfa->pf", normal, Q[:, None] - tri[None, :, 0])  # convex: planes
    cases.append((ico, Q, np.all(side < -1e-9, axis=1), np.any(side > 1e-9, axis=1)))
    ell = l_prism()
    R = _grid(-0.5, 2.5, 0.125)
    x, y, zz = R.T
    arm = ((x > 0) & (x < 1) & (y > 0) & (y < 2)) | ((x > 0) & (x < 2) & (y > 0) & (y < 1))
    closed = (((x >= 0) & (x <= 1) & (y >= 0) & (y <= 2))
              | ((x >= 0) & (x <= 2) & (y >= 0) & (y <= 1)))
    cases.append((ell, R, arm & (zz > 0) & (zz < 1.5),
                  ~closed | (zz < 0) | (zz > 1.5)))
    for k, (mesh, pts, inside, outside) in enumerate(cases):
        mesh.export(str(tmp_path / f"m{k}.ply"))
        sc = with_obstacles([{"type": "mesh", "file": f"m{k}.ply"}], tmp_path)
        d, _ = sc.obstacles.surface_distance(pts)
        assert inside.sum() > 50 and outside.sum() > 50, k
        wrong_in = np.flatnonzero(inside & ~(d[:, 0] < 0))
        wrong_out = np.flatnonzero(outside & ~(d[:, 0] > 0))
        assert wrong_in.size == 0, (k, pts[wrong_in[:5]])
        assert wrong_out.size == 0, (k, pts[wrong_out[:5]])
    # the point: the centre of the 2 m box is 1 m inside
    sc = with_obstacles([{"type": "mesh", "file": "m0.ply"}], tmp_path)
    np.testing.assert_allclose(sc.obstacles.surface_distance(np.zeros((1, 3)))[0], -1.0)


def _mesh_scenario(folder: Path, name: str) -> Path:
    """A scenario file in ``folder`` whose obstacles[1] is the mesh ``name`` (far from the
    units and the objective)."""
    path = folder / "s.toml"
    path.write_text(VALID + f'[[obstacles]]\ntype = "mesh"\nfile = "{name}"\n'
                            "translation = [20.0, 20.0, 5.0]\n")
    return path


def _mesh_folders(tmp_path: Path) -> tuple[Path, Path]:
    """``scen/`` (the scenario's folder, a box mesh in ``scen/parts/``) and ``outside/``
    beside it (the same box, a glTF buffer)."""
    scen, outside = tmp_path / "scen", tmp_path / "outside"
    (scen / "parts").mkdir(parents=True)
    outside.mkdir()
    box = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    for folder in (scen / "parts", outside):
        box.export(str(folder / "b.stl"))
    return scen, outside


def _symlink_out(s: Path, o: Path) -> str:
    (s / "parts" / "l.stl").symlink_to(o / "b.stl")
    return "parts/l.stl"


def _device(s: Path, o: Path) -> str:
    (s / "z.stl").symlink_to("/dev/zero")
    return "z.stl"


def _fifo(s: Path, o: Path) -> str:
    os.mkfifo(s / "p.obj")
    return "p.obj"


def _folder(s: Path, o: Path) -> str:
    (s / "d.ply").mkdir()
    return "d.ply"


def _oversized(s: Path, o: Path) -> str:
    with open(s / "big.stl", "wb") as fh:  # sparse: nothing is written
        fh.truncate((64 << 20) + 1)
    return "big.stl"


def _archive(s: Path, o: Path) -> str:
    import zipfile

    with zipfile.ZipFile(s / "b.zip", "w") as z:
        z.write(s / "parts" / "b.stl", "b.stl")
    return "b.zip"


def _no_extension(s: Path, o: Path) -> str:
    (s / "parts" / "b.stl").rename(s / "parts" / "b")
    return "parts/b"


def _gltf_out(s: Path, o: Path) -> str:
    _gltf(s / "parts", "../../outside/buf.bin")
    return "parts/m.gltf"


MESH_PATH_CASES: dict[str, tuple[Callable[[Path, Path], str], str]] = {
    "absolute": (lambda s, o: str(o / "b.stl"), "expected a path relative to the scenario"),
    "dot-dot": (lambda s, o: "parts/../../outside/b.stl", "lies outside the scenario file"),
    "symlink out": (_symlink_out, "(resolves to"),
    "device by symlink": (_device, "lies outside the scenario file"),
    "fifo": (_fifo, "is a FIFO (named pipe), expected a regular mesh file"),
    "folder": (_folder, "is a directory, expected a regular mesh file"),
    "oversized": (_oversized, "more than the 64 MiB a mesh file may hold"),
    "archive": (_archive, "expected a mesh file named .obj, .stl, .ply"),
    "no extension": (_no_extension, "got no extension"),
    "glTF buffer outside": (_gltf_out, "outside the mesh's folder"),
}


def _gltf(folder: Path, uri: str) -> None:
    """A glTF box in ``folder`` whose first buffer is the file ``uri``."""
    import json

    files = trimesh.creation.box(extents=[1.0, 1.0, 1.0]).export(file_type="gltf")
    tree = json.loads(files.pop("model.gltf"))
    for name, data in files.items():
        (folder / name).write_bytes(data)
    tree["buffers"][0]["uri"] = uri
    (folder / "m.gltf").write_text(json.dumps(tree))


@pytest.mark.parametrize("case", list(MESH_PATH_CASES))
def test_a_mesh_file_must_be_a_bounded_regular_file_in_the_scenario_folder(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str) -> None:
    """Issue 24, item 1: a mesh path that leaves the scenario file's folder (absolute,
    ``..``, a symlink, a device behind one), a FIFO, a folder, a file over the bound, an
    archive or a referenced file outside is refused at once naming obstacles[1].file;
    on the command line in one line with exit code 2."""
    from capswarm_qp.interfaces.cli import main

    scen, outside = _mesh_folders(tmp_path)
    make, message = MESH_PATH_CASES[case]
    path = _mesh_scenario(scen, make(scen, outside))
    start = time.perf_counter()
    with pytest.raises(cq.ScenarioError) as info:
        cq.load_scenario(path)
    assert time.perf_counter() - start < 5.0
    assert info.value.key == "obstacles[1].file" and message in str(info.value), str(
        info.value)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{path}: obstacles[1].file: " in err[0], err
    assert "Traceback" not in err[0]


def test_a_mesh_with_too_many_triangles_is_refused(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    from capswarm_qp.geometry.shapes import mesh_files as mesh_module

    scen, _ = _mesh_folders(tmp_path)
    monkeypatch.setattr(mesh_module, "MAX_MESH_FACES", 11)
    with pytest.raises(cq.ScenarioError, match=r"obstacles\[1\]\.file: .*b\.stl holds 12 "
                                               r"triangles, more than the 11 a mesh may"):
        cq.load_scenario(_mesh_scenario(scen, "parts/b.stl"))


def test_mesh_paths_inside_the_scenario_folder_load(tmp_path: Path) -> None:
    """Paths that stay in the folder tree load (``..`` inside it, a symlink within it, a
    glTF with its buffers beside it), store the resolved path and reload from Python."""
    scen, _ = _mesh_folders(tmp_path)
    (scen / "parts" / "inner.stl").symlink_to(scen / "parts" / "b.stl")
    _gltf(scen / "parts", "gltf_buffer_0.bin")
    for name in ("parts/b.stl", "parts/../parts/./b.stl", "parts/inner.stl", "parts/m.gltf"):
        sc = cq.load_scenario(_mesh_scenario(scen, name))
        stored = sc.to_dict()["obstacles"][1]["file"]
        assert Path(stored).is_absolute() and ".." not in stored, stored
        again = cq.scenario_from_dict(sc.to_dict())
        P = np.array([[20.0, 20.0, 5.0], [20.0, 20.0, 7.0]])
        np.testing.assert_allclose(again.obstacles.surface_distance(P)[0][:, 1], [-0.5, 1.5])
    shipped = cq.load_scenario(Path(__file__).resolve().parent.parent / "scenarios"
                               / "site_mesh.toml")
    assert shipped.obstacles.describe() == "2 mesh"


@pytest.mark.parametrize("pose", [{"translation": [0.0, -3e155, 0.0]},
                                  {"scale": [1.0, 1e156, 1.0]},
                                  {"scale": 1e300, "yaw": 30.0},
                                  {"scale": 1e60}])
def test_a_mesh_of_extreme_magnitude_is_refused_before_python_fcl_sees_it(
        capfd: pytest.CaptureFixture[str], pose: dict[str, Any]) -> None:
    """Issue 24, item 3: python-fcl printed thousands of "eigen: too many iterations in
    Jacobi transform." lines on the terminal when a mesh's world vertices reached about
    1e154 m (its BVH's covariance overflows; from about 1e77 m its distances are wrong),
    then a TypeError or a misleading error followed. The loader refuses such a mesh,
    naming the key that took it there, and nothing reaches the process's stderr."""
    with pytest.raises(cq.ScenarioError) as info:
        with_obstacles([{"type": "mesh", "file": str(SITE), **pose}])
    key = "translation" if "translation" in pose else "scale"
    assert info.value.key == f"obstacles[0].{key}"
    assert "at most 1e+50 m" in str(info.value)
    assert capfd.readouterr().err == ""


def test_far_points_and_long_segments_stay_out_of_python_fcl(
        tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    """Issue 24, item 3: a point some 1e160 m from a mesh had no witness point in
    python-fcl (a TypeError), and a segment 1e160 m long or far away printed eigen-solver
    messages and missed the mesh it crosses. Far points get the box distance, segments
    are clipped to the mesh's box before python-fcl builds their capsule."""
    trimesh.creation.box(extents=[2.0, 2.0, 2.0]).export(str(tmp_path / "b.stl"))
    sc = with_obstacles([{"type": "mesh", "file": "b.stl"}], tmp_path)
    far = np.array([[1e160, 0.0, 0.0], [0.0, -1e300, 0.0], [3e77, 4e77, 0.0],
                    [0.0, 0.0, 5.0]])
    d, n = sc.obstacles.surface_distance(far)
    np.testing.assert_allclose(d[:, 0], [1e160, 1e300, 5e77, 4.0], rtol=1e-12)
    np.testing.assert_allclose(n[:, 0], np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0],
                                                  [0.6, 0.8, 0.0], [0.0, 0.0, 1.0]]),
                               atol=1e-12)
    a = np.array([[-1e160, 0.2, 0.3], [1e200, 5.0, 0.0], [-3e77, 1.04, 0.0],
                  [-3e77, 1.2, 0.0], [0.0, 0.0, 0.0]])
    b = np.array([[1e160, 0.2, 0.3], [1e200, 6.0, 0.0], [3e77, 1.04, 0.0],
                  [3e77, 1.2, 0.0], [0.0, 0.0, 0.0]])
    for widen in (0.0, 0.05):
        hit = sc.obstacles.blocks_segment(a, b, widen=widen)[:, 0]
        # through the box; far off; 0.04 m beside its face (grown: hit); 0.2 m beside; a
        # point segment inside (no triangle crossed, wholly inside counts)
        assert hit.tolist() == [True, False, widen > 0.04, False, True], widen
    assert capfd.readouterr().err == ""
