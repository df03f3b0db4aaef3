"""The JAX learning core: flax networks, optax optimisers, each update one jitted pure function.

``nets`` holds the MLP and the ensemble of MLPs (twin critics, reward ensemble,
discriminator); ``sac`` holds SAC's losses, its state pytree, the device-held replay buffer and
the jitted updates.
"""
