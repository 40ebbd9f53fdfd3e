"""mboil_jax: model-based offline imitation learning with non-expert data, in JAX."""

__version__ = "0.1.0"
