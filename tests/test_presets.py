"""The presets as partial configs: each method resolves to the settings it had before the
component configs , every preset names real settings, and a flag given wins."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from gapref.config import ConfigError, settings, to_flat, to_json, train_config
from gapref.feedback.config import segment_length_of
from gapref.presets import LEARNERS, METHODS, NETS
from gapref.rl.spec import SACConfig

#: What every method resolved to at 495d250, by ``method/nets`` (tests/data).
REPO = Path(__file__).parents[1]
BEFORE = json.loads((Path(__file__).parent / "data" / "presets_495d250.json").read_text())


GONE = object()
#: Deliberate changes since then , by (method, component, field): the new value, or
#: GONE for a field that is gone (the discriminator's hold-out gave way to cross-validation).
CHANGED: dict[tuple[str, str, str], object] = {
    ("gan-50", "feedback", "labels_per_round"): 200,
    ("*", "discriminator", "heldout_fraction"): GONE,
    # CrossQ's critics leave plain batch normalisation after 10k calls, not 100k
    # (docs/experiments/learner.md): SAC's runs never read it.
    ("*", "sac", "renorm_warmup"): 10_000,
}


def _expected(method: str, part: str, field: str, before: object) -> object:
    for key in ((method, part, field), ("*", part, field)):
        if key in CHANGED:
            return CHANGED[key]
    return before


def _plain(value: object) -> object:
    return list(value) if isinstance(value, tuple) else value


@pytest.mark.parametrize("key", sorted(BEFORE))
def test_every_method_resolves_as_it_did_before(key: str) -> None:
    method, nets = key.split("/")
    cfg = train_config(method=method, nets=nets)
    old = BEFORE[key]
    for part in ("feedback", "reward", "discriminator", "sac"):
        now = dataclasses.asdict(getattr(cfg, part))
        for field, value in old[part].items():
            expected = _expected(method, part, field, value)
            if expected is GONE:
                assert field not in now, (key, part, field)
            else:
                assert _plain(now[field]) == expected, (key, part, field)
    if "router" in old:
        fb, router = cfg.feedback, cfg.router
        assert fb.labels_initial == old["router"]["human_initial"]
        assert fb.human_budget == old["router"]["human_budget"]
        assert router.confidence == old["router"]["confidence"]
        from gapref.feedback import LabelerRouter

        built = LabelerRouter(router, fb.labels_initial, fb.human_budget)
        assert built.reserve == old["router"]["reserve_labels"]


def test_every_preset_names_settings_and_the_sac_learner_is_sacs_defaults() -> None:
    table = settings()
    for presets in (METHODS, NETS, LEARNERS):
        for name, preset in presets.items():
            unknown = set(preset) - set(table)
            assert not unknown, (name, unknown)
    defaults = SACConfig()
    assert all(getattr(defaults, k) == v for k, v in LEARNERS["sac"].items())


def test_a_flag_given_wins_over_the_presets() -> None:
    cfg = train_config(method="gan-50", nets="paper", labels_initial=30, lr=5e-4)
    assert cfg.feedback.labels_initial == 30 and cfg.feedback.human_budget == 100
    assert cfg.sac.lr == 5e-4 and cfg.learner == "sac" and cfg.sac.actor_hidden == (64, 64)
    flat = to_flat(cfg)
    assert flat["labels_initial"] == 30 and flat["reward_hidden"] == (64, 64)


def test_an_unknown_preset_or_setting_is_one_sentence() -> None:
    with pytest.raises(ConfigError, match=r"--method 'gan-5' is unknown; accepted: .*gan-50"):
        train_config(method="gan-5")
    with pytest.raises(ConfigError, match=r"'reward_rate' is not a setting of gapref train"):
        train_config(reward_rate=1e-3)


def test_a_person_sees_one_and_a_half_seconds_by_default(tmp_path: Path) -> None:
    """--teacher web's segments default to ~1.5 s of simulated time from the env's dt; a
    scripted teacher's to 50 steps; --segment-length wins over both. The run saves it."""
    from rich.console import Console

    from gapref.build import build
    from gapref.feedback.config import segment_length_of

    web = train_config(method="human-175", teacher="web").feedback
    assert segment_length_of(web, 0.008) == 188  # Hopper, Walker2d
    assert segment_length_of(web, 0.05) == 30  # HalfCheetah, Ant
    assert segment_length_of(train_config(method="human-175").feedback, 0.008) == 50
    given = train_config(method="human-175", teacher="web", segment_length=60).feedback
    assert segment_length_of(given, 0.008) == 60
    # Never longer than the env's episodes: Reacher-v5's last 50 steps (dt 0.02 -> 75).
    assert segment_length_of(web, 0.02, time_limit=50) == 50
    assert segment_length_of(train_config(method="human-175").feedback, 0.02, 30) == 30
    assert segment_length_of(given, 0.02, time_limit=50) == 60  # what a person asks for
    # Two segments of one episode (--same-episode-pairs): at most a fifth of it each.
    paired = train_config(method="synthetic-175", same_episode_pairs=True).feedback
    assert segment_length_of(paired, 0.02, time_limit=50) == 10
    assert segment_length_of(paired, 0.008, time_limit=1000) == 50
    cfg = train_config(method="human-175", out=tmp_path / "run", steps=6000, num_envs=1)
    parts = build(cfg, Console(quiet=True), resume=False)
    try:
        saved = json.loads((tmp_path / "run" / "config.json").read_text())
        assert saved["segment_length"] == 50 and parts.cfg.feedback.segment_length == 50
    finally:
        parts.store.close()
        parts.envs.close()


