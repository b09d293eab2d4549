"""Process-wide JAX configuration, applied once when :mod:`jaxest` is imported.

jaxest computes in float64 throughout: the biped contact law is stiff (Jacobian entries of
order 1e4 1/s) and covariances span many decades, so float32 loses the information the
filter needs. ``jax_enable_x64`` is a process-wide JAX flag; importing :mod:`jaxest` (or
:mod:`tuning`, which imports it) turns it on before any array is created. Code that needs
float32 elsewhere in the same process must not import jaxest.
"""

import jax

jax.config.update("jax_enable_x64", True)
