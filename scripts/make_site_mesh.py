"""Make ``scenarios/meshes/site.ply``: a closed, star-shaped "scanned" outcrop of 5,120
triangles (an icosphere, subdivided 4 times, stretched into a 6 x 4 x 3.5 m ellipsoid
whose radius is perturbed by a few smooth random lobes, cut flat at z = 0 by lifting).

Deterministic (seed 12): running it again gives the same file. Usage::

    python scripts/make_site_mesh.py [OUT]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent
OUT = HERE.parent / "scenarios" / "meshes" / "site.ply"


def site_mesh(seed: int = 12) -> trimesh.Trimesh:
    rng = np.random.default_rng(seed)
    sphere = trimesh.creation.icosphere(subdivisions=4)  # 2,562 vertices, 5,120 faces
    u = np.asarray(sphere.vertices)
    lobes = rng.normal(size=(6, 3))
    lobes /= np.linalg.norm(lobes, axis=1, keepdims=True)
    bump = sum(0.12 * np.exp(4.0 * (u @ d - 1.0)) for d in lobes)  # smooth, > 0
    r = 1.0 + bump
    verts = u * r[:, None] * np.array([3.0, 2.0, 1.75])
    verts[:, 2] -= verts[:, 2].min()  # resting on the ground z = 0
    mesh = trimesh.Trimesh(verts, np.asarray(sphere.faces), process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    return mesh


def main(argv: list[str]) -> None:
    out = Path(argv[0]) if argv else OUT
    out.parent.mkdir(parents=True, exist_ok=True)
    mesh = site_mesh()
    mesh.export(str(out), file_type="ply", encoding="binary")
    print(f"{out}: {len(mesh.vertices)} vertices, {len(mesh.faces)} triangles, "
          f"extent {np.round(mesh.extents, 3).tolist()} m")


if __name__ == "__main__":
    main(sys.argv[1:])
