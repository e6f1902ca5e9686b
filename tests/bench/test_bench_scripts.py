"""The one-off scripts under ``bench/`` keep up with the engine they measure.

They run only by hand (minutes each), so nothing else would notice when the engine's
bench module drops a name they use (``bench.DOMAINS`` went when the campaign builder
came, and two scripts broke silently). Each script is compiled, and every attribute it
reads from ``pifuzz_dsl.engine.bench`` must exist."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from pifuzz_dsl.engine import bench

SCRIPTS = sorted((Path(__file__).resolve().parents[2] / "bench").glob("*.py"))


def test_there_are_scripts() -> None:
    assert len(SCRIPTS) >= 3


@pytest.mark.parametrize("path", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_every_bench_name_a_script_uses_exists(path: Path) -> None:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    aliases = {a.asname or a.name.rsplit(".", 1)[-1]
               for node in ast.walk(tree) if isinstance(node, ast.ImportFrom | ast.Import)
               for a in node.names
               if (isinstance(node, ast.ImportFrom) and node.module == "pifuzz_dsl.engine"
                   and a.name == "bench")
               or (isinstance(node, ast.Import) and a.name == "pifuzz_dsl.engine.bench")}
    used = {node.attr for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
            and node.value.id in aliases}
    missing = sorted(n for n in used if not hasattr(bench, n))
    assert not missing, f"{path.name} uses bench.{', bench.'.join(missing)}"
