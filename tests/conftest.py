"""Test-wide setup: importing jaxest first enables float64 for every test module."""

import jaxest  # noqa: F401
