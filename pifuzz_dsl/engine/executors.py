"""Where oracles run: in the campaign's process, or in a pool of worker processes.

Judging a pool state is a pure function of the state and the master seed (every random
choice inside is keyed by the pool index), so it can run anywhere. Executors hand back
judgements in pool order, whatever order the workers finish in: the campaign records
bugs in that order, so ids and files are the same for every executor and worker count.

Each worker builds its adapter, policy and compiled operators once, from a picklable
``ContextFactory``, and keeps them for every state it judges (spawn-safe: nothing is
inherited from the parent process).
"""

from __future__ import annotations

import multiprocessing
from collections import Counter
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol

from pifuzz_dsl.engine.adapter import EnvAdapter
from pifuzz_dsl.engine.fuzzer import PoolEntry
from pifuzz_dsl.engine.oracles import ORACLES, Finding, OracleContext, StateEvaluation


@dataclass
class StateJudgement:
    """Everything the oracles said about one pool state."""

    index: int
    verdicts: dict[str, bool]
    findings: list[Finding]
    seconds: dict[str, float]
    rejections: Counter[str] = field(default_factory=Counter)
    rollouts: int = 0
    steps: int = 0


def judge_state(context: OracleContext, oracles: list[str], entry: PoolEntry) -> StateJudgement:
    import time

    before = (context.rollouts.stats.rollouts, context.rollouts.stats.steps)
    evaluation = StateEvaluation(context, entry)
    verdicts: dict[str, bool] = {}
    seconds: dict[str, float] = {}
    findings: list[Finding] = []
    for name in oracles:
        started = time.monotonic()
        result = ORACLES[name](evaluation)
        seconds[name] = time.monotonic() - started
        verdicts[name] = result.flagged
        findings.extend(result.findings)
    rejections: Counter[str] = Counter()
    for stream in (evaluation.unrelaxed, evaluation.relaxed):
        rejections.update(stream.rejections)
    return StateJudgement(
        index=entry.index,
        verdicts=verdicts,
        findings=findings,
        seconds=seconds,
        rejections=rejections,
        rollouts=context.rollouts.stats.rollouts - before[0],
        steps=context.rollouts.stats.steps - before[1],
    )


class ContextFactory(Protocol):
    """Builds, inside a worker, the oracle context a campaign uses. Must be picklable."""

    def build(self) -> tuple[OracleContext, EnvAdapter]: ...


class Executor(Protocol):
    def submit(self, entry: PoolEntry) -> None: ...

    def ready(self) -> list[StateJudgement]:
        """Judgements finished so far that continue the pool order (non-blocking)."""
        ...

    def finish(self) -> list[StateJudgement]:
        """Wait for everything submitted; the remaining judgements in pool order."""
        ...

    def close(self) -> None: ...


class SerialExecutor:
    """Judges each state on submission, in the campaign's own process."""

    def __init__(self, context: OracleContext, oracles: list[str]) -> None:
        self.context = context
        self.oracles = oracles
        self._done: list[StateJudgement] = []

    def submit(self, entry: PoolEntry) -> None:
        self._done.append(judge_state(self.context, self.oracles, entry))

    def ready(self) -> list[StateJudgement]:
        done, self._done = self._done, []
        return done

    def finish(self) -> list[StateJudgement]:
        return self.ready()

    def close(self) -> None:
        pass


_WORKER: dict[str, Any] = {}


def _worker_init(factory: ContextFactory, oracles: list[str]) -> None:
    import torch

    torch.set_num_threads(1)
    context, adapter = factory.build()
    _WORKER.update(context=context, adapter=adapter, oracles=oracles)


def _worker_judge(entry: PoolEntry) -> StateJudgement:
    return judge_state(_WORKER["context"], _WORKER["oracles"], entry)


class ProcessExecutor:
    """A pool of spawned worker processes; at most ``2 × workers`` states in flight, so a
    time limit stops the campaign soon after it is reached."""

    def __init__(self, factory: ContextFactory, oracles: list[str], workers: int) -> None:
        self.workers = workers
        self._pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_init,
            initargs=(factory, oracles),
        )
        self._futures: dict[int, Future[StateJudgement]] = {}
        self._next = 0

    def submit(self, entry: PoolEntry) -> None:
        if len(self._futures) >= 2 * self.workers:
            self._futures[self._next].result()  # the campaign collects it with ready()
        self._futures[entry.index] = self._pool.submit(_worker_judge, entry)

    def _collect(self, wait: bool) -> list[StateJudgement]:
        done: list[StateJudgement] = []
        while self._next in self._futures:
            future = self._futures[self._next]
            if not wait and not future.done():
                break
            done.append(future.result())
            del self._futures[self._next]
            self._next += 1
        return done

    def ready(self) -> list[StateJudgement]:
        return self._collect(wait=False)

    def finish(self) -> list[StateJudgement]:
        return self._collect(wait=True)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


ExecutorFactory = Callable[[OracleContext, list[str]], Executor]
