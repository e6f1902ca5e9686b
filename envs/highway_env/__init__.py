"""highway-env's ``highway-fast-v0`` (2 lanes) as a pifuzz domain."""