def test_envs_whose_episodes_are_one_segment_pair_stretches_of_one_episode() -> None:
    """Reacher-v5's 50-step episodes would make every segment a whole episode from its reset:
    its pairs are cut from one episode unless a flag says otherwise (--no-same-episode-pairs,
    a --segment-length, a person on the page); the preset envs' 1,000-step episodes keep
    pairs of any two episodes."""
    from gapref.cli import _train_defaults

    assert train_config(env="Reacher-v5").feedback.same_episode_pairs
    assert not train_config(env="Hopper-v5").feedback.same_episode_pairs
    assert not train_config().feedback.same_episode_pairs
    assert not train_config(env="Reacher-v5", same_episode_pairs=False).feedback.same_episode_pairs
    assert not train_config(env="Reacher-v5", segment_length=25).feedback.same_episode_pairs
    assert not train_config(env="Reacher-v5", teacher="web").feedback.same_episode_pairs
    assert not train_config(env="NoSuchEnv-v0").feedback.same_episode_pairs  # checked later
    argv = ["train", "--env", "Reacher-v5", "--method", "oracle-700"]
    assert _train_defaults(argv).feedback.same_episode_pairs
    assert not _train_defaults([*argv, "--segment-length", "25"]).feedback.same_episode_pairs


def test_rounds_come_every_hundred_episodes_on_short_episode_envs(tmp_path: Path) -> None:
    """The paper's "every 100 episodes": on Reacher-v5 (50-step episodes) synthetic-175's
    rounds come every 5,000 steps instead of 20,000, which would leave a 20k-step run one
    round; the preset envs' 1,000-step episodes keep --feedback-every. The run saves what it
    resolved, and a run saved before the setting existed resumes on its old schedule."""
    from rich.console import Console

    from gapref.build import build
    from gapref.config import resume_config
    from gapref.feedback.config import feedback_every_of

    s175 = train_config(method="synthetic-175").feedback
    assert feedback_every_of(s175, 50) == 5_000
    assert feedback_every_of(s175, 1_000) == 20_000
    assert feedback_every_of(train_config(method="human-345").feedback, 50) == 1_000
    off = train_config(method="synthetic-175", feedback_episodes=None).feedback
    assert feedback_every_of(off, 50) == 20_000
    cfg = train_config(env="Reacher-v5", out=tmp_path / "run", steps=6000, num_envs=1)
    parts = build(cfg, Console(quiet=True), resume=False)
    try:
        saved = json.loads((tmp_path / "run" / "config.json").read_text())
        assert saved["feedback_every"] == 5_000 == parts.cfg.feedback.feedback_every
        # Pairs of one episode (episodes one segment long), each a fifth of it.
        assert saved["segment_length"] == 10 and saved["same_episode_pairs"] is True
    finally:
        parts.store.close()
        parts.envs.close()
    for key in ("feedback_episodes", "reward_input_norm"):
        del saved[key]
    saved["feedback_every"] = 20_000
    (tmp_path / "run" / "config.json").write_text(json.dumps(saved))
    old = resume_config(tmp_path / "run")
    assert old.feedback.feedback_episodes is None and old.reward.input_norm is False
    assert feedback_every_of(old.feedback, 50) == 20_000


