"""The float64 guard: jaxpush turns float64 on at import and refuses to run without it."""

import jax


def require_float64(where: str) -> None:
    """Raise ``RuntimeError`` naming ``where`` if JAX's float64 mode is off (it was turned off
    after ``import jaxpush``): in float32 the information weights, which span ten orders of
    magnitude, would lose precision silently."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            f"{where}: JAX's float64 mode is off (jax_enable_x64 was set to False after importing jaxpush); "
            "jaxpush runs in float64 only: call jax.config.update('jax_enable_x64', True)")
