"""What is learned from the person, in JAX: the reward model and the discriminator.

``reward_model`` (the ensemble, its fit, relabelling) with ``reward_config`` (its settings
and a fit's outcome) and ``reward_fns`` (its pure functions); ``fit``: the early-stopped
minibatch fit both models share; ``denoise``: which labels a fit trusts (RIME, out-of-fold
verdicts); ``warm_start``: RIME's warm start toward PEBBLE's pre-training reward;
``discriminator`` with ``discriminator_fns``: the paper's C2. Networks come from
:mod:`gapref.rl.nets`; nothing here imports the policy learner's updates.
"""
