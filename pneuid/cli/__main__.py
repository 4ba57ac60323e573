"""``python -m pneuid.cli``: the ``pneuid`` command line."""

from pneuid.cli import main

if __name__ == "__main__":  # pragma: no cover
    main()
