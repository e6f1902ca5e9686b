"""Where oracles run: in the campaign's process, in a pool of worker processes, or in
Ray actors (local or on a cluster).

Judging a pool state is a pure function of the state and the master seed (every random
choice inside is keyed by the pool index), so it can run anywhere. Executors hand back
judgements in pool order, whatever order the workers finish in: the campaign records
bugs in that order, so ids and files are the same for every executor and worker count.

Each worker builds its adapter, policy and compiled operators once, from a picklable
``ContextFactory``, and keeps them for every state it judges (spawn-safe: nothing is
inherited from the parent process).

Faults: an oracle whose rollouts raise or hang is recorded in the judgement's ``errors``
and gives no verdict and no findings for that state (an aborted comparison proves
nothing, so it can never be a false bug). A policy error (``PolicyCallError``) is not an
environment fault and propagates: the campaign stops with a message naming the policy.
A worker process that dies breaks its pool; ``ProcessExecutor`` then starts a new pool
and re-submits every state still in flight, whose judgements are pure functions of the
state and so come out the same. ``RayExecutor`` does the same per actor: a dead actor's
states go to the surviving actors and a new actor is asked for.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import threading
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Protocol

from pifuzz_dsl.engine.adapter import EnvAdapter
from pifuzz_dsl.engine.faults import describe
from pifuzz_dsl.engine.fuzzer import PoolEntry
from pifuzz_dsl.engine.oracles import ORACLES, Finding, OracleContext, StateEvaluation
from pifuzz_dsl.policies.base import PolicyCallError


class ExecutorError(Exception):
    """The executor cannot go on (its workers keep dying); a user-facing message."""


@dataclass
class StateJudgement:
    """Everything the oracles said about one pool state."""

    index: int
    verdicts: dict[str, bool]
    findings: list[Finding]
    seconds: dict[str, float]
    rejections: Counter[str] = field(default_factory=Counter)
    by_operation: Counter[tuple[str, str]] = field(default_factory=Counter)
    """Rejections per (operation, kind)."""
    rollouts: int = 0
    steps: int = 0
    errors: list[dict[str, str]] = field(default_factory=list)
    """Environment faults, one per oracle that aborted: ``oracle``, ``kind``, ``error``."""
    duplicates_skipped: dict[str, int] = field(default_factory=dict)
    """Per oracle, repeated hits counted but not reported (``OracleResult``)."""


def judge_state(context: OracleContext, oracles: list[str], entry: PoolEntry) -> StateJudgement:
    import time

    before = (context.rollouts.stats.rollouts, context.rollouts.stats.steps)
    evaluation = StateEvaluation(context, entry)
    verdicts: dict[str, bool] = {}
    seconds: dict[str, float] = {}
    findings: list[Finding] = []
    errors: list[dict[str, str]] = []
    skipped: dict[str, int] = {}
    for name in oracles:
        started = time.monotonic()
        try:
            result = ORACLES[name](evaluation)
        except PolicyCallError:
            raise
        except Exception as err:  # the environment's or an adapter helper's fault
            kind, text = describe(err)
            errors.append({"oracle": name, "kind": kind, "error": text})
            seconds[name] = time.monotonic() - started
            verdicts[name] = False
            continue
        seconds[name] = time.monotonic() - started
        verdicts[name] = result.flagged
        findings.extend(result.findings)
        if result.duplicates_skipped:
            skipped[name] = result.duplicates_skipped
    rejections: Counter[str] = Counter()
    by_operation: Counter[tuple[str, str]] = Counter()
    for stream in (evaluation.unrelaxed, evaluation.relaxed):
        rejections.update(stream.rejections)
        by_operation.update(stream.by_operation)
    return StateJudgement(
        index=entry.index,
        verdicts=verdicts,
        findings=findings,
        seconds=seconds,
        rejections=rejections,
        by_operation=by_operation,
        rollouts=context.rollouts.stats.rollouts - before[0],
        steps=context.rollouts.stats.steps - before[1],
        errors=errors,
        duplicates_skipped=skipped,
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

    def close(self, wait: bool = True) -> None:
        """Release the workers; ``wait=False`` does not wait for states being judged."""
        ...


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

    def close(self, wait: bool = True) -> None:
        pass


_WORKER: dict[str, Any] = {}


def _worker_init(factory: ContextFactory, oracles: list[str]) -> None:
    import torch

    # A Ctrl-C in a terminal reaches the whole process group. The campaign's process
    # decides how to stop (after the state being judged, or at once on a second Ctrl-C);
    # a worker that raised KeyboardInterrupt would instead fail its state's future.
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    torch.set_num_threads(1)
    context, adapter = factory.build()
    _WORKER.update(context=context, adapter=adapter, oracles=oracles)


@contextlib.contextmanager
def _spawning_ignores_sigint() -> Iterator[None]:
    """While workers may be spawned (``submit`` starts them on demand), SIGINT is ignored,
    so a spawned interpreter inherits the ignore from its very first instruction: the
    initializer below runs only after the worker has imported torch and the adapter,
    seconds on a loaded machine, and a Ctrl-C in that window printed a worker's
    KeyboardInterrupt traceback. The campaign's own handler is back right after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _worker_judge(entry: PoolEntry) -> StateJudgement:
    return judge_state(_WORKER["context"], _WORKER["oracles"], entry)


