"""The run report: reading metrics.jsonl (torn and damaged files), plots and report.md."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gapref.experiments.gan_section import has_gan_data
from gapref.experiments.markdown import format_duration
from gapref.experiments.plots import (
    _person_asked_points,
    plot_gan_test,
    plot_learning_curve,
    plot_reward_accuracy,
    series,
)
from gapref.experiments.report import write_report
from gapref.metrics import run_seconds
from gapref.rundir import RunDir, read_metrics

CONFIG: dict[str, Any] = {
    "env": "Hopper-v5",
    "method": "gan-175",
    "steps": 20_000,
    "seed": 3,
    "sac": {"lr": 0.0003, "batch_size": 256},
}

# (step, mean, std) of the eval rows; the last is not the best, so both can be checked.
EVALS = [(4000, 100.0, 10.0), (8000, 250.5, 20.0), (12000, 400.25, 30.0), (16000, 512.3, 40.0)]
FINAL_EVAL = (20000, 480.4, 45.6)

# Cumulative label counts per feedback round; the last round's human_seconds is the bill.
FEEDBACK = [
    {"step": 2000, "feedback/round": 1, "feedback/labels_simulated_human": 50,
     "feedback/labels_discriminator": 0, "feedback/labels_total": 50,
     "feedback/human_seconds": 250.0},
    {"step": 10000, "feedback/round": 2, "feedback/labels_simulated_human": 100,
     "feedback/labels_discriminator": 75, "feedback/labels_total": 175,
     "feedback/human_seconds": 500.0},
    {"step": 18000, "feedback/round": 3, "feedback/labels_simulated_human": 175,
     "feedback/labels_discriminator": 300, "feedback/labels_oracle": 0,
     "feedback/labels_total": 475, "feedback/human_seconds": 875.0},
]  # fmt: skip


def make_rows(with_eval: bool = True) -> list[dict[str, Any]]:
    """About 20 rows as the trainer logs them, ordered by step, ending with the done row."""
    rows: list[dict[str, Any]] = []
    for step in range(1000, 21000, 1000):
        rows.append(
            {"step": step, "time": step / 100, "sac/critic_loss": 1.0 / step, "sac/alpha": 0.1}
        )
    for fb in FEEDBACK:
        rows.append({**fb, "time": fb["step"] / 100})
        rows.append(
            {"step": fb["step"], "time": fb["step"] / 100, "reward/loss": 0.6,
             "reward/val_accuracy": 0.7, "reward/oracle_accuracy": 0.6 + fb["step"] / 100_000}
        )  # fmt: skip
    if with_eval:
        for step, mean, std in [*EVALS, FINAL_EVAL]:
            rows.append(
                {"step": step, "time": step / 100, "eval/return_mean": mean,
                 "eval/return_std": std, "eval/length_mean": 1000.0}
            )  # fmt: skip
    rows.sort(key=lambda row: row["step"])
    rows.append({"step": 20000, "time": 3720.0, "done": True, "wall_seconds": 3725.0})
    return rows


def write_run(run_dir: Path, rows: list[dict[str, Any]], tail: str = "") -> Path:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(CONFIG))
    text = "".join(json.dumps(row) + "\n" for row in rows) + tail
    (run_dir / "metrics.jsonl").write_text(text)
    return run_dir


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk, which always comes first."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_read_metrics_parses_every_row(tmp_path: Path) -> None:
    rows = make_rows()
    write_run(tmp_path, rows)
    assert read_metrics(tmp_path / "metrics.jsonl") == rows


def test_torn_last_line_is_dropped_with_a_warning(tmp_path: Path) -> None:
    rows = make_rows()
    write_run(tmp_path, rows, tail='{"step": 21000, "time": 37')
    torn_line = len(rows) + 1
    with pytest.warns(RuntimeWarning, match=rf"metrics\.jsonl:{torn_line}\b"):
        read = read_metrics(tmp_path / "metrics.jsonl")
    assert read == rows


def test_bad_middle_line_raises_naming_the_line(tmp_path: Path) -> None:
    lines = [json.dumps(row) for row in make_rows()]
    lines.insert(4, '{"step": 5000, "time": oops}')
    (tmp_path / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"metrics\.jsonl:5\b"):
        read_metrics(tmp_path / "metrics.jsonl")


def test_row_without_step_raises(tmp_path: Path) -> None:
    (tmp_path / "metrics.jsonl").write_text('{"step": 1, "time": 0.1}\n{"time": 0.2}\n')
    with pytest.raises(ValueError, match=r"metrics\.jsonl:2\b.*step"):
        read_metrics(tmp_path / "metrics.jsonl")


def test_series_keeps_only_rows_with_the_key() -> None:
    steps, values = series(make_rows(), "eval/return_mean")
    expected = [*EVALS, FINAL_EVAL]
    np.testing.assert_array_equal(steps, [step for step, _, _ in expected])
    np.testing.assert_allclose(values, [mean for _, mean, _ in expected])
    empty_steps, empty_values = series(make_rows(), "no/such_key")
    assert empty_steps.shape == (0,) and empty_values.shape == (0,)


def test_write_report(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run", make_rows())
    report = write_report(run_dir)
    assert report == run_dir / "report.md"
    text = report.read_text()

    assert text.startswith("# Hopper-v5 — gan-175")
    assert "480.4 ± 45.6" in text  # final eval, not the best
    assert "| Best eval return | 512.3 (step 16,000) |" in text
    assert "| Env steps reached | 20,000 of 20,000 |" in text
    assert "| Labels: simulated_human | 175 |" in text
    assert "| Labels: discriminator | 300 |" in text
    assert "| Labels: human | 0 |" in text
    assert "| Labels: total | 475 |" in text
    assert "14 min 35 s (0.24 h)" in text
    assert "0.780" in text  # last oracle accuracy: 0.6 + 18000 / 100000
    assert "| Wall time | 1 h 2 min |" in text
    assert "![learning curve](learning_curve.png)" in text
    assert "| sac.batch_size | 256 |" in text
    assert "| env | Hopper-v5 |" in text

    for name in ("learning_curve.png", "reward_accuracy.png"):
        png = run_dir / name
        assert png.read_bytes().startswith(b"\x89PNG")
        assert png.stat().st_size > 10_000
        assert png_size(png) == (840, 480)  # 7 x 4 in at 120 dpi


def test_the_report_says_where_the_reward_is_wrong_for_the_policy(tmp_path: Path) -> None:
    """Fresh pairs say 0.78, the policy's own segments 0.55; r̂'s return of the evaluated
    episodes climbs while their true return falls: ρ = -1 over training."""
    rows = make_rows()
    for i, row in enumerate(r for r in rows if "eval/return_mean" in r):
        row |= {
            "reward/policy_accuracy": 0.55,
            "reward/policy_rank_corr": 0.1,
            "eval/learned_return_mean": 10.0 * i,
            "eval/return_mean": 500.0 - 50.0 * i,
        }
    text = write_report(write_run(tmp_path / "run", rows)).read_text()
    assert (
        "| Reward model on the policy's own segments (last evaluations) | orders 0.55 of pairs "
        "as the true return does; rank correlation 0.10 |" in text
    )
    assert (
        "| Learned and true return of the evaluations, over training | rank correlation -1.00 |"
        in text
    )
    assert "0.780" in text  # the fresh pairs' figure stays beside it
    # A run that never measured them (every run before these metrics) shows neither line.
    plain = write_report(write_run(tmp_path / "plain", make_rows())).read_text()
    assert "policy's own segments" not in plain and "over training" not in plain


def test_the_report_says_how_far_the_recorded_episode_went(tmp_path: Path) -> None:
    rows = make_rows()
    rows[-1] |= {"eval/policy_episode_distance_m": 3.456, "eval/policy_episode_seconds": 8.0}
    text = write_report(write_run(tmp_path / "run", rows)).read_text()
    assert "| Recorded episode | moved 3.46 m forward in 8.0 s (0.43 m/s) |" in text
    rows[-1]["eval/policy_episode_distance_m"] = -0.5
    text = write_report(write_run(tmp_path / "back", rows)).read_text()
    assert "moved 0.50 m backward in 8.0 s (-0.06 m/s)" in text
    # A run on an env that does not move forward (or from before the measure) has no row.
    plain = write_report(write_run(tmp_path / "plain", make_rows())).read_text()
    assert "Recorded episode" not in plain


def test_report_without_eval_says_so(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run", make_rows(with_eval=False))
    text = write_report(run_dir).read_text()
    assert "No evaluation was recorded" in text
    assert "Final eval return" not in text
    assert "| Labels: total | 475 |" in text
    assert (run_dir / "learning_curve.png").read_bytes().startswith(b"\x89PNG")


def test_report_on_a_run_with_almost_nothing(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run", [{"step": 0, "time": 0.5}])
    text = write_report(run_dir).read_text()
    assert "No evaluation was recorded" in text
    assert "| Human time billed | 0 s (0.00 h) |" in text
    assert "| Labels: total | 0 |" in text
    assert "| Wall time | 0 s (last logged row) |" in text
    assert "reward_accuracy.png" not in text
    assert not (run_dir / "reward_accuracy.png").exists()
    assert "## Ran on" not in text  # a run from before versions.json


def test_report_ends_with_the_versions_the_run_started_on(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run", make_rows())
    RunDir(run_dir).write_versions({"mujoco": "4.0.1", "jax": "0.10.2"})
    text = write_report(run_dir).read_text()
    assert text.rstrip().endswith("| mujoco | 4.0.1 |\n| jax | 0.10.2 |")


def test_a_run_on_the_envs_reward_says_no_one_was_asked_for_labels(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run", make_rows(with_eval=True))
    (run_dir / "config.json").write_text(json.dumps(CONFIG | {"teacher": None}))
    text = write_report(run_dir).read_text()
    assert "| Labels | none: trained on the env's own reward |" in text
    assert "Labels: total" not in text
    assert "Human time billed" not in text


def test_the_report_says_how_the_label_selection_did_on_the_persons_labels(
    tmp_path: Path,
) -> None:
    rows = make_rows(with_eval=True)
    rows.insert(-1, {"step": 15000, "time": 150.0, "denoise/person_wrong": 7.0,
                     "denoise/caught": 5.0, "denoise/right_thrown": 1.0,
                     "denoise/precision": 5 / 6, "denoise/recall": 5 / 7})  # fmt: skip
    text = write_report(write_run(tmp_path / "run", rows)).read_text()
    assert (
        "| Person's labels against the true return | 7 wrong; the last fit set aside 5 of them "
        "and 1 right ones (precision 0.83, recall 0.71) (step 15,000) |"
    ) in text
    plain = write_report(write_run(tmp_path / "plain", make_rows(with_eval=True))).read_text()
    assert "against the true return |" not in plain
    # A person-taught run without label selection still says how many of its labels are wrong.
    rows = make_rows(with_eval=True)
    rows.insert(-1, {"step": 15000, "time": 150.0, "denoise/person_wrong": 3.0})
    unjudged = write_report(write_run(tmp_path / "unjudged", rows)).read_text()
    assert (
        "| Person's labels against the true return | 3 wrong; nothing set labels aside "
        "(step 15,000) |"
    ) in unjudged


def test_a_resumed_runs_wall_time_sums_its_processes(tmp_path: Path) -> None:
    """Each process's clock starts at 0; the report adds them rather than showing the last."""
    rows = [row for row in make_rows() if "done" not in row]  # times 0-180 s, one process
    first = max(row["time"] for row in rows)
    resumed = [
        {"step": 20000, "time": 30.0, "feedback/round": 9},  # a new process's clock
        {"step": 20000, "time": 2400.0, "done": True, "wall_seconds": 2401.0},
    ]
    assert run_seconds(rows + resumed) == (first + 2400.0, 2)
    assert run_seconds([{"step": 0}, {"step": 1, "time": "?"}]) == (0.0, 0)
    run_dir = write_run(tmp_path / "run", rows + resumed)
    text = write_report(run_dir).read_text()
    expected = format_duration(first + 2400.0)
    assert f"| Wall time | {expected} in 2 processes (work a stop lost" in text


