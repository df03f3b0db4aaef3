"""The policy learner: SAC and CrossQ in JAX, flax networks, optax optimisers, each update
one jitted pure function.

``nets``: the MLPs, their ensembles and batch renormalisation; ``spec``: the learner's
config and what jit treats as constant; ``sac``: its state and one update; ``losses``,
``policy``; ``buffers``: the device-held replay and minibatches; ``exploration``: PEBBLE's
pre-training reward; ``agent``: the jitted multi-step calls and the ``SAC`` wrapper. It
knows nothing of preferences but the reward it is handed (and eq. 8's labeled states).
"""