class ProcessExecutor:
    """A pool of spawned worker processes; at most ``2 × workers`` states in flight, so a
    time limit stops the campaign soon after it is reached.

    If a worker dies (killed, out of memory, a crash in native code) the pool is broken
    for every future; a new pool is started and every state in flight re-submitted.
    ``max_restarts`` bounds restarts that make no progress, so a state that kills every
    worker stops the campaign with a message instead of looping forever."""

    def __init__(
        self, factory: ContextFactory, oracles: list[str], workers: int, max_restarts: int = 3
    ) -> None:
        self.workers = workers
        self.factory = factory
        self.oracles = oracles
        self.max_restarts = max_restarts
        self.restarts = 0
        self._stalled = 0
        self._pool = self._new_pool()
        self._futures: dict[int, Future[StateJudgement]] = {}
        self._entries: dict[int, PoolEntry] = {}
        self._next = 0

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_init,
            initargs=(self.factory, self.oracles),
        )

    def _restart(self) -> None:
        self._stalled += 1
        if self._stalled > self.max_restarts:
            raise ExecutorError(
                f"worker processes died {self._stalled} times while judging pool state "
                f"{self._next}; giving up (every finished record is kept)"
            )
        self.restarts += 1
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = self._new_pool()
        for index in sorted(self._entries):
            with _spawning_ignores_sigint():
                self._futures[index] = self._pool.submit(_worker_judge, self._entries[index])

    def _result(self, index: int) -> StateJudgement:
        while True:
            try:
                return self._futures[index].result()
            except BrokenProcessPool:
                self._restart()

    def submit(self, entry: PoolEntry) -> None:
        if not self._futures:
            # Nothing in flight: this state is the next to hand back. A resumed campaign's
            # first state is not state 0, and waiting for state 0 would drop them all.
            self._next = entry.index
        if len(self._futures) >= 2 * self.workers:
            self._result(self._next)  # the campaign collects it with ready()
        self._entries[entry.index] = entry
        while True:
            try:
                with _spawning_ignores_sigint():
                    self._futures[entry.index] = self._pool.submit(_worker_judge, entry)
                return
            except BrokenProcessPool:
                self._restart()

    def _collect(self, wait: bool) -> list[StateJudgement]:
        done: list[StateJudgement] = []
        while self._next in self._futures:
            future = self._futures[self._next]
            if not wait and not future.done():
                break
            done.append(self._result(self._next))
            del self._futures[self._next]
            del self._entries[self._next]
            self._next += 1
            self._stalled = 0
        return done

    def ready(self) -> list[StateJudgement]:
        return self._collect(wait=False)

    def finish(self) -> list[StateJudgement]:
        return self._collect(wait=True)

    def warm_up(self, entries: list[PoolEntry]) -> None:
        """Judge ``entries`` all at once and drop the results: starts every worker (the
        pool spawns them on demand), so a benchmark can time a campaign without start-up.
        Not part of a campaign's records."""
        futures = [self._pool.submit(_worker_judge, e) for e in entries]
        for future in futures:
            future.result()

    def close(self, wait: bool = True) -> None:
        """Shut the pool down; ``wait=False`` (a second Ctrl-C) also ends the workers
        still judging a state instead of waiting for them, which on Box2D takes minutes."""
        if wait:
            self._pool.shutdown(wait=True, cancel_futures=True)
            return
        # concurrent.futures has no public way to end running workers before Python 3.14
        # (terminate_workers); its private process table is the only handle.
        processes = list(getattr(self._pool, "_processes", {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        for process in processes:
            process.join(timeout=10)


ExecutorFactory = Callable[[OracleContext, list[str]], Executor]


RAY_MISSING = (
    "the ray executor needs Ray, which is not installed; install it with "
    "pip install 'pifuzz_dsl[ray]' (or pip install 'ray>=2.9')"
)


def import_ray() -> Any:
    """Ray, imported only when a Ray executor is asked for: it is an optional extra
    (≈ 290 MB) and its import costs about a second, which no other command should pay."""
    try:
        import ray
    except ImportError:
        raise ExecutorError(RAY_MISSING) from None
    return ray


class _RayJudge:
    """A Ray actor's body: like a process worker, it builds the adapter, policy and
    operators once from the picklable factory and keeps them for every state."""

    def __init__(self, factory: ContextFactory, oracles: list[str]) -> None:
        _worker_init(factory, oracles)

    def ready(self) -> bool:
        """Answers once the actor has built its context (a replacement joins then)."""
        return True

    def judge(self, entry: PoolEntry) -> StateJudgement:
        return _worker_judge(entry)


@dataclass
class _Slot:
    """One actor of a ``RayExecutor`` and what the executor knows of it."""

    actor: Any
    ready: Any
    """The reference ``actor.ready()`` answers (None once it has)."""
    load: int = 0
    """States sent to it and not yet collected."""
    dead: bool = False


class RayExecutor:
    """Ray actors, each sent states directly (at most ``2 × workers`` in flight in all,
    to the actor with the fewest; Ray runs an actor's calls one after the other, so an
    actor never waits for the campaign to collect a result before starting its next
    state), collected in pool order, so the records are those of every other executor.

    ``address`` None starts a local Ray with ``workers`` CPUs (no dashboard);
    ``"auto"`` or ``"HOST:PORT"`` joins a running cluster, where the actors must be able
    to import pifuzz and read the policy file at the same path.

    An actor that dies (its process killed, its node gone) is not left to Ray to restart
    (Ray would retry its states only once the restarted actor is scheduled, which never
    happens when its node took the only free CPU with it): the states it held are sent
    again, in pool order, to the surviving actors, and a new actor is asked for, which
    takes states once it has started (on any node with a free CPU). Judging a state is a
    pure function of the state, so a state judged again gives the same judgement and the
    bugs are the same. ``max_restarts`` bounds deaths that make no progress (no state
    collected in between), so a state that kills every actor stops the campaign with a
    message instead of looping."""

    def __init__(
        self,
        factory: ContextFactory,
        oracles: list[str],
        workers: int,
        address: str | None = None,
        max_restarts: int = 3,
    ) -> None:
        ray = import_ray()

        self._ray = ray
        self.workers = workers
        self.max_restarts = max_restarts
        self.restarts = 0
        """Actors replaced so far."""
        self._stalled = 0
        self._owns_ray = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {
                "include_dashboard": False,
                "log_to_driver": False,
                "configure_logging": False,
            }
            if address is None:
                kwargs["num_cpus"] = workers
            else:
                kwargs["address"] = address
            try:
                ray.init(**kwargs)
            except (ConnectionError, RuntimeError, ValueError) as err:
                raise ExecutorError(f"cannot start or join Ray ({err})") from None
            self._owns_ray = True
        self._factory, self._oracles = factory, oracles
        self._actor_class = ray.remote(num_cpus=1, max_restarts=0)(_RayJudge)
        self._slots = [self._new_slot() for _ in range(workers)]
        self._refs: dict[int, tuple[Any, _Slot]] = {}
        """Pool index -> (result reference, the slot judging it)."""
        self._entries: dict[int, PoolEntry] = {}
        self._next = 0
        self._done: list[StateJudgement] = []

    def _new_slot(self) -> _Slot:
        actor = self._actor_class.remote(self._factory, self._oracles)
        return _Slot(actor, actor.ready.remote())

    def _started(self, slot: _Slot) -> bool:
        if slot.ready is None:
            return True
        done, _ = self._ray.wait([slot.ready], timeout=0)
        if done:
            slot.ready = None
        return bool(done)

    def _send(self, index: int) -> None:
        """Send state ``index`` to the least loaded live actor, preferring started ones
        (a replacement still building its context would hold it back)."""
        live = [s for s in self._slots if not s.dead]
        started = [s for s in live if self._started(s)]
        slot = min(started or live, key=lambda s: s.load)
        self._refs[index] = (slot.actor.judge.remote(self._entries[index]), slot)
        slot.load += 1

    def _replace(self, slot: _Slot, err: Exception) -> None:
        """``slot``'s actor died: a new actor in its place, its states sent again."""
        if slot.dead:
            return
        self._stalled += 1
        if self._stalled > self.max_restarts:
            raise ExecutorError(
                f"Ray actors died {self._stalled} times while judging pool state "
                f"{self._next} ({err}); giving up (every finished record is kept)"
            )
        slot.dead = True
        with contextlib.suppress(Exception):
            self._ray.kill(slot.actor)
        self.restarts += 1
        self._slots.append(self._new_slot())
        for index in sorted(i for i, (_, s) in self._refs.items() if s is slot):
            self._send(index)
        self._slots = [s for s in self._slots if not s.dead]

    def _take(self, timeout: float | None) -> StateJudgement | None:
        """The judgement of the next state in pool order (None: not ready in time)."""
        ray = self._ray
        while True:
            ref, slot = self._refs[self._next]
            if timeout is not None:
                done, _ = ray.wait([ref], timeout=timeout)
                if not done:
                    return None
            try:
                judgement: StateJudgement = ray.get(ref)
            except ray.exceptions.RayTaskError as err:
                cause = getattr(err, "cause", None)
                if isinstance(cause, PolicyCallError):
                    raise cause from None
                raise
            except ray.exceptions.RayActorError as err:
                self._replace(slot, err)
                continue
            del self._refs[self._next]
            del self._entries[self._next]
            slot.load -= 1
            self._next += 1
            self._stalled = 0
            return judgement

    def submit(self, entry: PoolEntry) -> None:
        if not self._refs:
            # Nothing in flight: this state is the next to hand back (a resumed
            # campaign's first state is not state 0).
            self._next = entry.index
        if len(self._refs) >= 2 * self.workers:
            judgement = self._take(None)  # the campaign collects it with ready()
            assert judgement is not None
            self._done.append(judgement)
        self._entries[entry.index] = entry
        self._send(entry.index)

    def ready(self) -> list[StateJudgement]:
        while self._next in self._refs:
            judgement = self._take(0)
            if judgement is None:
                break
            self._done.append(judgement)
        done, self._done = self._done, []
        return done

    def finish(self) -> list[StateJudgement]:
        while self._next in self._refs:
            judgement = self._take(None)
            assert judgement is not None
            self._done.append(judgement)
        done, self._done = self._done, []
        return done

    def warm_up(self, entries: list[PoolEntry]) -> None:
        """Judge one of ``entries`` on each actor and drop the results (see
        ``ProcessExecutor.warm_up``)."""
        ray = self._ray
        ray.get([s.actor.judge.remote(e)
                 for s, e in zip(self._slots, entries, strict=False)])

    @property
    def actors(self) -> list[Any]:
        """The live actors' handles (tests kill one)."""
        return [s.actor for s in self._slots if not s.dead]

    def close(self, wait: bool = True) -> None:
        for slot in self._slots:
            with contextlib.suppress(Exception):
                self._ray.kill(slot.actor)
        self._slots = []
        if self._owns_ray:
            self._ray.shutdown()