def test_single_eval_row_plots(tmp_path: Path) -> None:
    rows = [{"step": 500, "time": 1.0, "eval/return_mean": 12.0}]
    png = plot_learning_curve(rows, tmp_path / "curve.png", "one point")
    assert png.read_bytes().startswith(b"\x89PNG")
    assert plot_reward_accuracy(rows, tmp_path / "acc.png", "none") is None


@pytest.mark.parametrize(
    ("seconds", "expected"),
    [
        (0, "0 s"),
        (59.4, "59 s"),
        (60, "1 min 0 s"),
        (75, "1 min 15 s"),
        (875.0, "14 min 35 s"),
        (3600, "1 h 0 min"),
        (3725, "1 h 2 min"),
        (90_000, "25 h 0 min"),
    ],
)
def test_format_duration(seconds: float, expected: str) -> None:
    assert format_duration(seconds) == expected


@pytest.mark.parametrize("seconds", [-1.0, float("nan"), float("inf")])
def test_format_duration_rejects_nonsense(seconds: float) -> None:
    with pytest.raises(ValueError, match="duration"):
        format_duration(seconds)


# --------------------------------------------------------------------------------------
# GAN-assisted runs (paper Fig. 3 and the "GAN-assisted labeling" section)
# --------------------------------------------------------------------------------------

