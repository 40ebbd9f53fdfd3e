"""``python -m mboil_jax.batch``: several cells (expert-trajectory counts, start-state modes) as one run.

    python -m mboil_jax.batch --env hopper --algo alg2 --expert-trajs 1 3 10 30 --seeds 0 1 2 \
        --run-dirs runs/e1 runs/e3 runs/e10 runs/e30 --batch-dir runs/batch
    python -m mboil_jax.batch --env hopper --algo alg2 --expert-trajs 3 --start-states initial expert arbitrary \
        --seeds 0 1 2 --run-dirs runs/initial runs/expert runs/arbitrary --batch-dir runs/starts

Takes every flag of ``python -m mboil_jax.train``; ``--expert-trajs`` and ``--start-states``
take several values, one cell per (mode, count) pair, modes outer (``--run-dirs`` in that
order). All (cell, seed) pairs become lanes of one vmapped training step
(one compile, one loop, one evaluation per chunk), and each cell's run directory gets the
``summary.json`` (and policies, models) that ``mboil_jax.train`` would have written for
it alone; the batch's checkpoints and logs live in ``--batch-dir`` (``--resume`` continues
there).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from mboil_jax.run.config import TrainConfig


StartMode = Literal["behaviour", "expert", "initial", "arbitrary"]


@dataclasses.dataclass(frozen=True)
class BatchConfig(TrainConfig):
    """Run several cells (one per --start-states and --expert-trajs pair) as lanes of one computation."""

    expert_trajs: tuple[int, ...] = (1, 3, 10, 30)  # type: ignore[assignment]
    """one cell per value (and start-state mode)"""
    start_states: tuple[StartMode, ...] = ("behaviour",)  # type: ignore[assignment]
    """one cell per mode (and expert-trajectory count)"""
    run_dirs: tuple[str, ...] = ()
    """one run directory per cell (default: runs/ENV-ALGO-BEHAVIOUR-eN)"""
    batch_dir: str | None = None
    """checkpoints and logs of the batch (default: runs/ENV-ALGO-BEHAVIOUR-batch-eN1-eN2...)"""

    def cells(self) -> list[TrainConfig]:
        from mboil_jax.errors import UserError

        if not self.expert_trajs:
            raise UserError("--expert-trajs needs at least one value")
        if len(set(self.expert_trajs)) != len(self.expert_trajs):
            raise UserError(f"--expert-trajs values must be distinct, got {list(self.expert_trajs)}")
        if not self.start_states or len(set(self.start_states)) != len(self.start_states):
            raise UserError(f"--start-states needs distinct values, got {list(self.start_states)}")
        pairs = [(m, n) for m in self.start_states for n in self.expert_trajs]
        if self.run_dirs and len(self.run_dirs) != len(pairs):
            raise UserError(f"--run-dirs needs one directory per (--start-states, --expert-trajs) pair, modes outer: "
                            f"got {len(self.run_dirs)} for {len(pairs)}")
        common = {f.name: getattr(self, f.name) for f in dataclasses.fields(TrainConfig)}
        dirs = self.run_dirs or [None] * len(pairs)
        return [TrainConfig(**dict(common, start_states=m, expert_trajs=n, run_dir=d)) for (m, n), d in zip(pairs, dirs)]

    @property
    def default_batch_dir(self) -> str:
        return (f"runs/{self.env}-{self.algo}-{self.behaviour}-batch-"
                + "-".join(f"e{n}" for n in self.expert_trajs)
                + ("".join(f"-{m}" for m in self.start_states) if len(self.start_states) > 1 else ""))


def main(argv=None) -> None:
    import tyro

    from mboil_jax.train import run_batch, run_cli

    cfg = tyro.cli(BatchConfig, args=argv)
    run_cli(lambda: run_batch(cfg.cells(), batch_dir=cfg.batch_dir or cfg.default_batch_dir))


if __name__ == "__main__":
    main()
