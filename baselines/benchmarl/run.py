"""``python -m baselines.benchmarl.run algorithm=mappo task=formation/paper_2 [overrides]``: BenchMARL's own
``benchmarl.run`` (Hydra), with the formation tasks registered and this package's configs on Hydra's search path.

Any BenchMARL override works as with ``benchmarl.run``, e.g. ``seed=1 experiment.max_n_iters=100
task.condition=wind experiment.save_folder=runs/mappo``.
"""

from __future__ import annotations

import sys

import baselines.benchmarl  # noqa: F401  (torchrl compatibility, before benchmarl)
from baselines.benchmarl.task import CONF_DIR, register


def main(argv: list[str] | None = None) -> None:
    args = list(sys.argv[1:] if argv is None else argv)
    register()
    if not any(a.startswith("hydra.searchpath=") for a in args):
        args.append(f"hydra.searchpath=[file://{CONF_DIR}]")
    from benchmarl.run import hydra_experiment

    sys.argv = [sys.argv[0], *args]
    hydra_experiment()


if __name__ == "__main__":
    main()
