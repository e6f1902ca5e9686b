"""Safety: nothing a spec says reaches eval/exec or imports an arbitrary module, and no
path in a spec makes pifuzz write outside --out.

The static part reads every source file of the package and the adapters: code execution
primitives must not appear at all, and every way of importing code sits in the one gate of
the trust rule (``pifuzz_dsl/trust.py``, docs/security.md), apart from the allow-listed
SB3 classes and ``--trust-pickle``.
"""

from __future__ import annotations

import ast
import json
import shutil
from pathlib import Path

from typer.testing import CliRunner

from pifuzz_dsl.cli.main import app

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted([*ROOT.glob("pifuzz_dsl/**/*.py"), *ROOT.glob("envs/**/*.py")])
FORBIDDEN_CALLS = {"eval", "exec", "compile", "__import__"}
FORBIDDEN_ATTRS = {("pickle", "load"), ("pickle", "loads"), ("cloudpickle", "load"),
                   ("cloudpickle", "loads"), ("marshal", "loads"), ("dill", "load")}
IMPORT_MODULE_ALLOWED = {
    "pifuzz_dsl/trust.py": "import_resolved",  # the trust rule's one gate
    "pifuzz_dsl/policies/sb3_zip.py": "_policy_class|_policy_kwargs",  # allow-listed classes
}
IMPORT_PRIMITIVES = {"spec_from_file_location", "find_spec", "module_from_spec", "exec_module",
                     "SourceFileLoader", "source_to_code", "run_path", "run_module",
                     "load_module"}
"""Other ways to run a module's code (by the called attribute's name): only the trust gate
may use them. (``PathFinder.find_spec`` only reads folders, so it may be used anywhere.)"""
GATE = ("pifuzz_dsl/trust.py", {"import_resolved", "_module_file", "get_code",
                                 "exec_module", "find_spec"})
"""The trust gate's functions, its verified loader's and its spec-folder finder's."""
TRUSTED_LOAD = ("pifuzz_dsl/policies/sb3_zip.py", "_load_trusted")  # only with --trust-pickle


def calls(tree: ast.AST) -> list[tuple[str, ast.Call, str]]:
    """(dotted name, call, enclosing function) for every call in a module."""
    found: list[tuple[str, ast.Call, str]] = []

    def visit(node: ast.AST, func: str) -> None:
        for child in ast.iter_child_nodes(node):
            name = child.name if isinstance(child, ast.FunctionDef) else func
            if isinstance(child, ast.Call):
                f = child.func
                if isinstance(f, ast.Name):
                    found.append((f.id, child, name))
                elif isinstance(f, ast.Attribute):
                    base = f.value.id if isinstance(f.value, ast.Name) else "?"
                    found.append((f"{base}.{f.attr}", child, name))
            visit(child, name)

    visit(tree, "<module>")
    return found


def dotted(call: ast.Call) -> str:
    """The whole dotted name a call goes through (``importlib.util.find_spec``)."""
    parts: list[str] = []
    node: ast.AST = call.func
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    parts.append(node.id if isinstance(node, ast.Name) else "?")
    return ".".join(reversed(parts))


def test_no_code_execution_primitives_outside_documented_places() -> None:
    assert len(SOURCES) > 30
    problems = []
    for path in SOURCES:
        rel = path.relative_to(ROOT).as_posix()
        for name, call, func in calls(ast.parse(path.read_text(encoding="utf-8"))):
            where = f"{rel}:{call.lineno} in {func}"
            if name in FORBIDDEN_CALLS:
                problems.append(f"{where}: {name}()")
            if tuple(name.split(".", 1)) in FORBIDDEN_ATTRS:
                problems.append(f"{where}: {name}()")
            if name.rsplit(".", 1)[-1] in IMPORT_PRIMITIVES and not dotted(call).endswith(
                    "PathFinder.find_spec") and (rel != GATE[0] or func not in GATE[1]):
                problems.append(f"{where}: {name}() outside the trust gate")
            if name == "importlib.import_module":
                allowed = IMPORT_MODULE_ALLOWED.get(rel)
                if allowed is None or func not in allowed.split("|"):
                    problems.append(f"{where}: import_module outside the allow-listed places")
            if name == "algo_cls.load" and (rel, func) != TRUSTED_LOAD:
                problems.append(f"{where}: SB3's unpickling loader outside --trust-pickle")
            if name == "torch.load":
                keywords = {k.arg: k.value for k in call.keywords}
                flag = keywords.get("weights_only")
                if not (isinstance(flag, ast.Constant) and flag.value is True):
                    problems.append(f"{where}: torch.load without weights_only=True")
    assert not problems, "\n".join(problems)


def test_trusted_loader_is_only_reached_with_trust_pickle() -> None:
    source = (ROOT / TRUSTED_LOAD[0]).read_text(encoding="utf-8")
    uses = [line.strip() for line in source.splitlines() if "_load_trusted(" in line]
    assert len(uses) == 2  # its definition and one call
    lines = source.splitlines()
    call = next(i for i, line in enumerate(lines) if "= _load_trusted(" in line)
    assert lines[call - 1].strip() == "if trust_pickle:"


def test_a_spec_only_reads_its_paths_and_writes_only_into_out(tmp_path: Path,
                                                             monkeypatch) -> None:
    spec_dir = tmp_path / "specs"
    spec_dir.mkdir()
    shutil.copy(ROOT / "tests" / "fixtures" / "policies" / "highway_dqn_50k.zip",
                spec_dir / "dqn.zip")
    text = (ROOT / "specs" / "highway.relax").read_text(encoding="utf-8")
    text = text.replace('policy "policies/highway_dqn.zip"', 'policy "dqn.zip"')
    assert 'policy "dqn.zip"' in text
    (spec_dir / "h.relax").write_text(text, encoding="utf-8")

    def snapshot(root: Path) -> dict[str, tuple[int, int]]:
        return {p.relative_to(root).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
                for p in root.rglob("*")}

    before = snapshot(tmp_path)
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["fuzz", str(spec_dir / "h.relax"), "--out",
                                      str(tmp_path / "out"), "--pool-size", "2", "--quiet",
                                      "--oracle", "failureseedbug"])
    assert result.exit_code == 0, result.output
    after = snapshot(tmp_path)
    written = {k for k in after if k not in before or after[k] != before[k]}
    assert all(k == "out" or k.startswith("out/") for k in written), written
    assert {k for k in written if k.startswith("out/")} == {
        f"out/{n}" for n in ("campaign.json", "spec.ir.json", "pool.jsonl", "bugs.jsonl",
                             "errors.jsonl", "summary.json", "campaign.lock")}
    meta = json.loads((tmp_path / "out" / "campaign.json").read_text())
    assert meta["policy"]["source"].endswith("dqn.zip")
