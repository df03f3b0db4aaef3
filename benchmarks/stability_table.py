"""The learner's stability, per variant: how much its deterministic evaluations swing.

    python stability_table.py ../results/stability60k [--from-step 30000] [--name NAME]

Reads ``<root>/<variant>/<env>/real-reward/s<seed>/metrics.jsonl`` (``stability_search.sh``
writes them, an evaluation every 2k steps) and prints, per variant and seed, over the
evaluations from ``--from-step`` on: their mean, how many fell (an episode length under 500
steps, the mean of the evaluation's episodes), the mean absolute change from one evaluation to
the next, and the final return (the mean of the last three). Writes the numbers to
``results/<name>.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import save

from gapref.metrics import EVAL_LENGTH, EVAL_MEAN
from gapref.rundir import read_metrics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path)
    parser.add_argument("--from-step", type=int, default=30_000)
    parser.add_argument("--name", default=None)
    args = parser.parse_args()
    table: dict[str, dict[str, dict[str, float]]] = {}
    print("| variant | seed | mean | falls | swing | final |")
    print("| --- | --- | --- | --- | --- | --- |")
    for metrics in sorted(args.root.glob("*/*/real-reward/s*/metrics.jsonl")):
        variant, seed = metrics.parents[3].name, metrics.parent.name
        rows = [r for r in read_metrics(metrics) if EVAL_MEAN in r]
        late = [r for r in rows if r["step"] >= args.from_step]
        if len(late) < 2:
            continue
        returns = np.array([r[EVAL_MEAN] for r in late])
        lengths = np.array([r[EVAL_LENGTH] for r in late])
        entry = {
            "evaluations": len(late),
            "mean": float(returns.mean()),
            "falls": int((lengths < 500).sum()),
            "swing": float(np.abs(np.diff(returns)).mean()),
            "final": float(np.mean([r[EVAL_MEAN] for r in rows[-3:]])),
            "last_step": int(rows[-1]["step"]),
        }
        table.setdefault(variant, {})[seed] = entry
        print(
            f"| {variant} | {seed} | {entry['mean']:.0f} | {entry['falls']} of {len(late)} "
            f"| {entry['swing']:.0f} | {entry['final']:.0f} (to {entry['last_step']}) |"
        )
    name = args.name or f"{args.root.name}/stability"
    print(f"written: {save(name, {'from_step': args.from_step, 'variants': table})}")


if __name__ == "__main__":
    main()
