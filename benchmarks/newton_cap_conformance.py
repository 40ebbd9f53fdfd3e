"""What a Newton cap of 4 (``make(name, solver_iterations=4)``) costs in conformance: hopper's
episode returns against Gymnasium's, and walker2d / halfcheetah 20- and 200-step trajectories
against Gymnasium and against the uncapped MJX path.

    python benchmarks/newton_cap_conformance.py
"""
import numpy as np
from mboil_jax.envs import conformance as c
rets, starts, acts = c.gymnasium_episode_returns("hopper", 20)
for it in (None, 4):
    kw = {} if it is None else {"solver_iterations": it}
    r = c.episode_returns("hopper", starts, acts, "mjx", **kw)
    print("hopper solver_iterations", it, "max return rel err %.3g" % float(np.max(np.abs(r - rets) / np.abs(rets))), flush=True)
for name in ("walker2d", "halfcheetah"):
    ref = c.reference_rollouts(name, 10, 200)
    a = c.mjx_rollouts(name, ref); b = c.mjx_rollouts(name, ref, solver_iterations=4)
    print(name, "err20 default %.3g it4 %.3g" % (c.max_errors(a, ref, 20)["obs"], c.max_errors(b, ref, 20)["obs"]), "it4 vs default 200 steps %.3g" % float(np.abs(a["obs"]-b["obs"]).max()), flush=True)
