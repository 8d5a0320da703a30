"""valex: actors for validity-based exploration training (see the project README)."""

__version__ = "0.1.0"
