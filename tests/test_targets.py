"""The GAN-assisted method's aims read off a grid: the GAN-test after trust, the time saved."""

from __future__ import annotations

from gapref.experiments.gan_section import discriminator_answers
from gapref.experiments.targets import (
    gan_test_after_trust,
    targets_lines,
    time_saved,
    verdict_lines,
)


def rounds(*entries: tuple[float, bool, bool]) -> list[dict]:
    """Metrics rows of feedback rounds, (GAN-test, trusted, fine-tune) each, between rows
    of other metrics that the reading must skip."""
    rows: list[dict] = [{"step": 0, "rollout/steps_per_second": 50.0}]
    for i, (accuracy, trusted, finetune) in enumerate(entries, start=1):
        rows.append(
            {
                "step": 1000 * i,
                "gan/oracle_accuracy": accuracy,
                "gan/trusted": trusted,
                "gan/finetune": finetune,
            }
        )
        rows.append({"step": 1000 * i, "eval/return_mean": 100.0})
    return rows


def test_a_drop_after_trust_counts_only_without_a_fine_tune_within_three_rounds() -> None:
    before_trust = (0.4, False, False)  # low before trust: not the router's to answer for
    fine = (0.8, True, False)
    # A drop at round 3 with a fine-tune two rounds later: caught.
    caught = rounds(before_trust, fine, (0.5, True, False), fine, (0.75, True, True), fine)
    assert gan_test_after_trust(caught) == {"min": 0.5, "rounds": 5, "misses": 0}
    # The same drop with no fine-tune in it or the three rounds after: one miss.
    missed = rounds(before_trust, fine, (0.5, True, False), fine, fine, fine, fine)
    assert gan_test_after_trust(missed)["misses"] == 1
    # A drop in the run's last round had no rounds left to fine-tune in: not a miss.
    late = rounds(fine, fine, (0.6, True, False))
    assert gan_test_after_trust(late) == {"min": 0.6, "rounds": 3, "misses": 0}
    # Never trusted: nothing to judge.
    assert gan_test_after_trust(rounds(before_trust, before_trust))["min"] is None


def test_time_saved_is_the_discriminators_share_of_the_labels() -> None:
    assert time_saved(100, 900) == 0.9
    assert time_saved(700, 0) is None and time_saved(0, 0) is None


def test_the_section_compares_each_method_with_real_reward_on_its_env() -> None:
    def run(
        saved: float | None,
        low: float | None,
        misses: int,
        taught: float | None,
        right=None,
        steps: float | None = None,
    ) -> dict:
        gan_test = {"min": low, "rounds": 3, "misses": misses}
        answers = {"right": right, "reward_model_right": 0.7, "right_where_disagrees": 0.4}
        return {
            "time_saved": saved,
            "gan_test": gan_test,
            "reward_accuracy": taught,
            "answers": answers if right is not None else {},
            "final_length": steps,
        }

    def cell(mean: float, *runs: dict) -> dict:
        return {
            "final_return_mean": mean,
            "seeds": list(range(len(runs))),
            "final_returns": [mean] * len(runs),
            "runs": {f"s{i}": r for i, r in enumerate(runs)},
        }

    summary = {
        "envs": ["Hopper-v5"],
        "cells": {
            "Hopper-v5": {
                "real-reward": cell(2000.0, run(None, None, 0, None)),
                "gan-50": cell(
                    1500.0,
                    run(0.9, 0.72, 0, 0.8, 0.8, steps=1000.0),
                    run(0.8, 0.65, 1, 0.7, 0.6, steps=87.4),
                ),
            }
        },
    }
    text = "\n".join(targets_lines(summary))
    assert "| real-reward | 100.0% | — | — | — | — | — | — | — |" in text
    assert (
        "| gan-50 | 75.0% | 1000, 87 | 0.75 | 85.0% | 0.72, 0.65 | 1 | 0.70 vs 0.70 | 0.40, 0.40 |"
        in text
    )
    assert targets_lines({"envs": ["Hopper-v5"], "cells": {"Hopper-v5": {}}}) == []
    # Without real-reward, an env is shown only if some reward model was fitted there.
    alone = {
        "envs": ["Hopper-v5"],
        "cells": {"Hopper-v5": {"gan-50": cell(5.0, run(None, None, 0, None))}},
    }
    assert targets_lines(alone) == []
    alone["cells"]["Hopper-v5"]["gan-50"] = cell(5.0, run(None, None, 0, 0.6))
    assert "| gan-50 | — | — | 0.60 |" in "\n".join(targets_lines(alone))
    # A row with seeds still running says so: its share is not yet the row's.
    summary["cells"]["Hopper-v5"]["gan-50"]["unfinished"] = [1]
    assert "| gan-50 | 75.0% (1 unfinished) | 1000, 87 |" in "\n".join(targets_lines(summary))