# One feedback row per round: (step, human, simulated_human, discriminator labels, all
# cumulative; human asked this round; fine-tune; GAN-test; audit agreement; flagged). The
# person is asked in rounds 1 and 4 (fine-tune in 4): 60 person labels, 940 discriminator
# labels in all. Round 1 has no GAN-test yet (the discriminator is untrained).
GAN_ROUNDS = [
    (2000, 0, 50, 0, 50, False, None, None, 0),
    (6000, 0, 50, 200, 0, False, 0.82, None, 1),
    (10000, 0, 50, 450, 0, False, 0.85, 0.90, 2),
    (14000, 10, 50, 700, 10, True, 0.78, 0.70, 3),
    (18000, 10, 50, 940, 0, False, 0.88, 0.80, 3),
]
SECONDS_PER_LABEL = 5.0


def make_gan_rows() -> list[dict[str, Any]]:
    """A gan-175 run as the trainer logs it: SAC rows, GAN feedback rounds, evals, done."""
    rows: list[dict[str, Any]] = [
        {"step": step, "time": step / 100, "sac/critic_loss": 1.0 / step}
        for step in range(1000, 21000, 1000)
    ]
    for round_, (step, human, sim, disc, asked, finetune, test, audit, flagged) in enumerate(
        GAN_ROUNDS, start=1
    ):
        rows.append(
            {"step": step, "time": step / 100, "feedback/round": round_,
             "feedback/labels_human": human, "feedback/labels_simulated_human": sim,
             "feedback/labels_discriminator": disc,
             "feedback/labels_total": human + sim + disc,
             "feedback/human_seconds": SECONDS_PER_LABEL * (human + sim),
             "gan/oracle_accuracy": test, "gan/heldout_accuracy": None if test is None else 0.8,
             "gan/audit_agreement": audit, "gan/coverage": 0.0 if round_ == 1 else 0.9,
             "gan/trusted": round_ > 1, "gan/human_asked": asked, "gan/finetune": finetune,
             "gan/flagged_human_labels": flagged,
             # The person's batches, ordered by the discriminator before it fits on them:
             # none to order before its first fit; 7 of the fine-tune's 10 in round 4.
             "gan/prospective_agreement": 0.7 if asked and round_ > 1 else float("nan"),
             "gan/prospective_labels": asked if round_ > 1 else 0}
        )  # fmt: skip
        if round_ > 1:  # the discriminator answers; the reward model is fitted from round 3
            rows[-1] |= {
                "gan/answered_accuracy": 0.9 if round_ == 2 else 0.8,
                "gan/reward_model_on_answered": None if round_ == 2 else 0.7,
                "gan/disagreement": None if round_ == 2 else 0.2,
                "gan/disagreement_accuracy": None if round_ == 2 else 0.6,
            }
    for step, mean, std in [*EVALS, FINAL_EVAL]:
        rows.append({"step": step, "time": step / 100, "eval/return_mean": mean,
                     "eval/return_std": std})  # fmt: skip
    rows.sort(key=lambda row: row["step"])
    rows.append({"step": 20000, "time": 3720.0, "done": True, "wall_seconds": 3725.0})
    return rows


