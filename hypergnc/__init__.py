"""hypergnc: one hypernetwork policy for many GNC tasks on thruster-driven space robots."""

import logging

__version__ = "0.1.0"

# A library logs, the application decides where to: `hypergnc --log-level` (the CLI) adds a handler; without one
# nothing is printed (not even Python's last-resort warnings).
logging.getLogger("hypergnc").addHandler(logging.NullHandler())