def test_every_components_settings_survive_a_resume(tmp_path: Path) -> None:
    """A non-default value in each component is saved flat in config.json and read back
    into its component by resume_config, the clips' and the page's too."""
    from gapref.config import COMPONENTS, resume_config, to_json

    cfg = train_config(
        method="human-100",
        teacher="web",
        clip_fps=18.0,
        clip_shadows=True,
        second_opinions=0.25,
        reward_lr=1e-4,
        gan_confidence=0.8,
        out=tmp_path,
    )
    saved = to_json(cfg)
    assert not any(isinstance(v, dict) for v in saved.values())  # flat: no nested component
    (tmp_path / "config.json").write_text(json.dumps(saved))
    resumed = resume_config(tmp_path)
    assert resumed == dataclasses.replace(cfg, out=tmp_path)
    for part in COMPONENTS:
        assert dataclasses.is_dataclass(getattr(resumed, part)), part


@pytest.mark.parametrize(
    ("oracle_row", "person_row"), [("oracle-700", "human-345"), ("oracle-100", "human-100")]
)
def test_each_oracle_row_is_its_person_row_without_the_mistakes(
    oracle_row: str, person_row: str
) -> None:
    """An oracle row asks what its person row asks, on the same schedule and budget; only the
    teacher differs (the oracle makes no mistakes; the simulated person 10%), so the two rows
    split what the person's noise costs from what the label count allows."""
    oracle, human = train_config(method=oracle_row), train_config(method=person_row)
    assert oracle.feedback.teacher == "oracle" and human.feedback.teacher == "simulated_human"
    differ = {
        field
        for field, value in dataclasses.asdict(oracle.feedback).items()
        if getattr(human.feedback, field) != value
    }
    assert differ == {"teacher"}
    assert oracle.feedback.label_budget == int(oracle_row.split("-")[1])
    assert oracle.sac == human.sac


def test_the_250_label_preset_is_the_setting_its_grid_cells_ran() -> None:
    """human-250 is what docs/results.md measured as "human-100 with RIME at 250 labels": the
    kept grid cells' saved settings, but for the method's name and where the cell ran."""
    cells = sorted(
        (REPO / "benchmarks/results/robust100k-reward-denoise-rime-250").glob("*/*/s*/config.json")
    )
    assert len(cells) >= 3
    for path in cells:
        saved = json.loads(path.read_text())
        cfg = train_config(
            method="human-250",
            **{k: saved[k] for k in ("env", "steps", "seed", "eval_every", "eval_episodes")},
            checkpoint_every=saved["checkpoint_every"],
            progress=saved["progress"],
        )
        now = to_json(cfg)
        assert saved["segment_length"] == segment_length_of(cfg.feedback, dt=0.008) == 50
        differ = {k for k in saved if now.get(k) != saved[k]}
        # The cells ran before CrossQ's renorm warm-up became 10k (the learner, not the preset).
        assert saved["renorm_warmup"] == 100_000 and now["renorm_warmup"] == 10_000
        assert differ == {"method", "out", "segment_length", "renorm_warmup"}, (path, differ)
