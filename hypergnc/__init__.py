"""hypergnc: one hypernetwork policy for many GNC tasks on thruster-driven space robots."""

__version__ = "0.1.0"
