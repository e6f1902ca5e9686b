"""Limits on what the front end accepts, each reported as a located diagnostic.

A spec is user input; these bounds keep every phase after the parser (checker, IR,
runtime, engine), all of which walk trees recursively, far from Python's recursion limit
and from unbounded memory, whatever the file holds. They are generous: the shipped specs
use a few percent of each, and the 10,000-line benchmark spec (``bench/bench_compile.py``)
stays well inside them.
"""

from __future__ import annotations

MAX_SOURCE_BYTES = 4 * 2**20
"""Largest spec file (RLX107); the CLI refuses a larger file before reading it."""

MAX_STRING_CHARS = 1024
"""Longest string literal, quotes excluded (RLX108): descriptions, ids, paths."""

MAX_OPERATIONS = 10_000
"""Most `relax`/`unrelax` operations in one spec (RLX109)."""

MAX_DEPTH = 200
"""Deepest tree of AST nodes (RLX106): an expression, a type or nested `for` loops. A node
that keeps its children in a list (a call's arguments, a path's steps, a record's fields,
a loop's body) counts two levels, as pydantic's serializer counts them. The declarations
around such a tree add a bounded few levels, so a whole spec stays below the serializer's
limit of about 255 (``model_dump_json`` raises past it, ``model_dump`` silently
degrades), and everything that recurses once or a few times per level stays well inside
Python's default limit of 1000 frames."""

BALANCE_AFTER = 64
"""A flat chain of one associative operator (``a + b + ...``, ``p and q and ...``, also
``*`` and ``or``) with more terms than this is grouped as a balanced tree instead of the
left-nested one the grammar describes, so a 20,000-term sum is 15 levels deep, not
20,000. Shorter chains keep the left-nested grouping (and so their IR)."""
