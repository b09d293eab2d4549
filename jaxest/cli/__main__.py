"""``python -m jaxest.cli``: the ``jaxest`` command line (:data:`jaxest.cli.app`)."""

from jaxest.cli import app

if __name__ == "__main__":
    app()
