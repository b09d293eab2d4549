"""jaxest: differentiable, batched EKF state estimation for biped robot logs.

Importing this package enables float64 in JAX for the whole process (see ``jaxest._config``).
"""

from jaxest import _config  # noqa: F401  (must run before anything creates arrays)

__version__ = "0.1.0"
