"""The DiLiGenT ball with a per-pixel kd map: held-out-light error against a global kd
on the same geometry, and what the map absorbs.

    .venv/bin/python benchmarks/real_texture.py [--max-steps 40]

`fits/real_ball.toml`'s `phong_half_lecture` case (16 fit lights, 161 x 161, 4 spp),
with its sphere (centre and radius fitted from the ground-truth normals) as a mesh of
the visible hemisphere (240 x 240 cells, the sphere's normals at the vertices) whose
texture coordinates are the film's: a `nearest` bitmap of 161 x 161 texels is a kd per
pixel. The light's irradiance is 1 (the map, and a global kd, take the images' scale).
Fitted with lm: (a) the kd map (77 763 x 3 texels) with one ks and n, (b) one kd (RGB)
with ks and n. Each is rendered under the 80 held-out lights and compared with the
photographs: the relative RMSE `sqrt(sum r^2 / sum target^2)` over their masked,
unclipped pixels, as `lumo real` reports it (0.0908 for its global-kd fit of this case on
the analytic sphere). Then the map's luminance by distance from the centre, over the
texels the fit observes.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import pathlib
import tempfile
import time

import numpy as np

import lumo
from lumo.fitting.run import load_problem
from lumo.fitting.suite import load_cases
from lumo.io import write_exr
from lumo.studies.real.evaluate import heldout_spec

ROOT = pathlib.Path(__file__).resolve().parent.parent
CELLS = 240


def hemisphere(path: pathlib.Path, cx: float, cy: float, r: float, width: int,
               height: int, half_width: float) -> None:
    """The sphere's visible half as a PLY mesh, its vertices' uv the film's
    coordinates (u right, v down, over the film's width and height)."""
    g = np.linspace(-1, 1, CELLS + 1)
    x, y = np.meshgrid(g, g, indexing="xy")
    rho = np.hypot(x, y)
    scale = np.where(rho > 1, 1 / np.maximum(rho, 1e-12), 1.0)  # the square onto the disk
    x, y = x * scale, y * scale
    z = np.sqrt(np.clip(1 - x * x - y * y, 0, None))
    positions = np.stack([cx + r * x, cy + r * y, r * z], -1).reshape(-1, 3)
    uv = np.stack([(positions[:, 0] + half_width) / width,
                   (height / 2 - positions[:, 1]) / height], -1)
    index = np.arange((CELLS + 1) ** 2).reshape(CELLS + 1, CELLS + 1)
    a, b = index[:-1, :-1].ravel(), index[:-1, 1:].ravel()
    c, d = index[1:, 1:].ravel(), index[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    _meshes().write_ply(path, positions, uv, faces, np.stack([x, y, z], -1).reshape(-1, 3))


def _meshes():
    """`scenes/meshes/make_meshes.py`, for its `write_ply`."""
    spec = importlib.util.spec_from_file_location(
        "make_meshes", ROOT / "scenes" / "meshes" / "make_meshes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def scene(directory: pathlib.Path, mesh: pathlib.Path, kd_map: bool) -> pathlib.Path:
    """`scenes/photometric_phong.xml` with the mesh for the sphere, and kd a `nearest`
    bitmap (`$kd_map`) or one RGB value."""
    xml = (ROOT / "scenes" / "photometric_phong.xml").read_text()
    start = xml.index('    <shape type="sphere"')
    end = xml.index("    </shape>") + len("    </shape>")
    xml = (xml[:start] + f'    <shape type="ply" id="ball"><string name="filename" '
           f'value="{mesh}"/><ref id="mat"/></shape>' + xml[end:])
    if kd_map:
        xml = xml.replace('<rgb name="kd" value="$kd"/>', (
            '<texture type="bitmap" name="kd"><string name="filename" value="$kd_map"/>'
            '<boolean name="raw" value="true"/><string name="filter_type" '
            'value="nearest"/></texture>'))
        xml = xml.replace('<default name="kd" value="1, 1, 1"/>',
                          '<default name="kd_map" value="kd0.exr"/>')
    path = directory / ("ball_map.xml" if kd_map else "ball_global.xml")
    path.write_text(xml)
    return path


def heldout_error(spec, parameters) -> float:
    """The relative RMSE of the fit's renders under the held-out lights."""
    held, _ = heldout_spec(spec)
    squares = total = 0.0
    for start in range(0, len(held.targets), 20):
        problem = load_problem(held.replace(targets=held.targets[start:start + 20],
                                            parameters=parameters))
        images = problem.render(problem.x_init).astype(np.float64)
        for i in range(images.shape[0]):
            mask = problem.masks[i]
            r = (images[i] - problem.targets[i])[mask]
            squares += float(r @ r)
            total += float(np.sum(problem.targets[i][mask] ** 2))
    return float(np.sqrt(squares / total))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--max-steps", type=int, default=40)
    args = parser.parse_args()
    case = next(c for c in load_cases(ROOT / "fits" / "real_ball.toml")
                if c.name == "real_ball/phong_half_lecture")
    spec = case.spec
    values = spec.scene_set
    width, height = int(values["width"]), int(values["height"])
    with tempfile.TemporaryDirectory() as tmp:
        directory = pathlib.Path(tmp)
        mesh = directory / "ball.ply"
        cx, cy, r = (float(values[k]) for k in ("center_x", "center_y", "radius"))
        hemisphere(mesh, cx, cy, r, width, height, float(values["half_width"]))
        kd0 = write_exr(directory / "kd0.exr", np.full((height, width, 3), 0.5))
        base = {k: v for k, v in values.items()
                if k not in ("kd", "center_x", "center_y", "radius")}
        ks = lumo.ParameterSpec("ks", "mat.ks", 0.05, (0.0, 100.0))
        n = lumo.ParameterSpec("n", "mat.n", 200.0, (1.0, 1e5), transform="log")
        solver = dataclasses.replace(spec.solver, max_steps=args.max_steps)
        rows = []
        for kd_map in (True, False):
            kd = (lumo.ParameterSpec("kd", "mat.kd.data", kd0, (0.0, 100.0)) if kd_map
                  else lumo.ParameterSpec("kd", "mat.kd", (0.5,) * 3, (0.0, 100.0)))
            fit = spec.replace(scene=scene(directory, mesh, kd_map), parameters=(kd, ks, n),
                               scene_set={**base, "exposure": 1.0,
                                          **({"kd_map": str(kd0)} if kd_map else {})},
                               solver=solver)
            start = time.perf_counter()
            result = lumo.fit(fit)
            seconds = time.perf_counter() - start
            if kd_map:
                result.save(directory / "map")
                fitted_kd = directory / "map" / "kd.exr"
            else:
                fitted_kd = tuple(result.parameters["kd"]["value"])
            fitted = (dataclasses.replace(kd, init=fitted_kd),
                      dataclasses.replace(ks, init=result.parameters["ks"]["value"]),
                      dataclasses.replace(n, init=result.parameters["n"]["value"]))
            rows.append(("kd map" if kd_map else "global kd", result, seconds,
                         heldout_error(fit, fitted)))
            if kd_map:
                texels = lumo.read_exr(fitted_kd)
                observed = result.maps["kd"]["observed"].all(axis=-1)
        print(f"\nthe DiLiGenT ball, {len(spec.targets)} fit lights, 80 held out "
              f"(lumo real's global-kd fit on the analytic sphere: 0.0908)")
        print("kd | status, steps | fit s | ks | n | held-out relative RMSE")
        for name, result, seconds, error in rows:
            print(f"{name} | {result.status}, {result.steps} | {seconds:.1f} | "
                  f"{result.parameters['ks']['value']:.4g} | "
                  f"{result.parameters['n']['value']:.4g} | {error:.4f}")
        columns, lines = np.meshgrid(np.arange(width), np.arange(height))
        x = columns + 0.5 - float(values["half_width"]) - cx
        y = height / 2 - (lines + 0.5) - cy
        rho = np.hypot(x, y) / r
        luminance = texels.mean(axis=-1)
        print("\nthe map's luminance by distance from the centre (r = 1 the rim), over "
              f"its {int(observed.sum())} observed texels")
        print("r | texels | mean | relative spread")
        for lo, hi in ((0, .3), (.3, .6), (.6, .8), (.8, .9), (.9, .95), (.95, 1.01)):
            ring = observed & (rho >= lo) & (rho < hi)
            if ring.any():
                print(f"{lo:.2f}-{hi:.2f} | {int(ring.sum())} | {luminance[ring].mean():.4f} "
                      f"| {luminance[ring].std() / luminance[ring].mean():.3f}")


if __name__ == "__main__":
    main()