def test_the_answers_are_weighed_by_how_many_each_round_gave() -> None:
    def row(total: int, right: float | None, reward: float | None, differ: float, there) -> dict:
        return {
            "step": total,
            "feedback/labels_discriminator": total,
            "gan/answered_accuracy": right,
            "gan/reward_model_on_answered": reward,
            "gan/disagreement": differ,
            "gan/disagreement_accuracy": there,
        }

    # 150 answers at 0.9, then 50 at 0.5; the reward model unfitted at the first round; the
    # first round's disagreement weighs 150 x 0.2 = 30, the second's 50 x 0.6 = 30.
    rows = [row(150, 0.9, None, 0.2, 0.8), {"step": 5}, row(200, 0.5, 0.6, 0.6, 0.2)]
    answers = discriminator_answers(rows)
    assert abs(answers["right"] - 0.8) < 1e-9
    assert abs(answers["reward_model_right"] - 0.6) < 1e-9
    assert abs(answers["right_where_disagrees"] - 0.5) < 1e-9
    # A run without these metrics (older runs, or no discriminator) has nothing to say.
    old = [{"step": 1, "feedback/labels_discriminator": 0}]
    assert discriminator_answers(old) == {
        "right": None,
        "reward_model_right": None,
        "right_where_disagrees": None,
    }


def test_each_target_is_judged_only_once_its_rows_have_three_finished_seeds() -> None:
    def run(saved: float | None, low: float | None, misses: int, done: bool) -> dict:
        gan_test = {"min": low, "rounds": 3, "misses": misses}
        return {"time_saved": saved, "gan_test": gan_test, "done": done}

    def cell(*finals: float, unfinished=(), saved=None, low=None, misses=0) -> dict:
        return {
            "final_returns": list(finals),
            "seeds": list(range(len(finals))),
            "unfinished": list(unfinished),
            "runs": {
                f"s{i}": run(saved, low, misses, i not in unfinished) for i in range(len(finals))
            },
        }

    cells = {
        "real-reward": cell(2000.0, 2000.0, 2000.0),
        # 1500 ± 0: 75% of real-reward's; above human-100 (separated), under surf (the
        # seeds' ranges meet); its discriminator missed one drop on each seed.
        "gan-50": cell(1500.0, 1500.0, 1500.0, saved=0.9, low=0.6, misses=1),
        "human-100": cell(1000.0, 1100.0, 1200.0),
        "surf": cell(1400.0, 1600.0, 2000.0),
        "human-345": cell(1000.0, 1000.0, 1000.0, unfinished=(2,)),
    }
    text = "\n".join(verdict_lines({"envs": ["Hopper-v5"], "cells": {"Hopper-v5": cells}}))
    assert (
        "| gan-50 ≥ 70% of real-reward's return | 1500.0 ± 0.0 against 2000.0 ± 0.0: 75% | met |"
        in text
    )
    assert "| gan-50 ≥ human-100 | 1500.0 ± 0.0 against 1100.0 ± 81.6 | met, separated |" in text
    assert (
        "| gan-50 ≥ surf | 1500.0 ± 0.0 against 1666.7 ± 249.4 | not met, inside the noise" in text
    )
    assert "| gan-50 ≥ human-345 | — | open (human-345: 2 of 3 seeds finished) |" in text
    assert (
        "lowest 0.60, 0.60, 0.60 (3 of 3 seeds trusted); 3 drops without a fine-tune | not met"
        in text
    )
    assert (
        "| gan-50: the person's time saved ≥ 95% | 90.0% (per seed 90.0%, 90.0%, 90.0%) | not met |"
        in text
    )
    # No oracle-700 cells: no row for its target; no gan-50 and no oracle-700: no section.
    assert "oracle-700" not in text
    assert (
        verdict_lines({"envs": ["Hopper-v5"], "cells": {"Hopper-v5": {"surf": cells["surf"]}}})
        == []
    )
    # A GAN row with a seed still running: its GAN-test and time-saved targets stay open.
    cells["gan-50"] = cell(1500.0, 1500.0, 1500.0, unfinished=(1,), saved=0.99, low=0.8)
    text = "\n".join(verdict_lines({"envs": ["Hopper-v5"], "cells": {"Hopper-v5": cells}}))
    assert "a drop | — | open (2 of 3 seeds finished) |" in text
    assert "time saved ≥ 95% | — | open (2 of 3 seeds finished) |" in text
    assert "| gan-50 ≥ human-100 | — | open (gan-50: 2 of 3 seeds finished) |" in text
    # The oracle's row against a reference with too few seeds stays open.
    few = {"real-reward": cell(2000.0), "oracle-700": cell(1800.0, 1900.0, 2000.0)}
    text = "\n".join(verdict_lines({"envs": ["Hopper-v5"], "cells": {"Hopper-v5": few}}))
    assert (
        "| oracle-700 ≥ 85% of real-reward's return | — "
        "| open (real-reward: 1 of 3 seeds finished) |" in text
    )