# Twelve flagged labels: query 7 is the most confident contradiction, 109 and 110 the least
# (so they fall outside the ten shown).
FLAGGED = [
    *({"query_id": 100 + i, "label": 1.0, "discriminator": 0.05 + 0.01 * i,
       "source": "simulated_human"} for i in range(11)),
    {"query_id": 7, "label": 0.0, "discriminator": 0.995, "source": "human"},
]  # fmt: skip


def test_gan_report(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run", make_gan_rows())
    (run_dir / "flagged_labels.json").write_text(json.dumps(FLAGGED))
    text = write_report(run_dir).read_text()

    section = text[text.index("## GAN-assisted labeling") : text.index("## Config")]
    assert "| Labels from the person (human + simulated_human) | 60 |" in section
    assert "| Labels from the discriminator | 940 |" in section
    assert "| Share of answers given by the discriminator | 94.0% (940 of 1,000) |" in section
    assert "| Human time billed | 5 min 0 s (0.08 h) |" in section
    assert (
        "| Human time saved vs. a person labelling every query "
        "(the paper reports about 99.8% on Hopper) | 94.0% |"
    ) in section
    assert "| GAN-test (discriminator vs oracle), last | 0.880 (step 18,000) |" in section
    assert "| Audit agreement with the person, last | 0.800 (step 18,000) |" in section
    assert (
        "| The person's new batches ordered as the person did, by the discriminator before it "
        "fitted on them | 0.700 (7 of 10, 1 batch) |"
    ) in section
    # 200 answers right at 0.9, then 740 at 0.8.
    assert (
        "| Its answers right against the true return (the reward model's order of the same "
        "pairs before it learned from them) | 0.821 (0.700); 0.600 where the two differ |"
    ) in section
    assert "| Fine-tunes | 1 |" in section
    assert "| Flagged human labels (likely mistakes) | 3 |" in section
    assert "![GAN-test](gan_test.png)" in section

    # The flagged table: the ten most confident of twelve, the most confident first.
    assert "In all, 12 human labels are confidently contradicted" in section
    lines = section.splitlines()
    header = lines.index("| query id | person's label | discriminator's P(first preferred) |")
    flagged_rows = lines[header + 2 : lines.index("", header)]
    assert len(flagged_rows) == 10
    assert flagged_rows[0] == "| 7 | 0.00 | 0.995 |"
    assert "| 100 | 1.00 | 0.050 |" in flagged_rows
    assert not any(line.startswith(("| 109 ", "| 110 ")) for line in flagged_rows)

    # The rest of the report is as for any run.
    assert "| Labels: total | 1,000 |" in text
    png = run_dir / "gan_test.png"
    assert png.read_bytes().startswith(b"\x89PNG")
    assert png.stat().st_size > 10_000
    assert png_size(png) == (840, 480)


def test_person_asked_dots_sit_on_the_gan_test_line() -> None:
    steps, heights = _person_asked_points(make_gan_rows())
    np.testing.assert_array_equal(steps, [2000, 14000])
    # Round 1 has no GAN-test value, so its dot sits just above the axis.
    np.testing.assert_allclose(heights, [0.02, 0.78])


def test_non_gan_run_has_no_gan_section(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run", make_rows())
    (run_dir / "gan_test.png").write_bytes(b"stale")  # from an earlier report
    text = write_report(run_dir).read_text()
    assert not has_gan_data(make_rows())
    assert "GAN-assisted" not in text
    assert "gan_test.png" not in text
    assert not (run_dir / "gan_test.png").exists()


def test_gan_run_without_gan_test_has_a_section_but_no_figure(tmp_path: Path) -> None:
    # A run with a real person and no oracle logs no GAN-test; the bill still matters.
    rows = [
        {key: value for key, value in row.items() if key != "gan/oracle_accuracy"}
        for row in make_gan_rows()
    ]
    assert plot_gan_test(rows, tmp_path / "none.png", "no GAN-test") is None
    assert not (tmp_path / "none.png").exists()
    run_dir = write_run(tmp_path / "run", rows)
    text = write_report(run_dir).read_text()
    assert "| GAN-test (discriminator vs oracle), last | not measured |" in text
    assert "gan_test.png" not in text
    assert "### Flagged human labels" not in text  # no flagged_labels.json
    assert not (run_dir / "gan_test.png").exists()


def test_empty_flagged_labels_give_no_table(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run", make_gan_rows())
    (run_dir / "flagged_labels.json").write_text("[]")
    text = write_report(run_dir).read_text()
    assert "## GAN-assisted labeling" in text
    assert "### Flagged human labels" not in text


def test_damaged_flagged_labels_warn_but_keep_the_report(tmp_path: Path) -> None:
    run_dir = write_run(tmp_path / "run", make_gan_rows())
    (run_dir / "flagged_labels.json").write_text('[{"query_id": 1, "label": 1.0')
    with pytest.warns(RuntimeWarning, match=r"flagged_labels\.json"):
        text = write_report(run_dir).read_text()
    assert "`flagged_labels.json` could not be read" in text
    assert "| Fine-tunes | 1 |" in text


def test_read_flagged_labels_names_the_bad_entry(tmp_path: Path) -> None:
    run = RunDir(tmp_path)
    run.flagged_labels.write_text(json.dumps([FLAGGED[0], {"query_id": 2, "label": "yes"}]))
    with pytest.raises(ValueError, match=r"entry 1 .*'label'"):
        run.read_flagged_labels()
    run.write_flagged_labels(FLAGGED)
    assert run.read_flagged_labels() == FLAGGED


def test_the_report_has_a_row_per_person_who_labeled(tmp_path: Path) -> None:
    """Answers kept and undone, median seconds and share per name; machine and simulated
    labels are not people's."""
    from gapref.data.store import PreferenceStore
    from gapref.types import Label, Segment

    run_dir = write_run(tmp_path / "run", make_rows())
    zeros = np.zeros((4, 2), np.float32)
    seg = Segment(zeros, zeros, np.zeros(4, np.float32), zeros)
    with PreferenceStore(run_dir / "prefs.sqlite") as store:
        ids = store.add_segments([seg, seg])
        queries = store.add_queries([(ids[0], ids[1])] * 6, round=0)
        answers = [("Ada", 2.0), ("Ada", 4.0), ("Ada", 9.0), ("Bob", 3.0)]
        for query, (who, seconds) in zip(queries, answers, strict=False):
            store.answer(query, Label(p=1.0, source="human", seconds=seconds, labeler=who))
        store.undo(queries[2], sources=("human",), labeler="Ada")
        store.answer(queries[4], Label(p=0.0, source="simulated_human", seconds=5.0))
        store.answer(queries[5], Label(p=0.5, source="discriminator"))
    text = write_report(run_dir).read_text()
    assert "## Who labeled" in text
    assert "| Ada | 2 | 1 | 3.0 | 66.7% | 0 | – |" in text  # median of 2 and 4; 9 s undone
    assert "| Bob | 1 | 0 | 3.0 | 33.3% | 0 | – |" in text
    section = text.split("## Who labeled")[1].split("\n## ")[0]
    assert section.count("| Ada |") == 1 and section.count("\n| ") == 4  # header, rule, 2 people


def test_the_report_sets_each_second_look_against_the_first_answer(tmp_path: Path) -> None:
    """Agreement per person over the pairs two people answered; undone second looks and
    "can't compare" answers do not count."""
    from gapref.data.store import PreferenceStore
    from gapref.types import Label, Segment

    run_dir = write_run(tmp_path / "run", make_rows())
    zeros = np.zeros((4, 2), np.float32)
    seg = Segment(zeros, zeros, np.zeros(4, np.float32), zeros)
    with PreferenceStore(run_dir / "prefs.sqlite") as store:
        ids = store.add_segments([seg, seg])
        queries = store.add_queries([(ids[0], ids[1])] * 5, round=0)
        for query in queries:
            store.answer(query, Label(p=1.0, source="human", seconds=2.0, labeler="Ada"))
        for query, p in zip(queries, (1.0, 1.0, 0.0, None, 1.0), strict=True):
            store.second.add(query, Label(p=p, source="human", seconds=3.0, labeler="Bob"))
        store.second.undo(queries[4], "Bob")
    text = write_report(run_dir).read_text()
    section = text.split("## Who labeled")[1].split("\n## ")[0]
    assert "| second looks | agreement |" in section
    assert "| Ada | 5 | 0 | 2.0 | 100.0% | 0 | 2/3 (66.7%) |" in section
    assert "| Bob | 0 | 0 | – | 0.0% | 4 | 2/3 (66.7%) |" in section


def test_plot_writes_one_runs_report_again(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gapref.cli import main

    run_dir = write_run(tmp_path / "run", make_rows())
    assert main(["plot", str(run_dir)]) == 0
    assert capsys.readouterr().out.strip() == str(run_dir / "report.md")
    assert (run_dir / "report.md").read_text().startswith("# Hopper-v5 — gan-175")
    (run_dir / "metrics.jsonl").write_text('{"step": 1, "time": 0.1}\n{"time": 0.2}\n')
    assert main(["plot", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"gapref: error: no report for {run_dir}: ") and "metrics.jsonl:2" in err
    assert "Traceback" not in err
