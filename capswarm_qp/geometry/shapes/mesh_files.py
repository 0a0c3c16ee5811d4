"""Mesh files of ``type = "mesh"`` obstacles: where they may be, how large, how read.

Rule document: ``scenarios/README.md`` (section "Obstacle types"); the obstacle that
queries the triangles read here is ``mesh.py``.

A mesh file (:data:`MESH_FORMATS`) named in a scenario file is a path relative to that
file that resolves inside its folder tree (:func:`mesh_file`); it is a regular file of
at most :data:`MAX_MESH_BYTES` holding at most :data:`MAX_MESH_FACES` triangles, with
finite vertices and faces that name existing vertices. The files it refers to (an OBJ's
materials, a glTF's buffers) are read from its folder or below it, regular files within
the same size bound (:func:`_assets`). :func:`read_mesh` reads an obstacle's table: the
file, then ``scale``, rotation and ``translation`` applied to its vertices, which must
stay within :data:`MAX_MESH_COORDINATE` of the origin. Every refusal is a
:class:`~capswarm_qp.errors.ScenarioError` naming the key at fault.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ...files import read_regular
from .posed import read_rotation

if TYPE_CHECKING:  # pragma: no cover - typing only
    import trimesh

    from ...document import DocumentReader

Array = NDArray[np.float64]
#: Largest mesh file read, and largest file it may refer to (a glTF buffer, an OBJ's
#: materials) [bytes]: about 1.3 million triangles of binary STL.
MAX_MESH_BYTES = 64 << 20
#: Most triangles of a mesh: building its python-fcl BVH takes about 10 us a triangle.
MAX_MESH_FACES = 1_000_000
#: Largest coordinate of a mesh's vertices in the world [m]: python-fcl forms fourth
#: powers of coordinates (its distances go wrong from about 1e77 m) and squares in its
#: BVH (from about 1e154 m its eigen solver fails, printing to stderr).
MAX_MESH_COORDINATE = 1e50
#: File extensions read as meshes (trimesh's mesh formats that are not archives: an
#: archive's content would escape the size bound).
MESH_FORMATS = ("obj", "stl", "ply", "off", "glb", "gltf")


def _assets(file: Path) -> trimesh.resolvers.Resolver:
    """The files the mesh file ``file`` (resolved) refers to (an OBJ's materials, a glTF's
    buffers), for trimesh: read from its folder or below it, regular files of at most
    :data:`MAX_MESH_BYTES`; anything else is missing to trimesh (``OSError``)."""
    from trimesh.resolvers import Resolver

    class Assets(Resolver):
        def __init__(self, folder: Path, root: Path) -> None:
            self.folder, self.root = folder, root

        def get(self, name: str) -> bytes:
            path = (self.folder / name.strip()).resolve()
            if not path.is_relative_to(self.root):
                raise FileNotFoundError(f"{name}: outside the mesh's folder")
            return read_regular(path, MAX_MESH_BYTES)

        def keys(self) -> list[str]:
            return []

        def namespaced(self, namespace: str) -> Assets:
            return Assets(self.folder / namespace, self.root)

        def write(self, name: str, data: Any) -> None:
            raise OSError("a scenario's mesh is never written")

    return Assets(file.parent, file.parent)


def mesh_file(reader: DocumentReader, name: str, key: str) -> tuple[Path, Path]:
    """The mesh file ``name`` names, as given and with symlinks resolved, checked against
    the rule of ``scenarios/README.md`` (Obstacles): in a scenario file (``reader.root``
    set) a path relative to the file that resolves inside the file's folder tree; a
    format of :data:`MESH_FORMATS`."""
    file = Path(name)
    if reader.root is not None and file.is_absolute():
        raise reader.fail(key, f"expected a path relative to the scenario file's folder, "
                               f"got the absolute path {name}")
    if not file.is_absolute() and reader.base_dir is not None:
        file = reader.base_dir / file
    try:
        real = file.resolve()
    except (OSError, RuntimeError) as exc:  # a symlink loop
        raise reader.fail(key, f"{file}: cannot resolve the path ({exc})") from None
    if reader.root is not None:
        root = reader.root.resolve()
        if not real.is_relative_to(root):
            shown = "" if real == file.absolute() else f" (resolves to {real})"
            raise reader.fail(key, f"{file}{shown} lies outside the scenario file's folder "
                                   f"{root}: expected a mesh file in that folder or below it")
    ext = real.suffix.lower().lstrip(".")
    if ext not in MESH_FORMATS:
        raise reader.fail(key, f"{file}: expected a mesh file named .{', .'.join(MESH_FORMATS)}"
                               f", got {'.' + ext if ext else 'no extension'}")
    return file, real


def read_mesh(reader: DocumentReader, table: dict[str, Any], path: str
              ) -> tuple[Array, NDArray[np.intp], dict[str, Any]]:
    """World vertices ``(v, 3)``, faces ``(f, 3)`` and the keys to write back."""
    import trimesh

    key = f"{path}.file"
    file, real = mesh_file(reader, reader.string(table, "file", path), key)
    try:
        data = read_regular(real, MAX_MESH_BYTES)
    except FileNotFoundError:
        raise reader.fail(key, f"mesh file not found: {file}") from None
    except OSError as exc:  # a folder, FIFO, device, an oversized or unreadable file
        text = str(exc)
        text = text[len(f"{real}: "):] if text.startswith(f"{real}: ") else text
        raise reader.fail(key, f"{file}: " + text.replace("expected a regular file",
                          "expected a regular mesh file").replace("expected a file",
                          "expected a regular mesh file").replace(
                          "an input file may hold", "a mesh file may hold")) from None
    try:
        mesh = trimesh.load(io.BytesIO(data), file_type=real.suffix.lower().lstrip("."),
                            force="mesh", process=False, resolver=_assets(real))
    except Exception as exc:  # trimesh raises many kinds for unreadable files
        reason = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise reader.fail(key, f"not a readable mesh file: {file} ({reason})") from None
    verts = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=float)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.intp)
    if faces.ndim != 2 or faces.shape[0] == 0 or faces.shape[1] != 3:
        raise reader.fail(key, f"{file} holds no triangles (an empty mesh)")
    if faces.shape[0] > MAX_MESH_FACES:
        raise reader.fail(key, f"{file} holds {faces.shape[0]:,} triangles, more than the "
                               f"{MAX_MESH_FACES:,} a mesh may have (simplify it)")
    if not np.all(np.isfinite(verts)):
        raise reader.fail(key, f"{file} holds NaN or infinite vertices")
    if faces.min() < 0 or faces.max() >= verts.shape[0]:
        raise reader.fail(key, f"{file} has faces that name missing vertices")
    keys: dict[str, Any] = {"file": str(real)}
    scale = np.ones(3)
    if "scale" in table:
        value = table["scale"]
        if isinstance(value, list):
            scale = reader.vector(table, "scale", path, 3)
        else:
            scale = np.full(3, reader.number(table, "scale", path))
        bad = np.flatnonzero(~(scale > 0.0))
        if bad.size:
            raise reader.fail(f"{path}.scale", f"must be > 0, got {scale[bad[0]]:g}")
        keys["scale"] = value if not isinstance(value, list) else [float(v) for v in scale]
    rot, rkeys = read_rotation(reader, table, path)
    keys.update(rkeys)
    shift = np.zeros(3)
    if "translation" in table:
        shift = reader.vector(table, "translation", path, 3)
        keys["translation"] = [float(v) for v in shift]
    with np.errstate(over="ignore", invalid="ignore"):
        scaled = verts * scale
        world = scaled @ rot.T + shift
    for part, where in ((verts, key), (scaled, f"{path}.scale"), (world, f"{path}.translation")):
        reach = float(np.max(np.abs(part)))
        if not reach <= MAX_MESH_COORDINATE:
            raise reader.fail(where, f"the mesh's vertices reach {reach:.3g} m from the origin "
                                     f"(file, then scale, rotation and translation): at most "
                                     f"{MAX_MESH_COORDINATE:g} m, where python-fcl's arithmetic "
                                     f"holds")
    area = np.linalg.norm(np.cross(world[faces[:, 1]] - world[faces[:, 0]],
                                   world[faces[:, 2]] - world[faces[:, 0]]), axis=1)
    if not area.max() > 0.0:
        raise reader.fail(key, f"{file}: every triangle is degenerate (zero area)")
    return world, faces, keys
