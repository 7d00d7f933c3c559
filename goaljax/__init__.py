"""goaljax: Goal-driven Active Learning (GoAL) on the Fetch and ShadowHand goal tasks, in JAX."""

__version__ = "0.1.0"
