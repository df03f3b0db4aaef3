"""The named presets, as data: envs (their task sentence), methods (the paper's Table 1 rows
and the baselines beside them), network sizes and learners. A preset is chosen by name on the
command line and is a partial config (:data:`Preset`); ``gapref.config`` applies it."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EnvPreset:
    """What gapref knows about an env beyond its Gymnasium id."""

    task: str
    """The behaviour in words, shown to a person who labels (the paper's C1 criterion)."""
    forward: bool = False
    """The task moves the robot forward along +x, and MuJoCo's ``qpos[0]`` is its x: a run's
    report says how far its recorded episode went."""


#: The paper's four robots and Walker2d, and three Control Suite tasks. Any other Gymnasium
#: MuJoCo id or Control Suite id works as well.
ENV_PRESETS: dict[str, EnvPreset] = {
    "Swimmer-v5": EnvPreset(task="swim forward (to the right) as fast as possible", forward=True),
    "Hopper-v5": EnvPreset(task="hop forward (to the right) fast without falling", forward=True),
    "HalfCheetah-v5": EnvPreset(
        task="run forward (to the right) as fast as possible", forward=True
    ),
    "Ant-v5": EnvPreset(task="walk forward (along +x) fast without flipping over", forward=True),
    "Walker2d-v5": EnvPreset(task="walk forward (to the right) fast without falling", forward=True),
    # The DeepMind Control Suite tasks of the preference-based RL papers (gapref.dmc): each
    # sentence is what the task's reward pays for.
    "dm_control/walker-walk-v0": EnvPreset(task="walk forward (to the right), upright, at 1 m/s"),
    "dm_control/cheetah-run-v0": EnvPreset(task="run forward (to the right) at 10 m/s or faster"),
    "dm_control/quadruped-walk-v0": EnvPreset(task="walk forward upright at 0.5 m/s or faster"),
}


Preset = dict[str, object]
"""A partial config: settings of ``gapref train`` by their flag names (``labels_initial`` for
``--labels-initial``), applied over the defaults with :func:`gapref.config.override` (each
component's ``dataclasses.replace``). A flag given on the command line wins over a preset."""


_PERSON_100: Preset = {
    "teacher": "simulated_human",
    "labels_initial": 50,
    "labels_per_round": 5,
    "feedback_every": 10_000,
    "label_budget": 100,
}
"""gan-50's person budget on gan-50's schedule: human-100, pebble and surf compare at it."""


_PEBBLE: Preset = _PERSON_100 | {"query_selection": "disagreement", "pretrain_steps": 5_000}


#: The paper's Table 1 rows and the baselines beside them. The paper schedules rounds "every
#: 100 episodes" or "per episode"; episodes of a learning hopper grow from ~20 to 1000 steps,
#: so rounds are placed every ``feedback_every`` env steps instead.
METHODS: dict[str, Preset] = {
    # SAC on the environment's reward: the upper reference line.
    "real-reward": {
        "teacher": None,
        "labels_initial": 0,
        "labels_per_round": 0,
        "feedback_every": 10_000,
        "label_budget": 0,
    },
    # The same learner on a behaviour's scripted score (--behaviour): that behaviour's ceiling.
    "behaviour-reward": {
        "teacher": None,
        "labels_initial": 0,
        "labels_per_round": 0,
        "feedback_every": 10_000,
        "label_budget": 0,
    },
    # A synthetic oracle: 175 labels first, then 175 per round (paper: per 100 episodes).
    # These are the defaults (gapref.feedback.config), so the preset sets nothing.
    "synthetic-175": {},
    # A (simulated) person: 175 or 345 labels first, then 6 online clips per round; the
    # budget keeps the bill under the paper's "less than 1 hour" at 5 s a label.
    "human-175": {
        "teacher": "simulated_human",
        "labels_initial": 175,
        "labels_per_round": 6,
        "feedback_every": 1_000,
        "label_budget": 700,
    },
    "human-345": {
        "teacher": "simulated_human",
        "labels_initial": 345,
        "labels_per_round": 6,
        "feedback_every": 1_000,
        "label_budget": 700,
    },
    # "An oracle with 700 labels": human-345's schedule and budget, answered by the
    # oracle (the higher true return, no mistakes): what 700 labels can teach at best.
    "oracle-700": {
        "teacher": "oracle",
        "labels_initial": 345,
        "labels_per_round": 6,
        "feedback_every": 1_000,
        "label_budget": 700,
    },
    # Christiano et al. 2017: reward ensemble, queries chosen by its disagreement, 700 labels.
    "christiano": {
        "teacher": "simulated_human",
        "labels_initial": 100,
        "labels_per_round": 50,
        "feedback_every": 10_000,
        "label_budget": 700,
        "query_selection": "disagreement",
    },
    # An ablation of gan-50: the same person's budget of 100 labels (50 first, then 5 every
    # 10k steps, as gan-50's audits and fine-tunes come) and the same actor objective, but no
    # discriminator answering in the person's place. What the discriminator adds is gan-50
    # against this row.
    "human-100": _PERSON_100 | {"actor_objective": "preference"},
    # The control of human-100: its schedule, budget and actor objective, answered by the
    # oracle (no mistakes). The gap between the two is the person's noise, not the count.
    "oracle-100": _PERSON_100 | {"teacher": "oracle", "actor_objective": "preference"},
    # A person with ~21 minutes: 250 labels (100 first, then 17 every 10k steps), RIME's label
    # selection on: the highest mean of the person-taught rows on all three envs (docs/results.md).
    "human-250": _PERSON_100
    | {
        "actor_objective": "preference",
        "reward_denoise": "rime",
        "labels_initial": 100,
        "labels_per_round": 17,
        "label_budget": 250,
    },
    # PEBBLE (Lee et al. 2021): unsupervised pre-training on the k-NN state entropy, then
    # queries chosen by the ensemble's disagreement, the buffer relabelled after every fit.
    # The person's budget and schedule are human-100's, so the three rows compare at 100.
    "pebble": _PEBBLE,
    # SURF (Park et al. 2022), on PEBBLE as in its paper: each reward-model member also fits
    # unlabeled pairs it is >= 99% sure of, and labeled pairs are compared on temporal crops
    # of 90-100% of the segment.
    "surf": _PEBBLE | {"temporal_crop": 0.9, "pseudo_label_threshold": 0.99},
    # QPA (Hu et al. 2024), on PEBBLE as in its paper, at human-100's budget and schedule:
    # queries from the newest policy's own rollouts (the last 10k steps), hybrid replay (half
    # of each SAC minibatch from the newest 10k transitions), and 20 temporally cropped copies
    # of each labeled pair in every epoch of a reward fit. Its queries are drawn uniformly
    # from that window, not by disagreement.
    "qpa": _PERSON_100
    | {
        "pretrain_steps": 5_000,
        "query_window": 10_000,
        "replay_recent_share": 0.5,
        "replay_recent_rows": 10_000,
        "temporal_crop": 0.9,
        "reward_augmentations": 20,
    },
    # REED (Metcalf et al. 2023) on human-100: before every fit the reward members' layers
    # learn from every stored transition to predict the next state's embedding (1000 steps
    # of 128 per member), so the labels pick among features the dynamics already tell apart.
    "reed": _PERSON_100 | {"actor_objective": "preference", "reward_dynamics_steps": 1_000},
    # The paper's GAN-assisted methods: the person labels 50 (175) pairs to train the
    # discriminator, which then labels up to 200 (175) pairs a round, those it is confident
    # of; sparse audits and fine-tunes after that, within a human budget of 100 (250) labels.
    # gan-50's 200 a round: its answers cost no person's time, and at 50 a round its share of
    # the labels could not pass 82% over a 100k run (the aim is 95%).
    "gan-50": {
        "teacher": "simulated_human",
        "labels_initial": 50,
        "labels_per_round": 200,
        "feedback_every": 10_000,
        "label_budget": 10_000,
        "discriminator": True,
        "human_budget": 100,
        "actor_objective": "preference",
    },
    "gan-175": {
        "teacher": "simulated_human",
        "labels_initial": 175,
        "labels_per_round": 175,
        "feedback_every": 10_000,
        "label_budget": 10_000,
        "discriminator": True,
        "human_budget": 250,
        "actor_objective": "preference",
    },
}


#: Network sizes. The defaults (each component's config) are the usual SAC's (CleanRL, SB3,
#: Tianshou, SBX: 256 256) with PEBBLE/SURF-sized reward models. On Hopper SAC at 256 256
#: learned no better per env step than at the paper's 64 64; CrossQ, run at 256 256, is what
#: learns fastest (docs/experiments/learner.md). The discriminator keeps the paper's size, as
#: it is trained on 50-250 labels only.
NETS: dict[str, Preset] = {
    "default": {},
    # The paper as written: actor 2 x 64, critics 1 x 64, reward model and discriminator 2 x 64.
    "paper": {
        "actor_hidden": (64, 64),
        "critic_hidden": (64,),
        "reward_hidden": (64, 64),
        "discriminator_hidden": (64, 64),
    },
    # Every network 32 32: a run that checks an env, a behaviour or a set-up end to end in a
    # fraction of the default's time, not one that learns the task well. The test suite's
    # runs use it.
    "tiny": {
        "actor_hidden": (32, 32),
        "critic_hidden": (32, 32),
        "reward_hidden": (32, 32),
        "discriminator_hidden": (32, 32),
    },
}


#: The actor-critics: each sets every SAC field in which they differ.
LEARNERS: dict[str, Preset] = {
    # Twin critics with Polyak-averaged targets (Haarnoja et al. 2018), SB3's and CleanRL's rate.
    "sac": {"crossq": False, "policy_delay": 1, "adam_b1": 0.9, "lr": 3e-4},
    # Batch-renormalised critics without targets (Bhatt et al. 2024) with SBX's CrossQ optimiser
    # settings. SBX also batch-renormalises the actor and makes the critics 1024 wide; gapref
    # keeps a plain actor and 256-wide critics (2048 ran at under 10 env steps/s here).
    "crossq": {"crossq": True, "policy_delay": 3, "adam_b1": 0.5, "lr": 1e-3},
}


#: The method a person on the labeling page gets when no --method is given: the one the 100k
#: grid recommends to a person (docs/results.md, "Which preset to use").
PERSON_METHOD = "human-100"


#: The actor's objectives: SAC's, or SAC's with the paper's eq. 8 term on labeled pairs.
ACTOR_OBJECTIVES = ("sac", "preference")
