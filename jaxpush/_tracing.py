"""Whether a value is concrete (inspectable now) or a tracer inside ``jit``/``vmap``/``grad``."""

import jax


def is_concrete(x) -> bool:
    """True unless ``x`` is a JAX tracer; value checks run only on concrete inputs."""
    return not isinstance(x, jax.core.Tracer)
