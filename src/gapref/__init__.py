"""gapref: GAN-assisted preference-based reinforcement learning (Zhan, Tao and Cao)."""

__version__ = "0.1.0"
