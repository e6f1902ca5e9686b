"""The long run of the differential test: ≥ 100,000 random specs (``make differential``).

Same generator and oracle as ``tests/compiler/test_differential.py``
(``tests/fixtures/spec_gen.py``, ``tests/fixtures/spec_oracle.py``), but a finding does
not stop the run: every one is written to ``OUT/findings.jsonl`` (the spec's text, the
operation, the mode, the kind, the states before and after), the shortest spec of each
class (schema, mode, kind) to ``OUT/shortest/``, and the counts to ``OUT/summary.json``.
Exit status 1 when anything was found.

    .venv/bin/python bench/bench_differential.py --examples 100000 --out build/differential
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, Phase, given, seed, settings, target

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))  # for `tests.fixtures`; an installed pifuzz_dsl comes first

from tests.fixtures.spec_gen import DOMAINS, GenSpec, check_generated, specs  # noqa: E402


def _jsonable(x: Any) -> Any:
    return json.loads(json.dumps(x, default=repr))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--examples", type=int, default=100_000, help="specs in all")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--domains", default=",".join(sorted(DOMAINS)),
                    help="comma-separated schemas (default: all)")
    ap.add_argument("--states", type=int, default=4, help="states per spec (and as many "
                    "adapter-schema states for the check=True run)")
    ap.add_argument("--out", type=Path, default=ROOT / "build" / "differential")
    args = ap.parse_args(argv)
    domains = [d for d in args.domains.split(",") if d]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "shortest").mkdir(exist_ok=True)
    findings_path = args.out / "findings.jsonl"
    findings_path.write_text("")
    counts: Counter[str] = Counter()
    classes: Counter[str] = Counter()
    shortest: dict[str, int] = {}
    start = time.monotonic()
    per_domain = -(-args.examples // len(domains))

    for i, domain in enumerate(domains):
        @seed(args.seed * 1000 + i)
        @settings(max_examples=per_domain, deadline=None, database=None, derandomize=False,
                  phases=[Phase.generate, Phase.target],
                  suppress_health_check=list(HealthCheck))
        @given(specs(domain))
        def run(g: GenSpec) -> None:
            r = check_generated(g, n_states=args.states, seeds_per_state=2, limit_s=1.0)
            counts["specs"] += 1
            counts["operations"] += r.n_ops
            counts["accepted"] += r.n_accepted
            for _, rep in r.parts:
                counts["applications"] += rep.applications
                counts["applied"] += rep.applied
            target(float(r.n_accepted), label="accepted operations")
            if r.findings:
                counts["specs_with_findings"] += 1
            with findings_path.open("a", encoding="utf-8") as fh:
                for text, f in r.findings:
                    key = f"{g.domain}-{f.mode}-{f.kind}"
                    classes[key] += 1
                    fh.write(json.dumps(_jsonable({
                        "class": key, "domain": g.domain, "op": f.op, "mode": f.mode,
                        "kind": f.kind, "detail": f.detail, "spec": text,
                        "before": f.before, "after": f.after}), sort_keys=True) + "\n")
                    if key not in shortest or len(text) < shortest[key]:
                        shortest[key] = len(text)
                        (args.out / "shortest" / f"{key}.relax").write_text(
                            f"# {f.text()}\n{text}", encoding="utf-8")
            n = counts["specs"]
            if n % 1000 == 0:
                el = time.monotonic() - start
                print(f"{n} specs ({g.domain}), {counts['accepted']} clean operations, "
                      f"{sum(classes.values())} findings, {el:.0f} s ({n / el:.0f}/s)",
                      flush=True)

        run()

    elapsed = time.monotonic() - start
    summary = {
        "examples": counts["specs"], "operations": counts["operations"],
        "accepted_operations": counts["accepted"], "applications": counts["applications"],
        "applied": counts["applied"], "specs_with_findings": counts["specs_with_findings"],
        "findings": sum(classes.values()), "classes": dict(sorted(classes.items())),
        "elapsed_s": round(elapsed, 1), "seed": args.seed, "domains": domains,
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 1 if classes else 0


if __name__ == "__main__":
    raise SystemExit(main())
