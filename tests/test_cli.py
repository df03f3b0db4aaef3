"""Bad input at the command line: one sentence naming the value, exit status 2, nothing written."""

from __future__ import annotations

from pathlib import Path

import pytest

from gapref.cli import main


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--env", "Pong-v5"], "'Pong-v5'"),
        (["--env", "CartPole-v1"], "not a Gymnasium MuJoCo env"),
        (["--method", "gan-9000"], "'gan-9000' is unknown"),
        (["--steps", "0"], "--steps 0"),
        (["--steps", "-5"], "--steps -5"),
        (["--label-budget", "0"], "--label-budget 0"),
        (["--labels-initial", "-1"], "--labels-initial -1"),
        (["--segment-length", "1001"], "longer than an episode of Hopper-v5"),
        (["--teacher", "bob"], "--teacher 'bob'"),
        (["--teacher-eps-mistake", "1.5"], "--teacher-eps-mistake 1.5"),
        (["--query-selection", "best"], "'best' is unknown"),
        (["--audit-pairs", "newest"], "--audit-pairs 'newest' is unknown; accepted: confident"),
        (["--reward-denoise", "rime2"], "'rime2' is unknown; accepted: none, out-of-fold, rime"),
        (["--same-episode-pairs", "--segment-length", "300"], "at most 200"),
        (["--same-episode-pairs", "--same-episode-share", "1.5"], "--same-episode-share 1.5"),
        (["--same-episode-share", "0.5"], "--same-episode-share 0.5 needs --same-episode-pairs"),
        (["--policy-vs-best", "1.5"], "--policy-vs-best 1.5 is not accepted"),
        (["--policy-window", "0"], "--policy-window 0 is not accepted"),
        (["--policy-window", "5000"], "--policy-window 5000 needs --policy-vs-best"),
        (["--gamma", "1.5"], "--gamma 1.5"),
        (["--nets", "huge"], "--nets 'huge' is unknown; accepted: default, paper, tiny"),
        (["--critic-hidden", "64", "0"], "--critic-hidden [64, 0]"),
        (["--threads", "0"], "--threads 0"),
        (["--feedback-episodes", "0"], "--feedback-episodes 0 is not accepted"),
        # Below the random warm-up a run would train nothing and ask no label.
        (["--steps", "4000"], "--steps 4000 is not above --learning-starts 5000"),
        # PEBBLE's pre-training and SURF's fit.
        (["--pretrain-steps", "-1"], "--pretrain-steps -1"),
        (["--method", "pebble", "--steps", "9000"], "--steps 9000 is not above --learning-st"),
        (["--temporal-crop", "0"], "--temporal-crop 0.0 is not accepted"),
        (["--temporal-crop", "1.5"], "--temporal-crop 1.5 is not accepted"),
        (["--pseudo-label-threshold", "0.3"], "--pseudo-label-threshold 0.3"),
        (["--pseudo-label-weight", "-1"], "--pseudo-label-weight -1.0"),
        (["--unlabeled-ratio", "0"], "--unlabeled-ratio 0"),
        (
            ["--reward-label-noise", "1"],
            "--reward-label-noise 1.0 is not accepted; it must lie in [0, 1)",
        ),
        (["--reward-label-noise", "-0.1"], "--reward-label-noise -0.1 is not accepted"),
        (["--exploration-bonus", "-0.1"], "--exploration-bonus -0.1 is not accepted"),
        (["--exploration-decay", "1"], "--exploration-decay 1.0 is not accepted"),
        (["--reward-min-updates", "-1"], "--reward-min-updates -1 is not accepted"),
        # RIME's warm start fits r̂ to PEBBLE's pre-training reward: it needs pre-training.
        (["--reward-warm-start", "-5"], "--reward-warm-start -5 is not accepted"),
        (["--reward-warm-start", "500"], "--reward-warm-start 500 fits r̂ to PEBBLE's"),
        (
            ["--method", "real-reward", "--pretrain-steps", "500", "--reward-warm-start", "500"],
            "needs a preference-taught run with --pretrain-steps above 0",
        ),
        # The router's drift test and reserve.
        (["--drift-threshold", "0"], "--drift-threshold 0.0"),
        (["--person-mistake-rate", "0.5"], "--person-mistake-rate 0.5"),
        (["--audit-reserve", "1.2"], "--audit-reserve 1.2"),
        (["--retry-size", "-1"], "--retry-size -1 is not accepted; it must be 0 or more"),
        (["--discriminator-folds", "1"], "--discriminator-folds 1 is not accepted"),
        # The labeling page.
        (["--second-opinions", "1.5"], "--second-opinions 1.5 is not accepted"),
        (["--second-opinions", "0.2"], "--second-opinions 0.2 asks people on the labeling page"),
        (["--teacher", "web", "--clip-fps", "0"], "--clip-fps 0.0 is not accepted"),
        (["--clip-fps", "20"], "--clip-fps, --clip-shadows and --clip-reflections shape the"),
        (["--clip-reflections"], "they need --teacher web"),
        # The learner.
        (["--learner", "td3"], "--learner 'td3' is unknown; accepted: crossq, sac"),
        (["--lr", "0"], "--lr 0.0 is not accepted"),
        (["--critic-lr", "-1e-3"], "--critic-lr -0.001 is not accepted"),
        (["--init-alpha", "0"], "--init-alpha 0.0 is not accepted"),
    ],
)
def test_bad_train_flags_exit_2_with_one_sentence(
    flags: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = main(["train", "--out", str(out), *flags])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert needle in err
    assert err.startswith("gapref: error: ") and err.count("\n") == 0
    assert "Traceback" not in err
    assert not out.exists()  # nothing written


def test_out_directory_holding_another_run_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text("{}")
    code = main(["train", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "holds another run" in err
    assert sorted(p.name for p in out.iterdir()) == ["config.json"]


def test_eval_of_a_missing_run_is_one_sentence(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["eval", str(tmp_path / "nope")])
    err = capsys.readouterr().err
    assert code == 2 and "does not exist" in err and "Traceback" not in err


def test_unparseable_flag_value_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["train", "--steps", "many"])
    assert exc.value.code == 2
    assert "many" in capsys.readouterr().err


def test_reproduce_and_plot_refuse_bad_input_in_one_sentence(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["reproduce", "--methods", "gan-9000", "--out", str(tmp_path / "grid")])
    err = capsys.readouterr().err
    assert code == 2 and "'gan-9000' is unknown" in err and "Traceback" not in err
    assert not (tmp_path / "grid").exists()
    code = main(["plot", str(tmp_path / "nothing")])
    err = capsys.readouterr().err
    assert code == 2 and "is not a directory" in err


def test_a_torch_era_run_is_named_as_such(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A run of gapref 0.1 (the torch learner) gets a sentence, not an unpickling traceback."""
    run = tmp_path / "old"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text('{"env": "Hopper-v5", "method": "real-reward"}')
    (run / "checkpoints" / "final.pt").write_bytes(b"PK\x03\x04 torch zip")
    (run / "checkpoints" / "latest.pt").write_bytes(b"PK\x03\x04 torch zip")
    assert main(["eval", str(run)]) == 2
    err = capsys.readouterr().err
    assert "written by gapref 0.1 (the torch learner)" in err and "Traceback" not in err
    assert main(["train", "--resume", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "written by gapref 0.1 (the torch learner)" in err and "Traceback" not in err


def test_label_refuses_a_second_opinion_share_out_of_range(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gapref.data.store import PreferenceStore

    run = tmp_path / "run"
    PreferenceStore(run / "prefs.sqlite").close()
    before = (run / "prefs.sqlite").read_bytes()
    assert main(["label", str(run), "--second-opinions", "-0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--second-opinions -0.1 is not accepted; it must lie in [0, 1]" in err
    assert err.count("\n") == 0 and "Traceback" not in err
    assert (run / "prefs.sqlite").read_bytes() == before


def test_a_person_on_the_page_gets_the_recommended_preset_unless_a_method_is_given() -> None:
    """--teacher web without --method: human-100's schedule (~100 labels), not the default
    preset's 1,750; a --method given wins, and the teacher stays what was asked."""
    from gapref.cli import _train_defaults
    from gapref.presets import METHODS, PERSON_METHOD

    person = _train_defaults(["train", "--teacher", "web"])
    assert person.method == PERSON_METHOD == "human-100"
    assert person.feedback.label_budget == METHODS["human-100"]["label_budget"] == 100
    assert _train_defaults(["train", "--teacher=web"]).method == "human-100"
    chosen = _train_defaults(["train", "--teacher", "web", "--method", "synthetic-175"])
    assert chosen.method == "synthetic-175" and chosen.feedback.label_budget == 1750
    assert _train_defaults(["train"]).method == "synthetic-175"
    assert _train_defaults(["train", "--teacher", "oracle"]).method == "synthetic-175"
    from gapref.config import train_config

    assert train_config(teacher="web").method == "human-100"  # from Python, the same


def test_resume_with_other_settings_refuses_in_one_sentence_and_changes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A run continues with the settings it was started with: flags given beside --resume are
    refused by name, not dropped without a word; the run's files stay as they were."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text('{"env": "Hopper-v5", "method": "real-reward"}')
    before = (run / "config.json").read_bytes()
    code = main(["train", "--resume", str(run), "--steps", "5000", "--seed=3", "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "Traceback" not in err
    assert "--steps, --seed cannot change them" in err and str(run) in err
    assert sorted(p.name for p in run.iterdir()) == ["config.json"]
    assert (run / "config.json").read_bytes() == before


def test_augmented_copies_of_whole_segments_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = main(
        ["train", "--method", "human-100", "--reward-augmentations", "20", "--out", str(out)]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--reward-augmentations 20" in err and "--temporal-crop below 1" in err
    assert not out.exists()
