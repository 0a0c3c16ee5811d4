"""Write the two scenarios of the shape benchmark (issue 12) into ``bench/scenarios/``.

Both have the same 100 units and 10 objectives (``random_document(100, 10, 25, seed=0)``:
its units, objectives and speed limits); ``cylinders_100x10.toml`` keeps the first 5 of
its 25 cylinders (the obstacles ``capswarm bench`` gives a 100-unit random scenario), and
``shapes_100x10.toml`` replaces the first 20 by boxes inscribed in them (turned, of
different heights) and adds the 5,120-triangle site mesh (``scenarios/meshes/site.ply``)
stretched under the whole swarm as terrain, its top 0.8 m below the lowest start.

    python bench/make_shape_bench.py
    capswarm bench --no-gap --backends pinv,qp --solvers dual-newton,clarabel --out \
        bench/shapes --scenarios \
        bench/scenarios/cylinders_100x10.toml,bench/scenarios/shapes_100x10.toml
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from capswarm_qp.scenario.layout import random_document

HERE = Path(__file__).resolve().parent
SITE = HERE.parent / "scenarios" / "meshes" / "site.ply"


def _value(v: Any) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else repr(v)


def _toml(doc: dict[str, Any]) -> str:
    out = [f"{k} = {_value(v)}" for k, v in doc.items() if not isinstance(v, (dict, list))
           or (isinstance(v, list) and v and not isinstance(v[0], dict))]
    for k, v in doc.items():
        if isinstance(v, dict):
            out += ["", f"[{k}]"] + [f"{a} = {_value(b)}" for a, b in v.items()]
    for k, v in doc.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            for t in v:
                out += ["", f"[[{k}]]"] + [f"{a} = {_value(b)}" for a, b in t.items()]
    return "\n".join(out) + "\n"


def main() -> None:
    doc = random_document(100, 10, 25, seed=0)
    cyl = doc["obstacles"]
    base = {k: v for k, v in doc.items() if k != "obstacles"}
    base["sim"] = {"dt": 0.01, "duration": 1.0}
    P = np.array([u["position"] for u in doc["units"]])
    out = HERE / "scenarios"
    out.mkdir(exist_ok=True)
    first = {**base, "name": "cylinders_100x10", "description": "bench: 100 units, 10 "
             "objectives, 5 unbounded cylinders", "obstacles": cyl[:5]}
    (out / "cylinders_100x10.toml").write_text(_toml(first))
    rng = np.random.default_rng(1)
    lo, hi = P.min(axis=0), P.max(axis=0)
    boxes = []
    for c in cyl[:20]:
        side = float(c["radius"]) * np.sqrt(2.0) * 0.95  # inscribed in the cylinder
        height = float(rng.uniform(0.3, 1.0) * (hi[2] - lo[2] + 2.0))
        boxes.append({"type": "box", "center": [c["center"][0], c["center"][1],
                                                float(lo[2] - 1.0 + height / 2)],
                      "size": [side, side, height], "yaw": float(rng.uniform(-45, 45))})
    ext = trimesh.load(str(SITE), force="mesh").extents
    scale = [float((hi[0] - lo[0] + 4.0) / ext[0]), float((hi[1] - lo[1] + 4.0) / ext[1]),
             0.3]
    top = float(lo[2] - 0.8)
    mesh = {"type": "mesh", "file": "../../scenarios/meshes/site.ply", "scale": scale,
            "translation": [float(0.5 * (lo[0] + hi[0])), float(0.5 * (lo[1] + hi[1])),
                            top - 0.3 * float(ext[2])]}
    second = {**base, "name": "shapes_100x10", "description": "bench: 100 units, 10 "
              "objectives, 20 boxes and a 5,120-triangle mesh", "obstacles": boxes + [mesh]}
    (out / "shapes_100x10.toml").write_text(_toml(second))
    print("written:", out / "cylinders_100x10.toml", out / "shapes_100x10.toml")


if __name__ == "__main__":
    main()
