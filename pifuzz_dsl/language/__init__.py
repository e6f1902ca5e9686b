"""The .relax language front end: parser, AST, diagnostics, formatter."""
