"""pifuzz: relaxation-based metamorphic testing of learned action policies."""

__version__ = "0.1.0"
