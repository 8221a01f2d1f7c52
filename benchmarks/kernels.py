"""What a cold kernel cache costs: the kernels a render launches and compiles, and the
seconds LLVM spends compiling them, in a fresh process with an empty Dr.Jit cache.

    .venv/bin/python benchmarks/kernels.py [SCENE.xml ...] [--spp 4] [--resolution N]

With no scene it renders the Hall scenes (`scenes/hall_sphere.xml`, `hall_slab.xml`,
`hall_mesh.xml`), one after the other in one process, as a fresh machine's first run
would. Each render runs in a child process whose home folder is a new temporary one,
so Dr.Jit's kernel cache (`~/.drjit`) starts empty. Printed per scene, from Dr.Jit's
kernel history: the JIT kernels launched, those compiled (not found in the cache), the
sum of their operation counts, the backend's compilation seconds and the kernels'
execution seconds; then the totals.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
HALL = [ROOT / "scenes" / f"hall_{name}.xml" for name in ("sphere", "slab", "mesh")]

CHILD = """
import json, sys
import drjit as dr, mitsuba as mi, numpy as np
import lumo
spp, resolution, paths = int(sys.argv[1]), sys.argv[2], sys.argv[3:]
rows = []
for path in paths:
    values = {} if resolution == "-" else {"resolution": int(resolution)}
    scene = lumo.load_scene(path, values)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    np.asarray(mi.render(scene, spp=spp))
    jit = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    compiled = [k for k in jit if not k["cache_hit"]]
    rows.append({"scene": path, "kernels": len(jit), "compiled": len(compiled),
                 "operations": sum(k["operation_count"] for k in compiled),
                 "compile_seconds": sum(k["backend_time"] for k in jit) / 1000,
                 "execution_seconds": sum(k["execution_time"] for k in jit) / 1000})
print(json.dumps(rows))
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="*", type=pathlib.Path, default=HALL)
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--resolution", type=int, default=None,
                        help="the scenes' $resolution (default: each file's own)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as home:
        env = {**os.environ, "HOME": home}
        out = subprocess.run([sys.executable, "-c", CHILD, str(args.spp),
                              "-" if args.resolution is None else str(args.resolution),
                              *map(str, args.scenes)],
                             env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        sys.exit(f"kernels.py: the render failed:\n{out.stderr}")
    rows = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"Cold kernel cache, {args.spp} spp, one process\n")
    print("| scene | kernels | compiled | operations compiled | compile s | execution s |")
    print("|---|---|---|---|---|---|")
    for r in rows + [{"scene": "total", **{k: sum(r[k] for r in rows) for k in (
            "kernels", "compiled", "operations", "compile_seconds", "execution_seconds")}}]:
        name = pathlib.Path(r["scene"]).name if r["scene"] != "total" else "total"
        print(f"| {name} | {r['kernels']} | {r['compiled']} | {r['operations']} | "
              f"{r['compile_seconds']:.2f} | {r['execution_seconds']:.3f} |")


if __name__ == "__main__":
    main()
