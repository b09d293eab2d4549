"""``python -m jaxest``: the ``jaxest`` command line (:data:`jaxest.cli.app`), for an
environment whose scripts directory is not on ``PATH``."""

from jaxest.cli import app

if __name__ == "__main__":
    app(prog_name="jaxest")
