"""Whether a stricter trust rule would have refused the discriminators that went wrong: the
router's rule (cross-validated accuracy >= ``trust_accuracy``) replayed beside lower
confidence bounds on that accuracy, on every discriminator fit of finished GAN-assisted runs.

Each fit a run made (every round before trust, and each fine-tune) left in its metrics the
cross-validated accuracy on the person's labels (``gan/heldout_accuracy``), the person's
labels so far, and, on 200 fresh pairs right after the fit, the GAN-test (the
discriminator's agreement with the true return). A rule looks only at the first two; the
GAN-test says whether trusting that fit was right. Per rule: the fits it trusts, the share of
those whose GAN-test was under ``--bad`` (a trust that should not have been), and the fits
it refuses whose GAN-test was at least ``--good`` (answers lost). The count under the bound
is the person's labels at the fit: every decided label is predicted once out of fold, so it
over-counts by the "equal" answers (~10% of a simulated person's).

The replay is per fit, not per run: after a run's own trust there are no further fits to
judge until a fine-tune, so it says how well each rule's signal tells a good fit from a bad
one, not what a run under it would have done.

    python benchmarks/trust_replay.py results/grid100k/*/gan-*/s* [--bad 0.6] [--good 0.7]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.feedback.router import RouterConfig
from gapref.metrics import GAN_ORACLE_ACCURACY, GAN_PROSPECTIVE, labels_key
from gapref.rundir import read_metrics

HELDOUT = "gan/heldout_accuracy"
PERSON_LABELS = labels_key("simulated_human")


def wilson_lower(accuracy: float, n: int, z: float) -> float:
    """The Wilson score interval's lower end for ``accuracy`` over ``n`` trials."""
    if n <= 0:
        return 0.0
    denom = 1 + z * z / n
    centre = accuracy + z * z / (2 * n)
    spread = z * math.sqrt(accuracy * (1 - accuracy) / n + z * z / (4 * n * n))
    return (centre - spread) / denom


def fits(run: Path) -> list[tuple[float, int, float, float]]:
    """(cross-validated accuracy, person labels, GAN-test, prospective agreement: NaN in runs
    older than it or before the first fit) of each fit ``run`` made."""
    out = []
    for row in read_metrics(run / "metrics.jsonl"):
        h, g, n = row.get(HELDOUT), row.get(GAN_ORACLE_ACCURACY), row.get(PERSON_LABELS)
        if h is None or g is None or n is None or not math.isfinite(h):
            continue
        ahead = row.get(GAN_PROSPECTIVE)
        out.append((float(h), int(n), float(g), float("nan") if ahead is None else float(ahead)))
    return out


def main() -> None:
    trust = RouterConfig().trust_accuracy
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="GAN-assisted run directories")
    parser.add_argument("--bad", type=float, default=0.6, help="GAN-test under this: bad trust")
    parser.add_argument("--good", type=float, default=0.7, help="GAN-test at least this: good")
    parser.add_argument("--name", default="trust_replay", help="results file name")
    args = parser.parse_args()
    missing = [str(r) for r in args.runs if not (r / "metrics.jsonl").is_file()]
    if missing:
        parser.error(f"no metrics.jsonl in {', '.join(missing)}; pass run directories")

    events = [(str(run), *fit) for run in args.runs for fit in fits(run)]
    if not events:
        parser.error("none of these runs fitted a discriminator (no gan/heldout_accuracy)")
    # <out>/<env>/<method>/s<seed>, as `gapref reproduce` lays runs out.
    envs = sorted({Path(e[0]).parent.parent.name for e in events})
    table = {
        env: replay([e for e in events if Path(e[0]).parent.parent.name == env], args, trust)
        for env in envs
    }
    if len(envs) > 1:
        table["all"] = replay(events, args, trust)
    out = {
        "runs": [str(r) for r in args.runs],
        "bad": args.bad,
        "good": args.good,
        "fits": [
            {
                "run": r,
                "heldout": a,
                "person_labels": k,
                "gan_test": t,
                "prospective": None if math.isnan(f) else f,
            }
            for r, a, k, t, f in events
        ],
        "rules": table,
    }
    print(f"saved {save(args.name, out)}")


def replay(
    events: list[tuple[str, float, int, float, float]], args: argparse.Namespace, trust: float
) -> dict[str, dict[str, object]]:
    """Print and return each rule's trusts, bad trusts and good fits refused on ``events``."""
    h = np.array([e[1] for e in events])
    n = np.array([e[2] for e in events])
    g = np.array([e[3] for e in events])
    runs = {e[0] for e in events}
    envs = {Path(e[0]).parent.parent.name for e in events}
    corr = np.corrcoef(h, g)[0, 1] if len(events) > 1 else float("nan")

    rules: dict[str, np.ndarray] = {f"accuracy >= {trust} (router)": h >= trust}
    for z, bound in ((1.0, 0.6), (1.0, 0.65), (1.645, 0.6)):
        lower = np.array([wilson_lower(a, k, z) for a, k in zip(h, n, strict=True)])
        rules[f"Wilson(z={z}) lower >= {bound}"] = lower >= bound

    print(
        f"{'/'.join(sorted(envs)) if len(envs) == 1 else 'all'}: {len(events)} fits from "
        f"{len(runs)} runs; GAN-test after the fit: "
        f"{np.mean(g >= args.good):.0%} at least {args.good}, {np.mean(g < args.bad):.0%} "
        f"under {args.bad}; corr(cross-validated, GAN-test) = {corr:.2f}"
    )
    table = {}
    for name, trusts in rules.items():
        k = int(trusts.sum())
        bad = int((trusts & (g < args.bad)).sum())
        lost = int((~trusts & (g >= args.good)).sum())
        table[name] = {
            "trusts": k,
            "bad_trusts": bad,
            "good_refused": lost,
            "gan_test_when_trusted": float(g[trusts].mean()) if k else None,
        }
        mean = f"{g[trusts].mean():.3f}" if k else "-"
        print(
            f"  {name:32s} trusts {k:3d}, of them GAN-test < {args.bad}: {bad:2d}; "
            f"refused with GAN-test >= {args.good}: {lost:2d}; mean GAN-test trusted {mean}"
        )
    # The person's new batch scored before the fit (runs since gan/prospective_agreement):
    # the same share as the GAN-test, on the policy's recent states, but a few labels each.
    f = np.array([e[4] for e in events])
    known = np.isfinite(f)
    if known.sum() >= 5:
        ahead = np.corrcoef(f[known], g[known])[0, 1]
        print(f"  prospective agreement: {known.sum()} fits, corr with GAN-test {ahead:.2f}")
        table["prospective"] = {"fits": int(known.sum()), "corr_gan_test": float(ahead)}

    # The fit that first passed the router's bar, per run: tried every round on a few dozen
    # labels, a bar is passed by chance as well as by skill.
    first = {}
    for e in events:
        if e[1] >= trust and e[0] not in first:
            first[e[0]] = e
    if first:
        cv = np.mean([e[1] for e in first.values()])
        test = np.mean([e[3] for e in first.values()])
        print(
            f"  first trust of each run ({len(first)} runs): cross-validated {cv:.3f}, "
            f"GAN-test {test:.3f}"
        )
        table["first_trust"] = {"runs": len(first), "heldout": float(cv), "gan_test": float(test)}
    return table


if __name__ == "__main__":
    main()
