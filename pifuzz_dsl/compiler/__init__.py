"""The .relax compiler: semantic checks, monotonicity proof, lint, IR, runtime operators."""
