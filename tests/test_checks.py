"""Each component checks its own numbers: every number field has a range beside it (or is
checked where its bound is known), and a value outside it is one sentence naming the flag."""

from __future__ import annotations

import dataclasses
from typing import get_type_hints

import pytest

from gapref.checks import Range, check_ranges
from gapref.errors import ConfigError
from gapref.feedback.config import FeedbackConfig
from gapref.feedback.router import RouterConfig
from gapref.preference.discriminator import DiscriminatorConfig
from gapref.preference.reward_config import RewardModelConfig
from gapref.rl.spec import SACConfig
from gapref.teachers import TeacherKnobs

#: Number fields checked elsewhere: the label counts only where labels are asked
#: (FeedbackConfig.check), the segment against the env's episodes (gapref.validate).
ELSEWHERE = {"labels_initial", "labels_per_round", "label_budget", "human_budget", "segment_length"}


@pytest.mark.parametrize(
    "component",
    [FeedbackConfig, RouterConfig, SACConfig, RewardModelConfig, DiscriminatorConfig, TeacherKnobs],
)
def test_every_number_field_has_its_range_beside_it(component: type) -> None:
    hints = get_type_hints(component)
    numbers = {
        f.name
        for f in dataclasses.fields(component)
        if any(t in str(hints[f.name]) for t in ("int", "float"))
        and "tuple" not in str(hints[f.name])
    }
    assert numbers - ELSEWHERE <= set(component.RANGES), numbers - ELSEWHERE - set(component.RANGES)
    assert set(component.RANGES) <= numbers  # no range for a field that is gone


def test_a_value_outside_its_range_names_the_flag() -> None:
    with pytest.raises(ConfigError, match=r"^--reward-lr 0\.0 is not accepted; it must be a "):
        check_ranges(RewardModelConfig(lr=0.0))
    with pytest.raises(ConfigError, match=r"--gan-confidence 0\.3 .* lie in \[0\.5, 1\]\.$"):
        check_ranges(RouterConfig(confidence=0.3))
    check_ranges(TeacherKnobs(beta=float("inf")))  # a deterministic teacher is accepted
    assert not Range(0.0, 1.0, high_in=False).accepts(1.0)
    assert Range(low=2).demand(integer=True) == "be an integer of 2 or more"
