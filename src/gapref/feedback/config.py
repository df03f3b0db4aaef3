"""The feedback loop's settings: who answers, how many labels and when, how queries are cut
and chosen, and how the answers weigh in the reward fit. A method preset
(:data:`gapref.presets.METHODS`) sets most of them; the defaults are synthetic-175's, the
default method."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, ClassVar

import tyro

from gapref.checks import AT_LEAST_ZERO, POSITIVE, Range, check_ranges
from gapref.errors import ConfigError
from gapref.teachers import needs_of


@dataclass(frozen=True)
class FeedbackConfig:
    """Feedback: who answers, how many labels and when, which queries (--method sets these)."""

    teacher: str | None = "oracle"
    """Who answers: oracle, simulated_human or web (a person on the page); None trains on the
    true reward (real-reward)."""
    labels_initial: int = 175
    """Labels asked in the first round (gan-*: the person's batch that trains the
    discriminator)."""
    labels_per_round: int = 175
    """Labels asked in every later round."""
    feedback_every: int = 20_000
    """Env steps between feedback rounds (at most --feedback-episodes episodes apart)."""
    feedback_episodes: int | None = 100
    """Rounds come at least once every this many episodes of the env's time limit: the
    paper's "every 100 episodes" on an env whose episodes are short (Reacher-v5's 50 steps:
    every 5,000 steps), where --feedback-every alone would leave a short run one round. None:
    --feedback-every alone. No effect on the preset envs (1,000-step episodes)."""
    label_budget: int = 1750
    """Most labels asked over the whole run (the discriminator's included)."""
    query_selection: str = "uniform"
    """How queries are picked: uniform, disagreement, entropy."""
    candidates_per_query: int = 10
    """Candidate pairs drawn per query for disagreement/entropy selection."""
    segment_length: int | None = None
    """Steps per segment (H). Default: 50, and for --teacher web about 1.5 s of simulated time,
    from the env's dt (Hopper: 188 steps), long enough for a person to judge."""
    query_window: int = 50_000
    """Candidate segments come from the most recent this many env steps."""
    same_episode_pairs: bool = False
    """Both segments of a query come from one episode, starting at two random steps of one
    stretch of five segment lengths, instead of from any two episodes; the default segment is
    then at most a fifth of an episode. Where each episode has its own goal (Reacher's target)
    and lasts one segment, two episodes' returns differ mostly by where the goal fell, which
    the policy cannot change; two stretches of one episode differ by what the policy did. On
    by default where the env's episodes are no longer than a segment and no --segment-length
    or person on the page is given (gapref.config.env_defaults: Reacher-v5, where it took
    synthetic-175 from 0.68 to 0.84 of real-reward's normalised score at 40k steps,
    docs/experiments/reward-inputs.md); off elsewhere."""
    same_episode_share: float = 1.0
    """With --same-episode-pairs, the share of each round's pairs cut from one episode, in
    [0, 1]; the rest pair stretches of the same length from any two episodes, which compare
    how close two episodes came to their own goals."""
    policy_vs_best: float = 0.0
    """The share of each round's queries, once r̂ is fitted, that set a segment of the newest
    policy (from the last --policy-window env steps) against one of the segments of the query
    window that r̂ ranks highest (the best of --candidates-per-query per query, each used once,
    sides drawn at random), in [0, 1]. The actor climbs toward what r̂ rates best; these
    queries ask the person whether that is better than what the policy does now, where r̂'s
    mistakes cost the most. The rest are chosen by --query-selection. 0: none."""
    policy_window: int = 10_000
    """With --policy-vs-best, the newest policy's segments come from this many last env steps."""
    human_budget: int = 0
    """Most labels asked of the person in a GAN-assisted run (gan-50: 100)."""
    discriminator: Annotated[bool, tyro.conf.Suppress] = False
    """GAN-assisted (set by gan-50 and gan-175): the first labels train the discriminator,
    which then answers in the person's place."""
    pretrain_steps: int = 0
    """PEBBLE's unsupervised pre-training: env steps after --learning-starts that maximise the
    k-NN state entropy before the first label is asked, then the critics are reset (pebble and
    surf 5000)."""
    label_while_training: bool = True
    """With a person on the page (--teacher web) and no discriminator, training goes on while
    they label: answers are used at the next fit, and the trainer waits only when a round is
    due and the person has not finished the one before (and for the first round, before which
    there is nothing to learn from). --no-label-while-training waits for every round."""
    absorbing_states: bool = True
    """A fall (termination) leads to an absorbing state whose own r̂, learned from the padding
    of segments that fell, is earned for ever (DAC); --no-absorbing-states bootstraps 0 there,
    as gapref 0.1 did, which makes falling free under a zero-mean r̂. No effect on real-reward."""
    gan_loss_weight: float = 1.0
    """Weight of L_g (the discriminator's labels, eq. 6) beside L_a (the person's, eq. 5)."""
    flag_threshold: float = 0.9
    """A person's label is flagged as a likely mistake when the discriminator's q contradicts it
    with at least this confidence, in [0.5, 1]."""
    flagged_weight: float = 1.0
    """Weight in the reward fit of flagged human labels (1: not down-weighted)."""
    reask: int = 0
    """Up to this many of the person's labels a round are asked of them again: those the last
    reward fit set aside or flipped (--reward-denoise rime) and those the discriminator
    confidently contradicts (gan methods). The same pair becomes a new query, billed and
    counted in --label-budget like any other; the first answer stays, so a pair answered two
    ways teaches "unsure". A pair is asked at most twice. 0: never."""

    @property
    def uses_preferences(self) -> bool:
        return self.teacher is not None

    def first_round_step(self, learning_starts: int) -> int:
        """The env step of the first round: after the random warm-up and PEBBLE's
        pre-training, if any."""
        return learning_starts + self.pretrain_steps

    def rounds_in(self, steps: int, learning_starts: int, num_envs: int = 1) -> int:
        """Feedback rounds a run of ``steps`` env steps holds (the label budget may end them
        sooner). The training loop asks whether a round is due after each step of its
        ``num_envs`` envs, at env steps n, 2n, ... up to the first multiple of n at or past
        ``steps``, and runs at most one round a time: so a round falls on the last step when
        the rounds' spacing divides what follows the first, and the rounds fall behind when
        the spacing is under n."""
        start = self.first_round_step(learning_starts)
        final = math.ceil(steps / num_envs) * num_envs
        if final < start:
            return 0
        due = (final - start) // self.feedback_every + 1
        checks = final // num_envs - max(math.ceil(start / num_envs), 1) + 1
        return min(due, checks)

    RANGES: ClassVar[dict[str, Range]] = {
        "flag_threshold": Range(0.5, 1.0),
        "same_episode_share": Range(0.0, 1.0),
        "policy_vs_best": Range(0.0, 1.0),
        "policy_window": POSITIVE,
        "gan_loss_weight": AT_LEAST_ZERO,
        "flagged_weight": AT_LEAST_ZERO,
        "reask": AT_LEAST_ZERO,
        "pretrain_steps": AT_LEAST_ZERO,
        "candidates_per_query": POSITIVE,
        "query_window": POSITIVE,
        "feedback_every": POSITIVE,
        "feedback_episodes": POSITIVE,
    }
    """What each number accepts (gapref.checks); the label counts, only where labels are asked
    (:meth:`check`)."""

    def check(self) -> None:
        """ConfigError (one sentence) for the first setting out of its range."""
        check_ranges(self)
        counts = ("labels_initial", "labels_per_round", "label_budget")
        needed = (counts if self.uses_preferences else ()) + (
            ("human_budget",) if self.discriminator else ()
        )
        check_ranges(self, dict.fromkeys(needed, POSITIVE))
        if self.same_episode_share != 1.0 and not self.same_episode_pairs:
            raise ConfigError(
                f"--same-episode-share {self.same_episode_share} needs --same-episode-pairs; "
                "without it every pair is of two episodes."
            )
        if self.policy_window != FeedbackConfig.policy_window and not self.policy_vs_best:
            raise ConfigError(
                f"--policy-window {self.policy_window} needs --policy-vs-best above 0; without "
                "it no query sets the newest policy against r̂'s best."
            )


#: Steps per segment by default for scripted teachers.
SCRIPTED_SEGMENT_STEPS = 50
#: Segment lengths of one episode that both segments of a same-episode pair are cut from.
SAME_EPISODE_SPAN = 5


def feedback_every_of(config: FeedbackConfig, time_limit: int | None) -> int:
    """Env steps between a run's rounds: ``feedback_every``, or ``feedback_episodes``
    episodes of ``time_limit`` steps where that is sooner."""
    if config.feedback_episodes is None or time_limit is None:
        return config.feedback_every
    return max(1, min(config.feedback_every, config.feedback_episodes * time_limit))


def segment_length_of(config: FeedbackConfig, dt: float, time_limit: int | None = None) -> int:
    """The segment length a run uses: ``segment_length``, else 50 steps, or ~1.5 s of
    simulated time (``dt`` seconds a step) for a person on the labeling page, and never more
    than the env's ``time_limit`` (its episodes' most steps; a fifth of it with same-episode
    pairs, :data:`SAME_EPISODE_SPAN`): a segment never spans two episodes, so a longer one
    could only be cut from an episode that fell."""
    if config.segment_length is not None:
        return config.segment_length
    seconds = needs_of(config.teacher).segment_seconds
    length = SCRIPTED_SEGMENT_STEPS if seconds is None else max(1, round(seconds / dt))
    if time_limit is None:
        return length
    most = time_limit // SAME_EPISODE_SPAN if config.same_episode_pairs else time_limit
    return max(1, min(length, most))
