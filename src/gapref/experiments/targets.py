"""What a grid says about the preference methods' aims, beside Table 1.

For each env: every method's final return as a share of real-reward's (when the grid has
real-reward) and its reward model's agreement with the true return (what the labels taught
it, whoever gave them); for the GAN-assisted methods, the share of labels the discriminator
gave (the person's time saved against labeling every query, at the same seconds a label),
the lowest GAN-test after trust, and the rounds where it fell below :data:`GAN_TEST_FLOOR`
with no fine-tune in that round or the :data:`FINETUNE_WITHIN` after it. Then, per env,
the targets themselves (:func:`verdict_lines`): each with its figure and whether it is met,
open (a compared row has fewer than :data:`SEEDS_NEEDED` finished seeds) or, for a
comparison of two rows, inside the seeds' noise.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from gapref.experiments.markdown import markdown_table
from gapref.metrics import GAN_FINETUNE, GAN_ORACLE_ACCURACY, GAN_TRUSTED

GAN_TEST_FLOOR = 0.7
"""The GAN-test (the discriminator's accuracy against the true return) it should stay above."""
FINETUNE_WITHIN = 3
"""Rounds after a drop below the floor within which a fine-tune should follow."""
SEEDS_NEEDED = 3
"""Finished seeds a row needs before a target that reads it is judged."""
GAN = "gan-50"
"""The row the return and time targets are about: the discriminator with <= 100 person labels."""
SHARE_TARGETS = {GAN: 0.70, "oracle-700": 0.85}
"""Row: the share of real-reward's final return it should reach."""
BEATS_TARGETS = ("human-345", "human-100", "surf")
"""Rows gan-50's final return should reach: 700 person labels, then the same person budget
without a discriminator and with SURF's pseudo-labels."""
TIME_SAVED_TARGET = 0.95
"""gan-50's share of the labels given by the discriminator (the paper reports 99.8%)."""


def gan_test_after_trust(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The GAN-test of a run's rounds from the first trusted one on: ``min`` (None before
    trust), ``rounds`` after trust, and ``misses``: rounds below the floor with no fine-tune
    in that round or the next :data:`FINETUNE_WITHIN` (a drop in the last rounds of a run is
    counted only if the run had those rounds to fine-tune in)."""
    rounds = [row for row in rows if row.get(GAN_ORACLE_ACCURACY) is not None]
    first = next((i for i, row in enumerate(rounds) if row.get(GAN_TRUSTED)), None)
    if first is None:
        return {"min": None, "rounds": 0, "misses": 0}
    after = rounds[first:]
    misses = 0
    for i, row in enumerate(after):
        if float(row[GAN_ORACLE_ACCURACY]) >= GAN_TEST_FLOOR:
            continue
        window = after[i : i + FINETUNE_WITHIN + 1]
        if len(window) == FINETUNE_WITHIN + 1 and not any(r.get(GAN_FINETUNE) for r in window):
            misses += 1
    return {
        "min": min(float(row[GAN_ORACLE_ACCURACY]) for row in after),
        "rounds": len(after),
        "misses": misses,
    }


def time_saved(human_labels: float, discriminator_labels: float) -> float | None:
    """The share of the labels the discriminator gave: the person's time saved against
    answering every query themselves; None for a run without discriminator labels."""
    total = human_labels + discriminator_labels
    return discriminator_labels / total if discriminator_labels and total else None


def _seeds(answers: Sequence[Mapping[str, Any]], key: str) -> str:
    """Per seed, ``key`` of each run's answers
    (:func:`gapref.experiments.gan_section.discriminator_answers`; "—" where none)."""
    return ", ".join(f"{a[key]:.2f}" for a in answers if a.get(key) is not None) or "—"


def _pair(answers: Sequence[Mapping[str, Any]], key: str, against: str) -> str:
    """The mean over seeds of ``key`` and of ``against``, as "0.71 vs 0.69"."""
    both = [(a[key], a[against]) for a in answers if a.get(key) is not None]
    if not both:
        return "—"
    mine = sum(b[0] for b in both) / len(both)
    theirs = [b[1] for b in both if b[1] is not None]
    return f"{mine:.2f} vs {sum(theirs) / len(theirs):.2f}" if theirs else f"{mine:.2f}"


def _percent(value: float | None) -> str:
    return "—" if value is None else f"{value:.1%}"


def reference_of(cells: Mapping[str, Any]) -> str:
    """The row every other is a share of: behaviour-reward in a grid that teaches a behaviour
    (``--extra behaviour=...``), else real-reward."""
    return "behaviour-reward" if "behaviour-reward" in cells else "real-reward"


def targets_lines(summary: Mapping[str, Any]) -> list[str]:
    """The "Against the reference" section of ``table.md``; [] when it would be empty."""
    lines: list[str] = []
    for env in summary["envs"]:
        cells = summary["cells"][env]
        ceiling = reference_of(cells)
        reference = (cells.get(ceiling) or {}).get("final_return_mean")
        rows, fitted = [], False
        for method, cell in cells.items():
            runs = list(cell["runs"].values())
            share = same_seed_share(cell, cells.get(ceiling))
            saved = [r["time_saved"] for r in runs if r["time_saved"] is not None]
            taught = [r["reward_accuracy"] for r in runs if r.get("reward_accuracy") is not None]
            tests = [r["gan_test"] for r in runs if r["gan_test"]["min"] is not None]
            answers = [r.get("answers") or {} for r in runs]
            lengths = [r["final_length"] for r in runs if r.get("final_length") is not None]
            fitted = fitted or bool(taught)
            unfinished = len(cell.get("unfinished", []))
            rows.append(
                [
                    method,
                    _percent(share) + (f" ({unfinished} unfinished)" if unfinished else ""),
                    ", ".join(f"{steps:.0f}" for steps in lengths) or "—",
                    f"{sum(taught) / len(taught):.2f}" if taught else "—",
                    _percent(sum(saved) / len(saved)) if saved else "—",
                    ", ".join(f"{t['min']:.2f}" for t in tests) or "—",
                    str(sum(t["misses"] for t in tests)) if tests else "—",
                    _pair(answers, "right", "reward_model_right"),
                    _seeds(answers, "right_where_disagrees"),
                ]
            )
        if reference is None and not fitted:
            continue
        header = [
            "method",
            f"return / {ceiling}'s",
            "episode steps at the end, per seed",
            "reward model vs true return",
            "person's time saved",
            "lowest GAN-test after trust, per seed",
            f"drops below {GAN_TEST_FLOOR} without a fine-tune within {FINETUNE_WITHIN} rounds",
            "its answers right, against the reward model's order of them",
            "its answers right where they differ from the reward model's, per seed",
        ]
        lines += [f"### {env}", "", *markdown_table(header, rows), ""]
    if not lines:
        return []
    intro = (
        "The final return's mean as a share of real-reward's (behaviour-reward's, for a "
        "behaviour) on the same env and the seeds both rows ran; each seed's "
        "episode length over the same last evaluations (a policy that falls ends early, so "
        "on Hopper and Walker2d a return says little without it); the reward "
        "model's agreement with the true return on 200 fresh pairs, the mean over its fits "
        "and seeds; the share of "
        "labels the discriminator gave (the person's time saved against answering every query, "
        "at the same seconds a label), the mean over seeds; the GAN-test (the discriminator's "
        "accuracy against the true return on fresh pairs) from the first trusted round on; "
        "how often the discriminator's own answers ordered their pairs as the true return "
        "does, beside how often the reward model (before learning from them) already did, and "
        "how often it was right where the two differ, the only answers that change what the "
        "reward model orders (under 0.5: they teach it the wrong order), each round weighted "
        "by its answers."
    )
    return ["## Against the reference", "", intro, "", *lines]


def _finals(cell: Mapping[str, Any] | None) -> dict[int, float] | str:
    """A row's final return per finished seed once :data:`SEEDS_NEEDED` seeds have finished,
    else why it cannot be judged yet."""
    if cell is None:
        return "not in the grid"
    finished = {
        int(seed): float(ret)
        for seed, ret in zip(cell["seeds"], cell["final_returns"], strict=True)
        if seed not in cell.get("unfinished", [])
    }
    if len(finished) < SEEDS_NEEDED:
        return f"{len(finished)} of {SEEDS_NEEDED} seeds finished"
    return finished


def _on_shared_seeds(
    mine: dict[int, float], theirs: dict[int, float]
) -> tuple[list[float], list[float]] | str:
    """Both rows' returns on the seeds both finished (a comparison is on the same seeds),
    or why there are too few of them."""
    seeds = sorted(set(mine) & set(theirs))
    if len(seeds) < SEEDS_NEEDED:
        return f"{len(seeds)} shared seeds of {SEEDS_NEEDED}"
    return [mine[s] for s in seeds], [theirs[s] for s in seeds]


def same_seed_share(
    cell: Mapping[str, Any] | None, reference: Mapping[str, Any] | None
) -> float | None:
    """A row's mean final return over the reference row's, both on the seeds they share
    (finished or not); None without any."""
    if not cell or not reference:
        return None
    mine = dict(zip(cell["seeds"], cell["final_returns"], strict=True))
    theirs = dict(zip(reference["seeds"], reference["final_returns"], strict=True))
    seeds = sorted(set(mine) & set(theirs))
    if not seeds:
        return None
    ref = sum(theirs[s] for s in seeds) / len(seeds)
    return (sum(mine[s] for s in seeds) / len(seeds)) / ref if ref else None


def _mean_std(values: Sequence[float]) -> str:
    mean = sum(values) / len(values)
    std = (sum((v - mean) ** 2 for v in values) / len(values)) ** 0.5
    return f"{mean:.1f} ± {std:.1f}"


def _share_row(cells: Mapping[str, Any], method: str, floor: float) -> list[str]:
    ceiling = reference_of(cells)
    target = f"{method} ≥ {floor:.0%} of {ceiling}'s return"
    mine_by_seed, reference_by_seed = _finals(cells.get(method)), _finals(cells.get(ceiling))
    if isinstance(mine_by_seed, str) or isinstance(reference_by_seed, str):
        why = (
            f"{method}: {mine_by_seed}"
            if isinstance(mine_by_seed, str)
            else f"{ceiling}: {reference_by_seed}"
        )
        return [target, "—", f"open ({why})"]
    shared = _on_shared_seeds(mine_by_seed, reference_by_seed)
    if isinstance(shared, str):
        return [target, "—", f"open ({shared})"]
    mine, reference = shared
    share = (sum(mine) / len(mine)) / (sum(reference) / len(reference))
    figure = f"{_mean_std(mine)} against {_mean_std(reference)}: {share:.0%}"
    return [target, figure, "met" if share >= floor else "not met"]


def _beats_row(cells: Mapping[str, Any], method: str, other: str) -> list[str]:
    """``method``'s mean return against ``other``'s; separated when the seeds' ranges do not
    meet, else inside the noise."""
    target = f"{method} ≥ {other}"
    mine_by_seed, theirs_by_seed = _finals(cells.get(method)), _finals(cells.get(other))
    if isinstance(mine_by_seed, str) or isinstance(theirs_by_seed, str):
        why = (
            f"{method}: {mine_by_seed}"
            if isinstance(mine_by_seed, str)
            else f"{other}: {theirs_by_seed}"
        )
        return [target, "—", f"open ({why})"]
    shared = _on_shared_seeds(mine_by_seed, theirs_by_seed)
    if isinstance(shared, str):
        return [target, "—", f"open ({shared})"]
    mine, theirs = shared
    met = sum(mine) / len(mine) >= sum(theirs) / len(theirs)
    separated = min(mine) > max(theirs) or max(mine) < min(theirs)
    verdict = ("met" if met else "not met") + (
        ", separated" if separated else ", inside the noise (the seeds' ranges meet)"
    )
    return [target, f"{_mean_std(mine)} against {_mean_std(theirs)}", verdict]


def _finished_runs(cell: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    return [run for run in cell["runs"].values() if run["done"]]


def _gan_test_row(method: str, cell: Mapping[str, Any]) -> list[str] | None:
    """Every trusted seed's GAN-test stays >= the floor, or a fine-tune follows a drop; None
    for a row whose discriminator was never trusted (or that has none)."""
    if not any(run["gan_test"]["min"] is not None for run in cell["runs"].values()):
        return None
    target = (
        f"{method}: GAN-test ≥ {GAN_TEST_FLOOR} after trust, or a fine-tune within "
        f"{FINETUNE_WITHIN} rounds of a drop"
    )
    runs = _finished_runs(cell)
    if len(runs) < SEEDS_NEEDED:
        return [target, "—", f"open ({len(runs)} of {SEEDS_NEEDED} seeds finished)"]
    tests = [run["gan_test"] for run in runs if run["gan_test"]["min"] is not None]
    misses = sum(t["misses"] for t in tests)
    lowest = ", ".join(f"{t['min']:.2f}" for t in tests)
    figure = (
        f"lowest {lowest} ({len(tests)} of {len(runs)} seeds trusted); "
        f"{misses} drop{'s' if misses != 1 else ''} without a fine-tune"
    )
    return [target, figure, "met" if misses == 0 else "not met"]


def _time_saved_row(cell: Mapping[str, Any]) -> list[str]:
    target = f"{GAN}: the person's time saved ≥ {TIME_SAVED_TARGET:.0%}"
    runs = _finished_runs(cell)
    if len(runs) < SEEDS_NEEDED:
        return [target, "—", f"open ({len(runs)} of {SEEDS_NEEDED} seeds finished)"]
    saved = [run["time_saved"] or 0.0 for run in runs]  # None: the discriminator gave none
    mean = sum(saved) / len(saved)
    figure = f"{_percent(mean)} (per seed {', '.join(_percent(x) for x in saved)})"
    return [target, figure, "met" if mean >= TIME_SAVED_TARGET else "not met"]


def verdict_lines(summary: Mapping[str, Any]) -> list[str]:
    """The "Targets" section of ``table.md``: per env that ran gan-50 or oracle-700, each
    target's figure and verdict; [] when no env did."""
    lines: list[str] = []
    for env in summary["envs"]:
        cells = summary["cells"][env]
        rows: list[list[str]] = []
        if GAN in cells:
            rows.append(_share_row(cells, GAN, SHARE_TARGETS[GAN]))
            rows += [_beats_row(cells, GAN, other) for other in BEATS_TARGETS]
        rows += [
            _share_row(cells, m, floor)
            for m, floor in SHARE_TARGETS.items()
            if m != GAN and m in cells
        ]
        for method, cell in cells.items():
            row = _gan_test_row(method, cell)
            if row is not None:
                rows.append(row)
        if GAN in cells:
            rows.append(_time_saved_row(cells[GAN]))
        if rows:
            lines += [f"### {env}", "", *markdown_table(["target", "figure", "verdict"], rows), ""]
    if not lines:
        return []
    intro = (
        "The GAN-assisted method's targets at the grid's steps, each judged once the rows it "
        f"reads have {SEEDS_NEEDED} finished seeds: returns are the final return's mean ± std "
        "over seeds; a comparison of two rows is separated only when their seeds' ranges do not "
        "meet."
    )
    return ["## Targets", "", intro, "", *lines]
