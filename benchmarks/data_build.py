"""Time to build one dataset on this host's CPU, per threading setting, with its checksum.

Each setting is a fresh process: ``min_envs`` copies stepped per MuJoCo thread at least
(``cpu_env.MIN_ENVS_PER_THREAD``; 32 was the old value) and ``blas`` threads for the policies'
products (``generate.BLAS_THREADS``). The settings must give the same checksum: the split
over threads changes no copy's steps, and with generator 2 neither does the BLAS count.

    python benchmarks/data_build.py [--env walker2d] [--kind w] [--size 1000000] [--generator 2]
        [--settings 32:2 8:2 8:1]

Last line: JSON ``{"<min_envs>:<blas>": wall_s, ..., "checksums_equal": bool}``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = """
import json, sys, time
import mboil_jax.data.generate as generate
import mboil_jax.envs.cpu_env as cpu_env
env, kind, size, gen, min_envs, blas = sys.argv[1:7]
cpu_env.MIN_ENVS_PER_THREAD = int(min_envs)
generate.BLAS_THREADS = {int(gen): int(blas)}
t = time.perf_counter()
ds = generate.generate(env, kind, size=int(size), progress=False, generator=int(gen))
print(json.dumps({"wall_s": round(time.perf_counter() - t, 1), "sha256": ds.checksum()}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="walker2d")
    ap.add_argument("--kind", default="w")
    ap.add_argument("--size", type=int, default=1_000_000)
    ap.add_argument("--generator", type=int, default=2)
    ap.add_argument("--settings", nargs="*", default=["32:2", "8:2", "8:1"], help="MIN_ENVS:BLAS_THREADS")
    args = ap.parse_args()
    out, sums = {}, set()
    for setting in args.settings:
        min_envs, blas = setting.split(":")
        p = subprocess.run([sys.executable, "-c", CHILD, args.env, args.kind, str(args.size), str(args.generator),
                            min_envs, blas], capture_output=True, text=True, env=dict(os.environ, JAX_PLATFORMS="cpu"))
        if p.returncode != 0:
            sys.exit(f"setting {setting}: exit {p.returncode}\n{p.stderr[-2000:]}")
        r = json.loads(p.stdout.strip().splitlines()[-1])
        print(f"min_envs {min_envs}, blas {blas}: {r['wall_s']} s, sha256 {str(r['sha256'])[:16]}", flush=True)
        out[setting] = r["wall_s"]
        sums.add(json.dumps(r["sha256"], sort_keys=True))
    out.update(env=args.env, kind=args.kind, size=args.size, generator=args.generator, cpus=os.cpu_count(),
               checksums_equal=len(sums) == 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
