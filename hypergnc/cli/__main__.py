"""``python -m hypergnc.cli``: the same command line as the ``hypergnc`` script."""

from hypergnc.cli import main

if __name__ == "__main__":
    main()
