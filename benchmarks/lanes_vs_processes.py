"""One batch of L lanes against P processes of L / P lanes each, on one accelerator.

The runner (experiments/run_all.py) puts cells that share a task and an algorithm into one
vmapped batch (lanes) and runs other groups as separate processes beside it. This measures
what the lanes save over processes for the same work: Algorithm 2 epochs at paper sizes
(synthetic data, ``epoch_time.build``), E epochs of L lanes in total, done

  A. by one process with L lanes;
  B. by P processes with L / P lanes each, started together.

Every worker of both arms (and of a third, one L / P-lane batch alone) starts at once, compiles
its chunk and runs one untimed warm chunk; then the arms time one chunk each, one arm after
another, the workers of an arm started together by one file (so compiles overlap, timed
windows of different arms do not, and compiles are not counted). ``wall_s`` of an arm: from the first worker's start of
its timed chunk to the last worker's end. Prediction printed beside it (``predicted_b_s``): B
at P times A's per-lane cost of an L / P-lane batch alone, if the processes' kernels do not
overlap (the floor of B when they do is one L / P-lane chunk alone).

    python benchmarks/lanes_vs_processes.py [--lanes 9] [--procs 3] [--epochs 200] [--out FILE]

Last line: JSON (``epoch_s_a`` per epoch of all L lanes for A, ``epoch_s_b`` for B, ``b_over_a``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def worker(lanes: int, epochs: int, barrier: str, name: str, out: str, small: bool) -> None:
    """One process: compile, warm, say so (``barrier/ready_<name>``), wait for its arm's start
    (``barrier/go_<arm>``, the name's part before ``.``), time one chunk of ``epochs``."""
    sys.path.insert(0, HERE)
    sys.path.insert(0, os.path.dirname(HERE))
    import jax

    from epoch_time import build
    from mboil_jax.method.algorithms import EpochConfig, epoch_keys, make_chunk_fn
    from mboil_jax.method.discriminator import DiscConfig
    from mboil_jax.method.dynamics import DynamicsConfig
    from mboil_jax.method.ppo import PolicyConfig, PPOConfig

    if small:  # the tests' sizes: the procedure, not the figures
        cfgs = (DynamicsConfig(num_members=3, num_elites=2, hidden=(16, 16), weight_decay=(0, 0, 0)),
                PolicyConfig(actor_hidden=(16,), critic_hidden=(16,)), PPOConfig(minibatches=2, bc_batch=16),
                DiscConfig(batch=32, steps=1))
        ecfg = EpochConfig(horizon=3, rollouts=32)
    else:
        cfgs, ecfg = (DynamicsConfig(), PolicyConfig(), PPOConfig(), DiscConfig()), EpochConfig()
    algo, data, keys = build(*cfgs, lanes, epoch_cfg=ecfg)
    run = make_chunk_fn(algo)
    states = jax.vmap(algo.init)(keys)
    t0 = time.perf_counter()
    states = jax.block_until_ready(run(states, data, epoch_keys(keys, 0, epochs))[0])
    compile_s = time.perf_counter() - t0
    states = jax.block_until_ready(run(states, data, epoch_keys(keys, epochs, epochs))[0])  # untimed warm chunk
    open(os.path.join(barrier, f"ready_{name}"), "w").close()
    go = os.path.join(barrier, "go_" + name.split(".")[0])
    while not os.path.exists(go):
        time.sleep(0.005)
    start = time.time()
    jax.block_until_ready(run(states, data, epoch_keys(keys, 2 * epochs, epochs))[0])
    end = time.time()
    with open(out + ".tmp", "w") as f:
        json.dump({"name": name, "lanes": lanes, "start": start, "end": end, "compile_and_first_chunk_s": compile_s,
                   "device": str(jax.devices()[0])}, f)
    os.replace(out + ".tmp", out)


def run_arms(arms: dict[str, tuple[int, int]], epochs: int, small: bool) -> dict:
    """``arms``: name -> (procs, lanes each). Every worker of every arm starts at once and
    compiles; once all are warm, the arms' timed chunks run one arm after another (an arm's
    workers together), so compiles overlap but no two arms' timed windows do."""
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
        names = {a: [f"{a}.{r}" for r in range(p)] for a, (p, _) in arms.items()}
        ps = [subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker", n, "--lanes", str(arms[a][1]),
                                "--epochs", str(epochs), "--barrier", tmp, "--out", os.path.join(tmp, f"out_{n}.json"),
                                *(["--small"] if small else [])], env=env)
              for a in arms for n in names[a]]

        def wait_for(paths):
            while not all(os.path.exists(p) for p in paths):
                if any(p.poll() not in (None, 0) for p in ps):
                    for q in ps:
                        q.kill()
                    raise SystemExit(f"a worker failed (exit codes {[q.poll() for q in ps]})")
                time.sleep(0.01)

        wait_for([os.path.join(tmp, f"ready_{n}") for a in arms for n in names[a]])
        result = {}
        for a, (procs, lanes_each) in arms.items():
            open(os.path.join(tmp, f"go_{a}"), "w").close()
            outs_p = [os.path.join(tmp, f"out_{n}.json") for n in names[a]]
            wait_for(outs_p)
            outs = [json.load(open(p)) for p in outs_p]
            result[a] = {"procs": procs, "lanes_each": lanes_each,
                         "wall_s": round(max(o["end"] for o in outs) - min(o["start"] for o in outs), 4),
                         "worker_s": [round(o["end"] - o["start"], 4) for o in outs],
                         "window_overlap_s": round(min(o["end"] for o in outs) - max(o["start"] for o in outs), 4),
                         "start_spread_s": round(max(o["start"] for o in outs) - min(o["start"] for o in outs), 4),
                         "compile_s": [round(o["compile_and_first_chunk_s"], 1) for o in outs], "device": outs[0]["device"]}
        for p in ps:
            p.wait()
    return result


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lanes", type=int, default=9)
    ap.add_argument("--procs", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=200)
    ap.add_argument("--out", default=None)
    ap.add_argument("--small", action="store_true", help="tiny networks and rollouts (tests)")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--barrier", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker is not None:
        worker(args.lanes, args.epochs, args.barrier, args.worker, args.out, args.small)
        return {}
    if args.lanes % args.procs:
        raise SystemExit(f"--lanes {args.lanes} is not a multiple of --procs {args.procs}")
    t0 = time.time()
    small_lanes = args.lanes // args.procs
    arms = run_arms({"a": (1, args.lanes), "alone": (1, small_lanes), "b": (args.procs, small_lanes)},
                    args.epochs, args.small)
    a, alone, b = arms["a"], arms["alone"], arms["b"]  # alone: one L / P-lane batch by itself
    out = {"lanes": args.lanes, "procs": args.procs, "epochs": args.epochs, "device": a["device"],
           "epoch_s_a": round(a["wall_s"] / args.epochs, 5), "epoch_s_b": round(b["wall_s"] / args.epochs, 5),
           "epoch_s_one_small_batch_alone": round(alone["wall_s"] / args.epochs, 5),
           "predicted_b_s": round(args.procs * alone["wall_s"], 3), "b_over_a": round(b["wall_s"] / a["wall_s"], 3),
           "a": a, "one_small_batch_alone": alone, "b": b, "wall_s": round(time.time() - t0, 1),
           "command": "python benchmarks/lanes_vs_processes.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    if args.out:
        sys.path.insert(0, os.path.dirname(HERE))
        from mboil_jax.util.io import atomic_write_json

        atomic_write_json(args.out, out)
    print(json.dumps(out), flush=True)
    return out


if __name__ == "__main__":
    main()
