"""How often a teacher's labels order their pairs as the true return does, over a run.

human-345 and oracle-700 ask the same queries on the same schedule; their rows differ only in
who answers. This reads finished runs' preference stores (read-only, nothing is fitted) and,
for each run, splits its teacher labels (the person's or the oracle's; not the
discriminator's) into ``--parts`` consecutive parts in label order and reports per part:

- ``agrees``: the share of decided answers (not "equal") on pairs of unequal true return
  whose preferred segment has the higher true return;
- ``equal``: the share of answers that were "equal" (p = 0.5);
- ``median_gap``: the median |true return difference| of the part's pairs (how hard the
  pairs were: the policy's segments grow apart or together as it learns).

    python benchmarks/label_agreement.py results/grid100k/HalfCheetah-v5/human-345/s0 \\
        results/grid100k/HalfCheetah-v5/oracle-700/s0 [--parts 4] [--name label_agreement]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]
from label_noise import labeled_with_truth  # type: ignore[import-not-found]

TEACHER_SOURCES = ("human", "simulated_human", "oracle")


def describe(p: np.ndarray, diff: np.ndarray, parts: int) -> list[dict[str, float | int]]:
    out: list[dict[str, float | int]] = []
    for idx in np.array_split(np.arange(len(p)), parts):
        pi, di = p[idx], diff[idx]
        decided = (pi != 0.5) & (di != 0)
        agrees = np.mean((pi[decided] > 0.5) == (di[decided] > 0)) if decided.any() else np.nan
        out.append(
            {
                "labels": int(len(idx)),
                "agrees": round(float(agrees), 3),
                "equal": round(float(np.mean(pi == 0.5)), 3),
                "median_gap": round(float(np.median(np.abs(di))), 1),
            }
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", type=Path, nargs="+", help="finished run directories")
    parser.add_argument("--parts", type=int, default=4, help="consecutive parts of each run")
    parser.add_argument("--name", default="label_agreement", help="results file name")
    args = parser.parse_args()
    if args.parts < 1:
        parser.error(f"--parts {args.parts} is too few; it must be an integer >= 1")
    results: dict[str, object] = {}
    for run in args.runs:
        data, diff = labeled_with_truth(run, TEACHER_SOURCES)
        p = data.p.astype(np.float64)
        if len(p) < args.parts:
            raise SystemExit(f"{run} has {len(p)} teacher labels, fewer than --parts {args.parts}")
        rows = describe(p, diff, args.parts)
        overall = describe(p, diff, 1)[0]["agrees"]
        results[str(run)] = {"labels": int(len(p)), "agrees": overall, "parts": rows}
        print(
            f"{run}: {len(p)} labels, agree {overall:.3f}; by part: "
            + ", ".join(f"{r['agrees']:.2f} (equal {r['equal']:.2f})" for r in rows)
        )
    path = save(args.name, {"parts": args.parts, "runs": results})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
