"""Learning from the answers, the second half of a feedback round: the discriminator fitted
on the person's labels (what it flags kept), the reward model fitted on every stored label
(eq. 5 on the person's, λ·eq. 6 on the discriminator's), each label's verdict stored beside
it, the replay buffer relabelled with the normalised r̂, and what the fit caught of a
simulated person's mistakes scored against the truth."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gapref.data.segments import Pair
from gapref.data.store import PreferenceStore
from gapref.feedback.asking import FRESH_PAIRS
from gapref.feedback.config import FeedbackConfig
from gapref.feedback.gan import GanAssistant
from gapref.metrics import (
    ABSORBING_REWARD,
    DENOISE_CAUGHT,
    DENOISE_PERSON_WRONG,
    DENOISE_PRECISION,
    DENOISE_RECALL,
    DENOISE_THROWN,
    EXPLORATION_BONUS,
    ORACLE_ACCURACY,
    NumericalError,
)
from gapref.preference.denoise import Selection, score_selection
from gapref.preference.discriminator import Discriminator
from gapref.preference.reward_model import RewardModel
from gapref.rl.replay import LearnerReplayBuffer
from gapref.rundir import RunDir
from gapref.types import HUMAN_SOURCES, LabeledPairs

PROBE_SEED = 0
"""Seed of the transitions a fit's output is checked on for NaNs: a draw of its own, so that
the check never moves the run's random stream (the pinned runs draw nothing extra)."""


@dataclass
class AnswerLearner:
    """Fits the discriminator and the reward model on the stored answers and relabels.

    ``recent_pairs(n)``: ``n`` uniform pairs of recent segments (the asker's), for SURF's
    unlabeled pool and the oracle-accuracy probe."""

    config: FeedbackConfig
    buffer: LearnerReplayBuffer
    store: PreferenceStore
    reward_model: RewardModel
    rng: np.random.Generator
    recent_pairs: Callable[[int], list[Pair]]
    discriminator: Discriminator | None = None
    gan: GanAssistant | None = None
    run_dir: Path | None = None

    def reward_order(self, pairs: list[Pair]) -> np.ndarray | None:
        """Where the reward model as it stands prefers each pair's first segment ``[N]``
        (bool); None before its first fit."""
        if not self.reward_model.fitted:
            return None
        return self.reward_model.pair_probabilities(pairs).mean(0) > 0.5

    def fit_discriminator(self, recent: int | None = None) -> None:
        """Fit the discriminator (if any) on the person's labels; keep what it flags."""
        if self.gan is None:
            return
        flagged = self.gan.fit(self.store.labeled_pairs(HUMAN_SOURCES), recent)
        if flagged is not None and self.run_dir is not None:
            RunDir(self.run_dir).write_flagged_labels(flagged)

    def unlabeled_pool(self, labeled: int) -> tuple[np.ndarray, np.ndarray] | None:
        """SURF's unlabeled pairs from the recent buffer: ``unlabeled_ratio`` per labeled pair
        (256 to 4096), each segment's observations and actions side by side; None without
        pseudo-labels."""
        if self.reward_model.config.pseudo_threshold is None:
            return None
        n = int(np.clip(self.reward_model.config.unlabeled_ratio * labeled, 256, 4096))
        pairs = self.recent_pairs(n)

        def side(k: int) -> np.ndarray:
            return np.stack([np.concatenate([p[k].obs, p[k].act], -1) for p in pairs])

        return side(0), side(1)

    def fit_reward_model(
        self, round_index: int, fresh: list[Pair] | None = None
    ) -> dict[str, float]:
        """Eq. 5 on the person's labels plus λ·eq. 6 on the discriminator's, then relabel;
        ``fresh``: pairs the fitted model's oracle accuracy is measured on (None: new ones,
        drawn after the fit)."""
        data = self.store.labeled_pairs()
        if len(data) == 0:
            return {}
        weights = np.ones(len(data), np.float32)
        machine = data.sources == "discriminator"
        # The literal eq. 6 is two cross-entropies: twice the soft-label one (docs/method.md).
        literal = self.discriminator is not None and self.discriminator.label_form == "literal"
        weights[machine] = self.config.gan_loss_weight * (2.0 if literal else 1.0)
        flagged = self.gan.flagged if self.gan is not None else ()
        weights[np.isin(data.query_ids, flagged)] = self.config.flagged_weight
        fit = self.reward_model.fit(
            data,
            self.rng,
            weights=weights,
            unlabeled=self.unlabeled_pool(len(data)),
            transitions=self.buffer.transitions(),  # views; REED's steps read them if on
        )
        if fit.selection is not None:  # what the fit did with each label, beside the label
            verdicts = np.full(len(data), "trained", dtype=object)
            verdicts[fit.selection.dropped] = "set aside"
            verdicts[fit.selection.flipped] = "flipped"
            self.store.verdicts.record(data.query_ids.tolist(), verdicts.tolist(), round_index)
        denoised = self._denoise_score(data, fit.selection)
        oracle_accuracy = self.reward_model.oracle_accuracy(fresh or self.recent_pairs(FRESH_PAIRS))
        probe = self.reward_model.reward(
            *self.buffer.sample_obs_act(1024, np.random.default_rng(PROBE_SEED))
        )
        if not np.isfinite(probe).all():
            raise NumericalError(
                f"the reward model's output is not finite after the fit on {len(data)} labels "
                f"(round {round_index + 1}); the run stopped and its last good checkpoint "
                f"is kept."
            )
        # Relabel the whole replay buffer with the normalised r̂.
        self.reward_model.update_normalisation(*self.buffer.sample_obs_act(50_000, self.rng))
        held = self.reward_model.absorbing_reward() if self.config.absorbing_states else None
        beta = self.reward_model.config.bonus_at(self.buffer.env_steps)
        self.buffer.relabel(
            lambda obs, act: self.reward_model.relabel(obs, act, beta), absorbing_reward=held
        )
        explore = {EXPLORATION_BONUS: beta} if self.reward_model.config.uses_spread else {}
        return (
            fit.metrics()
            | denoised
            | explore
            | {
                ORACLE_ACCURACY: oracle_accuracy,
                ABSORBING_REWARD: self.reward_model.absorbing_reward(),
            }
        )

    def _denoise_score(self, data: LabeledPairs, selection: Selection | None) -> dict[str, float]:
        """Against the true return, a simulated person's labels (evaluation only): how many
        are wrong and, where the fit's selection (RIME) or the discriminator's flags judged
        them, how many of the wrong ones they caught, how many right ones they set aside, and
        so their precision and recall. {} without such labels."""
        person = data.sources == "simulated_human"
        if not person.any():
            return {}
        aside = np.zeros(len(data), bool)
        if selection is not None:
            aside[selection.dropped] = aside[selection.flipped] = True
        if self.gan is not None:
            aside |= np.isin(data.query_ids, self.gan.flagged)
        diff = self.store.true_return_differences(data.query_ids.tolist())
        score = score_selection(np.asarray(data.p), diff, aside, person)
        if selection is None and self.gan is None:
            return {DENOISE_PERSON_WRONG: float(score.wrong)}  # nothing judged the labels
        return {
            DENOISE_PERSON_WRONG: float(score.wrong),
            DENOISE_CAUGHT: float(score.caught),
            DENOISE_THROWN: float(score.thrown),
            DENOISE_PRECISION: score.precision,
            DENOISE_RECALL: score.recall,
        }
