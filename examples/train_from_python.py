"""gapref from Python: build a config, train, read the metrics and the labels.

    python examples/train_from_python.py [OUT]     # OUT: a new run directory

A tiny run (1,200 env steps of Hopper-v5, the oracle teacher, small networks): it finishes
within a minute on one CPU core, most of it JAX compiling the updates, and teaches nothing
yet. Drop the small settings and raise ``steps`` for a real run.
"""

from __future__ import annotations

import sys
from pathlib import Path

from gapref.config import train_config
from gapref.data.store import PreferenceStore
from gapref.export import export_labels
from gapref.jaxsetup import configure_jax
from gapref.metrics import EVAL_MEAN, FEEDBACK_ROUND, LABELS_TOTAL, ORACLE_ACCURACY
from gapref.rundir import RunDir, read_metrics
from gapref.train import RunSummary, run
from gapref.validate import validate_train

#: Settings that make the run tiny, by their flag names (``--learning-starts`` is
#: ``learning_starts``). Rounds come at 400, 800 and 1200 env steps: 20 + 10 + 10 labels.
TINY = dict(
    num_envs=2,
    learning_starts=400,
    labels_initial=20,
    labels_per_round=10,
    feedback_every=400,
    segment_length=20,
    eval_every=600,
    eval_episodes=1,
    log_every=200,
    nets="tiny",  # every network 32 32
    progress=False,
)


def main(out: Path, steps: int = 1_200) -> RunSummary:
    configure_jax(threads=1)  # before JAX computes anything: one XLA thread, compile cache

    # --- a config: the defaults, then the presets that method (and nets, learner) name, then
    # the settings given; the same as `gapref train --env Hopper-v5 --method synthetic-175 ...`
    cfg = train_config(env="Hopper-v5", method="synthetic-175", steps=steps, out=out, **TINY)
    validate_train(cfg)  # a value it does not accept: ConfigError, one sentence

    # --- train: writes config.json, metrics.jsonl, prefs.sqlite and checkpoints/ under out
    summary = run(cfg)
    print(f"final true return {summary.final_return:.1f}, labels {summary.labels}")

    # --- the metrics: one dict per log step; the keys are constants in gapref.metrics
    rows = read_metrics(RunDir(out).metrics)
    for row in rows:
        if EVAL_MEAN in row:
            print(f"step {row['step']:>5}: evaluation return {row[EVAL_MEAN]:.1f}")
        if FEEDBACK_ROUND in row:
            print(
                f"step {row['step']:>5}: round {row[FEEDBACK_ROUND]}, {row[LABELS_TOTAL]} labels, "
                f"reward model orders {row[ORACLE_ACCURACY]:.2f} of fresh pairs right"
            )

    # --- the labels: the store, read-only (safe while a run trains), or a copy as CSV
    with PreferenceStore(RunDir(out).prefs, readonly=True) as store:
        counts = store.label_counts()  # active labels by source
        pairs = store.labeled_pairs()  # the trainable ones as arrays
    print("labels by source:", {source: n for source, n in counts.items() if n})
    print(f"{len(pairs)} pairs: obs1 {pairs.obs1.shape} (pairs, steps, obs), p {pairs.p[:5]} ...")
    written = export_labels(out, out / "labels.csv", "csv")
    print(f"{written.labels} labels written to {written.path}")
    return summary


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/from-python"))
