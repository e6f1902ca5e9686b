"""Templates that ``pifuzz init`` fills in (package data: read with importlib.resources)."""
