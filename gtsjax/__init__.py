"""gtsjax: autonomous racing and overtaking RL in JAX, after Song et al. (ICRA 2021)."""

__version__ = "0.1.0"