def test_a_behaviour_grid_shows_its_success_measure_and_measures_rows_against_its_ceiling(
    tmp_path,
) -> None:
    """Cells of a grid taught a behaviour: the table has the measure per method and env, and
    each row's share is of behaviour-reward's return."""
    import json

    from gapref.experiments.aggregate import aggregate, table_lines

    def cell(method: str, seed: int, score: float, flips: float) -> None:
        run = tmp_path / "grid" / "Hopper-v5" / method / f"s{seed}"
        run.mkdir(parents=True)
        config = {"env": "Hopper-v5", "method": method, "seed": seed, "steps": 2000}
        (run / "config.json").write_text(json.dumps(config | {"behaviour": "hopper-backflip"}))
        rows = [
            {
                "step": 1000 * i,
                "time": 1.0,
                "eval/return_mean": score,
                "eval/length_mean": 1000.0,
                "eval/measure_mean": flips,
                "eval/env_return_mean": -50.0,
            }
            for i in (1, 2, 3)
        ] + [{"step": 3000, "time": 2.0, "done": True}]
        (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))

    for seed in range(3):
        cell("behaviour-reward", seed, 2000.0, 2.5)
        cell("oracle-700", seed, 1500.0, 1.75 + seed * 0.25)
    summary = aggregate(tmp_path / "grid")
    text = "\n".join(table_lines(summary))
    assert "## The behaviour's success measure" in text
    assert "| oracle-700 | 2.00 |" in text and "| behaviour-reward | 2.50 |" in text
    assert "return / behaviour-reward's" in text and "| oracle-700 | 75.0% |" in text


def test_shares_and_comparisons_are_on_the_seeds_both_rows_ran() -> None:
    def cell(finals: dict[int, float]) -> dict:
        return {
            "final_returns": list(finals.values()),
            "seeds": list(finals),
            "unfinished": [],
            "final_return_mean": sum(finals.values()) / len(finals),
            "runs": {
                f"s{s}": {"time_saved": None, "gan_test": {"min": None}, "done": True}
                for s in finals
            },
        }

    # real-reward on seeds 0-2 only; gan-50 on 0-4 with its two extra seeds far higher.
    cells = {
        "real-reward": cell({0: 2000.0, 1: 2000.0, 2: 2000.0}),
        "gan-50": cell({0: 1000.0, 1: 1000.0, 2: 1000.0, 3: 9000.0, 4: 9000.0}),
        "human-100": cell({3: 5000.0, 4: 5000.0, 5: 5000.0}),
    }
    summary = {"envs": ["Hopper-v5"], "cells": {"Hopper-v5": cells}}
    text = "\n".join(verdict_lines(summary))
    # 50% on the shared seeds 0-2, not 4200 / 2000 = 210% over gan-50's five.
    assert "1000.0 ± 0.0 against 2000.0 ± 0.0: 50% | not met |" in text
    # gan-50 and human-100 share seeds 3 and 4 only: too few to judge.
    assert "| gan-50 ≥ human-100 | — | open (2 shared seeds of 3) |" in text
    assert "| gan-50 | 50.0% |" in "\n".join(targets_lines(summary))
