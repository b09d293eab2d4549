"""The tuned-parameter file: its one definition, reader and writer.

The implementation lives in :mod:`jaxest.logs.tuned` (the file's format is described
there); this module keeps the import path ``jaxest.tuned`` and re-exports its public names.
"""

from jaxest.logs.tuned import FORMAT, VARIANCES, VERSION, TunedFileError, check, read, write

__all__ = ["FORMAT", "VARIANCES", "VERSION", "TunedFileError", "check", "read", "write"]
