"""The presets as partial configs: each method resolves to the settings it had before the
component configs (issue J), every preset names real settings, and a flag given wins."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from gapref.config import ConfigError, settings, to_flat, train_config
from gapref.learn.sac import SACConfig
from gapref.presets import LEARNERS, METHODS, NETS

#: What every method resolved to at 495d250, by ``method/nets`` (tests/data).
BEFORE = json.loads((Path(__file__).parent / "data" / "presets_495d250.json").read_text())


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
            assert _plain(now[field]) == value, (key, part, field)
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
