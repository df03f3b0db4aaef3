"""How right were a run's labels, by round and by who gave them, against the true return?

Reads each run's preference store (read-only) and, for every feedback round, scores the
person's labels and the discriminator's answers against the true return of the two segments
(pairs of equal return, "equal" and "can't compare" answers left out). Also counts the
person's labels on pairs where one segment ends in a fall and the other does not (a fallen
segment is padded by holding its last state with the zero action,
:meth:`gapref.data.replay.ReplayBuffer._segment`): how often the fallen one had the higher true
return, and how often the person preferred it. Runs from before the
``gan/answered_accuracy`` metric have no other record of how right the discriminator's
answers were; newer runs log it each round beside the reward model's view of the same pairs.

    python benchmarks/discriminator_answers.py results/grid100k/Hopper-v5/gan-50/s0 [...] \
        [--name discriminator_answers]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.data.store import PreferenceStore
from gapref.rundir import RunDir
from gapref.types import HUMAN_SOURCES, Segment


def fell(segment: Segment) -> bool:
    """Whether a segment ends in a fall: its last step holds the state before it with the zero
    action (the replay buffer's padding)."""
    return bool(np.all(segment.act[-1] == 0) and np.all(segment.obs[-1] == segment.obs[-2]))


def run_answers(run_dir: Path) -> tuple[dict[str, int], list[dict[str, object]]]:
    """The person's labels on pairs where one segment fell (module docstring), and per round:
    labels by source (person, discriminator), how many and the share right."""
    store_path = RunDir(run_dir).prefs
    if not store_path.exists():
        raise SystemExit(f"{run_dir} has no preference store ({store_path.name}); give a run dir.")
    with PreferenceStore(store_path, readonly=True) as store:
        segments: dict[int, Segment] = {}

        def segment(segment_id: int) -> Segment:  # decoded once, however many queries show it
            if segment_id not in segments:
                segments[segment_id] = store.segment(segment_id)
            return segments[segment_id]

        right: dict[tuple[int, str], list[bool]] = {}
        falls = {"one_fell": 0, "fallen_higher_return": 0, "person_preferred_fallen": 0}
        for entry in store.label_history():
            p, seg1, seg2 = entry["p"], int(entry["seg1"]), int(entry["seg2"])  # type: ignore[call-overload]
            if not entry["active"] or p is None or p == 0.5:
                continue
            first, second = segment(seg1), segment(seg2)
            diff = first.true_return - second.true_return
            if diff == 0:
                continue
            who = "person" if entry["source"] in HUMAN_SOURCES else str(entry["source"])
            first_fell, second_fell = fell(first), fell(second)
            if who == "person" and first_fell != second_fell:
                falls["one_fell"] += 1
                falls["fallen_higher_return"] += int((diff > 0) == first_fell)
                falls["person_preferred_fallen"] += int((float(p) > 0.5) == first_fell)  # type: ignore[arg-type]
            key = (int(entry["round"]), who)  # type: ignore[call-overload]
            right.setdefault(key, []).append((float(p) > 0.5) == (diff > 0))  # type: ignore[arg-type]
    rounds = sorted({r for r, _ in right})
    return falls, [
        {
            "round": r,
            **{
                f"{who}_{what}": value
                for who in ("person", "discriminator")
                if (r, who) in right
                for what, value in (
                    ("labels", len(right[(r, who)])),
                    ("right", float(np.mean(right[(r, who)]))),
                )
            },
        }
        for r in rounds
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories")
    parser.add_argument("--name", default="discriminator_answers", help="results file name")
    args = parser.parse_args()
    out = {}
    for run in args.runs:
        falls, rows = run_answers(run)
        out[str(run)] = {"falls": falls, "rounds": rows}
        print(run)
        for row in rows:
            cells = [
                f"{who} {row[f'{who}_right']:.2f} of {row[f'{who}_labels']}"
                for who in ("person", "discriminator")
                if f"{who}_labels" in row
            ]
            print(f"  round {row['round']}: " + ", ".join(cells))
        answered = [
            (r["discriminator_labels"], r["discriminator_right"])
            for r in rows
            if "discriminator_labels" in r
        ]
        if answered:
            n = sum(k for k, _ in answered)
            print(f"  discriminator over the run: {sum(k * a for k, a in answered) / n:.2f} of {n}")
        print(
            f"  person's labels on pairs where one segment fell: {falls['one_fell']}; the fallen"
            f" one's true return higher in {falls['fallen_higher_return']}, the person preferred"
            f" it in {falls['person_preferred_fallen']}"
        )
    print(f"saved {save(args.name, {'runs': out})}")


if __name__ == "__main__":
    main()
