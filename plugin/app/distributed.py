"""Independent lrplan tasks on dask.distributed: where they run, progress, faults.

Where: ``workers=1`` (and no scheduler) runs the tasks in this process, one after the
other, with no cluster; otherwise a ``LocalCluster`` of worker processes (one thread
each: the ray caster and HiGHS use the cores themselves) sized to the machine, or the
existing cluster at ``scheduler`` / ``DASK_SCHEDULER_ADDRESS``.

Data: every task gets its inputs as data (a :class:`~lrplan.model.cell.Cell` with its mesh
arrays), never a path, so workers need no access to the client's files; results come
back the same way and the client writes them. On a cluster each distinct mesh (by
content) is sent once, not with every task that uses it (:func:`run_tasks`), and a local
cluster's workers are warmed up once when it starts (:func:`warm_up`: lrplan's modules,
the solver, the ray engine and the accuracy tables load there, not in the first task).

Faults: a task that raises is reported with its error and the others go on; a worker
that dies mid-task makes the scheduler run the task again on another worker (up to
dask's ``allowed-failures``); :class:`Outcome.retried` says so, from the scheduler's
count of workers that died while holding the task. Ctrl-C cancels what is pending and
returns what finished.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
import uuid
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..model.cell import Cell, MeshPart, validate_cell
from ..model.kinematics import Configurations
from ..visibility.engine import VISIBLE, Visibility, compute_visibility

log = logging.getLogger(__name__)

Progress = Callable[[int, int], None]


@dataclass
class Outcome:
    """What became of one task.

    state: "done" (``result`` holds its value), "failed" (``error`` says why) or
    "cancelled" (Ctrl-C came first). ``retried``: a worker died while running it and it
    ran again on another.
    """

    key: str
    state: str
    result: Any = None
    error: str | None = None
    retried: bool = False


#: what starting a local cluster costs before its first task (scheduler, worker processes,
#: their import of lrplan), s: the default runs in-process unless the rest of the work is
#: worth PAYOFF times it (lrplan.app.distributed.run_auto; benchmarks/dask_cluster.py)
CLUSTER_START_S = 4.0
PAYOFF = 3.0
CLUSTER_HINT = "pip install 'lrplan[cluster]'"


def default_workers() -> int:
    """Worker processes for the embedded cluster: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def cluster_available() -> bool:
    """dask.distributed is installed (the ``lrplan[cluster]`` extra)."""
    import importlib.util

    return importlib.util.find_spec("distributed") is not None


def scheduler_address(scheduler: str | None) -> str | None:
    """The cluster to submit to: ``scheduler``, else ``DASK_SCHEDULER_ADDRESS``, else none."""
    return scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None


def in_process_reason(workers: int | None, scheduler: str | None) -> str | None:
    """Why the default runs every task here before any is planned (None: it may use workers).

    An explicit ``workers`` or scheduler without dask installed is an error."""
    from ..errors import LrplanError

    address = scheduler_address(scheduler)
    if address is None and workers is not None and workers <= 1:
        return "--workers 1"
    if not cluster_available():
        if address is not None or workers is not None:
            raise LrplanError("worker processes need dask.distributed, which is not installed",
                              where="--scheduler" if address else "--workers", hint=CLUSTER_HINT)
        return f"dask is not installed; for worker processes: {CLUSTER_HINT}"
    if address is None and workers is None and default_workers() <= 1:
        return "one core"
    return None


def _quiet_dask(level: int) -> None:
    """dask's loggers at ``level`` or above: its cluster's life (and the nanny's "killing"
    notes at close) are not the user's news; -v shows them."""
    for name in ("distributed", "distributed.scheduler", "distributed.nanny", "distributed.worker",
                 "distributed.core", "distributed.comm", "distributed.batched", "distributed.client"):
        logging.getLogger(name).setLevel(level)


#: the local cluster's settings that matter for lrplan's tasks (measured by benchmarks/dask_cluster.py):
#: - glibc's own malloc tuning: dask's MALLOC_TRIM_THRESHOLD_ turns off the dynamic mmap
#:   threshold, and numpy's temporaries then cost page faults (the cycle search ran 3-8 × slower);
#: - no statistical profiler: every 10 ms it takes the GIL from the task's tight numpy loops;
#: - dask's housekeeping less often: its event-loop health check every 20 ms, memory check every
#:   100 ms and system monitor every 500 ms, in the scheduler, each nanny and each worker, took
#:   0.075 core of an idle 2-worker cluster (0.010 with these), on the cores the tasks use;
#: - no active memory manager: it would drop the copies of the cells' meshes that every worker
#:   is sent (:class:`_MeshPost`), to send them again to the next task.
WORKER_CONFIG = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                 "distributed.worker.profile.enabled": False,
                 "distributed.admin.tick.interval": "1s",
                 "distributed.admin.system-monitor.interval": "5s",
                 "distributed.worker.memory.monitor-interval": "500ms",
                 "distributed.scheduler.active-memory-manager.start": False}


@contextlib.contextmanager
def client_for(workers: int | None = None, scheduler: str | None = None) -> Iterator[Any]:
    """A dask ``Client`` for the chosen place, or None for in-process (``workers=1``).

    Worker processes ignore SIGINT (Ctrl-C reaches the whole terminal's process group:
    this process cancels their tasks) and run with glibc's own malloc tuning (dask's
    ``MALLOC_TRIM_THRESHOLD_`` turns off the dynamic mmap threshold: numpy's temporaries
    then cost page faults, several times slower on the cycle search)."""
    address = scheduler_address(scheduler)
    n = default_workers() if workers is None else int(workers)
    if address is None and n <= 1:
        yield None
        return
    if not cluster_available():
        from ..errors import LrplanError

        raise LrplanError("worker processes need dask.distributed, which is not installed", hint=CLUSTER_HINT)
    import dask
    from distributed import Client, LocalCluster

    verbose = logging.getLogger().getEffectiveLevel() <= logging.INFO
    level = logging.INFO if verbose else logging.ERROR
    _quiet_dask(level)
    if address is not None:
        log.info("submitting to the dask scheduler at %s", address)
        with Client(address) as client:
            yield client
        return
    log.info("starting a local dask cluster of %d worker processes", n)
    # The scheduler's HTTP endpoint moves to a free port when 8787 is taken: no news.
    warnings.filterwarnings("ignore", message="Port 8787 is already in use", category=UserWarning)
    # One thread of everything per worker when they share the cores (dask sets numpy's
    # BLAS/OpenMP threads to 1; lrplan's ray casts read LRPLAN_THREADS).
    threads = {"distributed.nanny.pre-spawn-environ.LRPLAN_THREADS": str(max(1, default_workers() // n))}
    with dask.config.set({**WORKER_CONFIG, **threads}):
        spawn_env = [*dask.config.get("distributed.nanny.pre-spawn-environ"), "PYTHONHASHSEED"]
        with _environ_kept(spawn_env), _workers_ignore_sigint():
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=level)
        with _environ_kept(spawn_env), cluster, Client(cluster) as client:
            _warm(client, n)
            yield client


@contextlib.contextmanager
def _environ_kept(keys: Sequence[str]) -> Iterator[None]:
    """This process's environment variables ``keys`` as they were, after the block: a dask
    nanny puts its workers' variables into its own process's environment to spawn them (and
    again when it restarts one), and this process is not a worker (its ray casts would
    take the workers' one thread, its later subprocesses their settings)."""
    before = {k: os.environ.get(k) for k in keys}
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _warm(client: Any, n: int) -> None:
    """Warm up the cluster's ``n`` workers, all at once (:func:`warm_up`): the first tasks
    then cost what the others do. Not a condition: a worker that is slow to come or fails
    here plans its tasks all the same, and their outcomes say what went wrong."""
    try:
        client.wait_for_workers(n, timeout=120)
        client.run(warm_up)
    except Exception as exc:  # the tasks report any real fault themselves
        log.debug("warming up the workers: %s", _error_text(exc))


@contextlib.contextmanager
def _workers_ignore_sigint() -> Iterator[None]:
    """SIGINT ignored while the worker processes are spawned (they inherit it), then as before."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _error_text(exc: BaseException) -> str:
    from ..errors import LrplanError

    return str(exc) if isinstance(exc, LrplanError) else f"{type(exc).__name__}: {exc}"


def _suspicious(keys: list[str], dask_scheduler: Any = None) -> dict[str, int]:
    """On the scheduler: how many workers died while holding each task."""
    tasks = dask_scheduler.tasks
    return {k: int(tasks[k].suspicious) for k in keys if k in tasks}


def run_tasks(fn: Callable[..., Any], jobs: Sequence[tuple[str, tuple[Any, ...]]], client: Any = None, *,
              shared: tuple[Any, ...] = (), progress: Progress | None = None,
              on_done: Callable[[Outcome], None] | None = None,
              cost: Sequence[float] | None = None) -> list[Outcome]:
    """Run ``fn(*shared, *args)`` for every (key, args) job; outcomes in the jobs' order.

    ``fn`` must be a module-level function (worker processes import it). ``shared``
    values (a cell every task plans, say) go to each worker once, not with every task.
    ``on_done`` is called in this process as each task finishes (in completion order);
    ``progress(done, total)`` after it. Ctrl-C cancels the tasks not yet done (state
    "cancelled"). ``cost``: each job's expected work (any unit, :func:`planning_work`):
    on a cluster the largest start first, so that the batch ends on short tasks and no
    worker waits long for the last one (the order changes no result).
    """
    order = _longest_first(cost, len(jobs))
    if client is None:
        return _run_here(fn, [(key, (*shared, *args)) for key, args in jobs], progress, on_done)
    sent = list(client.scatter(list(shared), broadcast=True, hash=False)) if shared else []
    packed = _MeshPost(client).pack_all([args for _key, args in jobs])

    def task(i: int) -> tuple[Any, ...]:
        where, meshes, *light = packed[i]
        return (fn, sent, where, meshes, _blob(light))

    return _run_on_cluster(_with_meshes, [key for key, _ in jobs], task, client, progress, on_done, order)


def _blob(value: Any) -> bytes:
    """``value`` pickled into one bytes object, its arrays inside it. A task's arguments and
    result go between the processes so: dask would send each numpy array as a frame of its
    own, and a program's ~600 small arrays then cost more to send and receive than to pickle."""
    import pickle

    try:
        return pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    except (pickle.PicklingError, AttributeError, TypeError):  # a lambda, a local class: by value
        import cloudpickle

        return bytes(cloudpickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL))


def _longest_first(cost: Sequence[float] | None, n: int) -> list[int]:
    """The jobs' order of submission: by ``cost``, largest first (ties and no cost: as given)."""
    if cost is None:
        return list(range(n))
    if len(cost) != n:
        raise ValueError(f"{len(cost)} costs for {n} jobs")
    return sorted(range(n), key=lambda i: -float(cost[i]))


class _MeshPost:
    """The cells' meshes sent to the cluster once each (by content: two cells with the same
    fixture share its arrays), to every worker before the first task (a task then starts at
    once, with no fetch from another worker), each task carrying its cells without their
    meshes and the meshes' futures (dask hands a task the data of the futures in its
    arguments)."""

    def __init__(self, client: Any):
        self.client = client
        self.sent: dict[bytes, Any] = {}

    def key(self, mesh: MeshPart) -> bytes:
        import hashlib

        digest = hashlib.sha256(repr((mesh.name, bool(mesh.rotating))).encode())
        for arr in (np.ascontiguousarray(mesh.vertices_mm), np.ascontiguousarray(mesh.faces)):
            digest.update(f"{arr.dtype}{arr.shape}".encode())
            digest.update(arr.data)
        return digest.digest()

    def pack(self, args: tuple[Any, ...]) -> tuple[Any, ...]:
        """(the positions of the cells, their meshes' futures, the arguments with light cells)."""
        return self.pack_all([args])[0]

    def pack_all(self, jobs: Sequence[tuple[Any, ...]]) -> list[tuple[Any, ...]]:
        """:meth:`pack` of every job's arguments, the meshes not sent yet sent in one go."""
        from dataclasses import replace

        wheres = [[i for i, a in enumerate(args) if isinstance(a, Cell)] for args in jobs]
        keys = [[[self.key(m) for m in args[i].meshes] for i in where]
                for args, where in zip(jobs, wheres, strict=True)]
        new: dict[bytes, MeshPart] = {}
        for args, where, cell_keys in zip(jobs, wheres, keys, strict=True):
            for i, ks in zip(where, cell_keys, strict=True):
                new.update((k, m) for k, m in zip(ks, args[i].meshes, strict=True) if k not in self.sent)
        if new:
            futures = self.client.scatter(list(new.values()), broadcast=True, hash=False)
            self.sent.update(zip(new, futures, strict=True))
        return [(tuple(where), [[self.sent[k] for k in ks] for ks in cell_keys],
                 *(replace(a, meshes=[]) if i in where else a for i, a in enumerate(args)))
                for args, where, cell_keys in zip(jobs, wheres, keys, strict=True)]


def _with_meshes(fn: Callable[..., Any], shared: list[Any], where: tuple[int, ...],
                 meshes: list[list[MeshPart]], blob: bytes) -> bytes:
    """On a worker: the task's arguments unpickled (``blob``) after the ``shared`` values, its
    cells given their meshes back, then ``fn`` of them; the result pickled (:func:`_blob`)."""
    import pickle
    from dataclasses import replace

    args = list(pickle.loads(blob))
    for i, parts in zip(where, meshes, strict=True):
        args[i] = replace(args[i], meshes=list(parts))
    with _kept_warnings() as said:
        result = fn(*shared, *args)
    return _blob((result, said))


class _Said(logging.Handler):
    """lrplan's warnings (and errors) of one task on a worker, kept as (logger, level, text)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records: list[tuple[str, int, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append((record.name, record.levelno, record.getMessage()))


@contextlib.contextmanager
def _kept_warnings() -> Iterator[list[tuple[str, int, str]]]:
    """On a worker, the warnings lrplan logs during the block, to be said again by the client
    (:func:`_say_again`): a worker's own log is not the user's terminal, and a cell's warning
    (a feature off the part, a unit assumed) must reach the user wherever the cell was planned."""
    logger = logging.getLogger("lrplan")
    said = _Said()
    level = logger.level
    logger.addHandler(said)
    if logger.getEffectiveLevel() > logging.WARNING:
        logger.setLevel(logging.WARNING)
    try:
        yield said.records
    finally:
        logger.removeHandler(said)
        logger.setLevel(level)


def _say_again(records: Sequence[tuple[str, int, str]]) -> None:
    """A task's warnings from a worker, logged here under their own loggers, as planning the
    task in this process would have logged them."""
    for name, level, text in records:
        logging.getLogger(name).log(level, "%s", text)


def warm_up() -> float:
    """Plan a tiny cell once, in this process (a worker's first act): lrplan's modules, the
    solver, the ray engine and the accuracy tables are loaded then, not by the first real
    task. Its meshes share nothing with any real cell (no scene of a real task is cached by
    it). Returns its seconds."""
    from .pipeline import run

    t0 = time.perf_counter()
    run(_warm_up_cell(), time_limit_s=60.0)
    return time.perf_counter() - t0


def _warm_up_cell() -> Cell:
    """A 400 mm box on the table, four spheres, four features: planned in a few milliseconds."""
    from ..model.cell import Feature, Sampling, Sensor, ToolingSphere, Track, VisibilityOptions

    corners = np.array([[x, y, z] for x in (-200.0, 200.0) for y in (-200.0, 200.0) for z in (100.0, 500.0)])
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.int64)
    angles = np.radians([0.0, 90.0, 180.0, 270.0])
    features = [Feature(f"P{i}", "surface_point", np.array([[200.0 * np.cos(a), 200.0 * np.sin(a), 300.0]]),
                        np.array([[np.cos(a), np.sin(a), 0.0]]), 45.0) for i, a in enumerate(angles)]
    spheres = [ToolingSphere(f"TS{j}", np.array([400.0 * np.cos(a), 400.0 * np.sin(a), 50.0]), 19.05)
               for j, a in enumerate(angles + np.pi / 4)]
    return Cell.from_arrays(
        name="lrplan-warm-up", meshes=[MeshPart("box", corners, faces)], spheres=spheres, features=features,
        track=Track(origin_mm=np.array([3000.0, 0.0, 0.0]), z_min_mm=0.0, z_max_mm=1000.0, speed_mm_s=100.0),
        sensor=Sensor(range_min_mm=100.0, range_max_mm=10000.0, elevation_min_deg=-80, elevation_max_deg=80),
        sampling=Sampling(z_step_mm=250.0, theta_step_deg=30.0),
        visibility=VisibilityOptions(points_on_part=False))


def run_auto(fn: Callable[..., Any], jobs: Sequence[tuple[str, tuple[Any, ...]]], *,
             workers: int | None = None, scheduler: str | None = None, shared: tuple[Any, ...] = (),
             progress: Progress | None = None, on_done: Callable[[Outcome], None] | None = None,
             note: Callable[[str], None] | None = None, cost: Sequence[float] | None = None) -> list[Outcome]:
    """:func:`run_tasks` where it pays: the given ``workers``/``scheduler``; by default the
    first task here, then the rest on a local cluster only if they would take at least
    ``PAYOFF`` × ``CLUSTER_START_S`` here (judged by the first task's time: the place
    changes how long the batch takes, never a result); ``cost`` orders the tasks on
    workers (:func:`run_tasks`). ``note(text)``: where it ran and why."""
    say = note or (lambda text: log.info("%s", text))
    reason = in_process_reason(workers, scheduler)
    if workers is not None or scheduler_address(scheduler) is not None or reason is not None:
        if reason is not None and reason != "--workers 1":
            say(f"planning in this process ({reason})")
        with client_for(1 if reason is not None else workers, scheduler) as client:
            return run_tasks(fn, jobs, client, shared=shared, progress=progress, on_done=on_done, cost=cost)
    t0, cpu0 = time.perf_counter(), time.thread_time()
    first = _run_here(fn, [(key, (*shared, *args)) for key, args in jobs[:1]],
                      (lambda d, _t: progress(d, len(jobs))) if progress else None, on_done)
    rest = list(jobs[1:])
    if not rest or any(o.state == "cancelled" for o in first):
        return first + [Outcome(key, "cancelled") for key, _ in rest]
    wall = time.perf_counter() - t0
    rest_cost = None if cost is None else list(cost[1:])
    estimate = wall * len(rest)  # not scaled by cost: rays overstate how a plan's time grows
    n = min(default_workers(), len(rest))

    def later(done: int, _total: int) -> None:
        if progress:
            progress(1 + done, len(jobs))

    why = _stay_here(estimate, n, (time.thread_time() - cpu0) / max(wall, 1e-9))
    if why:
        say(f"planning in this process ({why}; --workers N to use workers)")
        return first + run_tasks(fn, rest, None, shared=shared, progress=later, on_done=on_done)
    say(f"planning the other {len(rest)} on {n} worker processes")
    with client_for(n) as client:
        return first + run_tasks(fn, rest, client, shared=shared, progress=later, on_done=on_done,
                                 cost=rest_cost)


def _stay_here(estimate_s: float, workers: int, cpu_share: float) -> str | None:
    """Why the rest of a batch stays in this process (None: workers pay off). Workers pay
    only for work worth PAYOFF cluster start-ups, with more than one core, and when the
    machine has cores to spare: with the cores busy (the load average, and the share of a
    core the first task got) more processes get no more CPU, only the cluster's cost."""
    if workers <= 1:
        return "one core"
    if estimate_s < PAYOFF * CLUSTER_START_S:
        return f"about {estimate_s:.0f} s of work left, less than a cluster's start-up repays"
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # pragma: no cover - not POSIX
        load = 0.0
    idle = default_workers() - max(0.0, load - 1.0)  # this process counts 1 in the load
    if idle < 1.0 or cpu_share < 0.7:
        return (f"the machine is busy: load {load:.1f} on {default_workers()} cores, this process got "
                f"{100 * min(cpu_share, 1.0):.0f} % of a core; workers would get no more CPU")
    return None


def _run_here(fn: Callable[..., Any], jobs: Sequence[tuple[str, tuple[Any, ...]]],
              progress: Progress | None, on_done: Callable[[Outcome], None] | None) -> list[Outcome]:
    outcomes = [Outcome(key, "cancelled") for key, _ in jobs]
    try:
        for i, (key, args) in enumerate(jobs):
            try:
                outcomes[i] = Outcome(key, "done", result=fn(*args))
            except Exception as exc:  # one task's failure is its outcome, not the batch's
                log.debug("task %s failed", key, exc_info=True)
                outcomes[i] = Outcome(key, "failed", error=_error_text(exc))
            if on_done:
                on_done(outcomes[i])
            if progress:
                progress(i + 1, len(jobs))
    except KeyboardInterrupt:
        log.warning("interrupted: %d of %d tasks done", sum(o.state != "cancelled" for o in outcomes),
                    len(jobs))
    return outcomes


def _run_on_cluster(fn: Callable[..., Any], keys: Sequence[str], task: Callable[[int], tuple[Any, ...]],
                    client: Any, progress: Progress | None, on_done: Callable[[Outcome], None] | None,
                    order: Sequence[int]) -> list[Outcome]:
    """``fn(*task(i))`` for every job ``i`` as a task, submitted in ``order`` and run in it
    (each a priority one below the one before: a worker that is free takes the next in
    that order), each task's arguments made as it is submitted (the first starts while the
    others are packed); the results are pickled (:func:`_blob`)."""
    import pickle

    from distributed import as_completed

    token = uuid.uuid4().hex[:8]  # unique keys: the same job twice is two runs (pure=False)
    n = len(keys)
    futures: dict[int, Any] = {}
    outcomes = [Outcome(key, "cancelled") for key in keys]
    done = 0
    try:
        for rank, i in enumerate(order):
            futures[i] = client.submit(fn, *task(i), key=f"lrplan-{token}-{i}", pure=False, priority=n - rank)
        position = {f.key: i for i, f in futures.items()}
        for future in as_completed(list(futures.values())):
            i = position[future.key]
            if future.status == "finished":
                result, said = pickle.loads(future.result())
                _say_again(said)
                outcomes[i] = Outcome(keys[i], "done", result=result)
            else:
                outcomes[i] = Outcome(keys[i], "failed", error=_error_text(future.exception()))
            done += 1
            if on_done:
                on_done(outcomes[i])
            if progress:
                progress(done, n)
    except KeyboardInterrupt:
        log.warning("interrupted: cancelling %d pending tasks", n - done)
        client.cancel([f for f in futures.values() if not f.done()])
    with contextlib.suppress(Exception):  # a retry note is not worth failing the batch for
        died = client.run_on_scheduler(_suspicious, [f.key for f in futures.values()])
        for i, f in futures.items():
            outcomes[i].retried = died.get(f.key, 0) > 0
    return outcomes


# -- one fine grid across workers -------------------------------------------------------
def theta_groups(theta_deg: NDArray[np.float64], n_groups: int) -> list[NDArray[np.int64]]:
    """Configuration indices split into ≤ ``n_groups`` parts of whole θ values (contiguous
    θ ranges of about equal size), each in ascending order."""
    values, inverse = np.unique(theta_deg, return_inverse=True)
    edges = np.linspace(0, len(values), min(max(1, n_groups), len(values)) + 1).round().astype(np.int64)
    order = np.argsort(inverse, kind="stable")
    bounds = np.searchsorted(inverse[order], edges)
    return [np.sort(order[a:b]) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def visibility_part(cell: Cell, z_mm: NDArray[np.float64], theta_deg: NDArray[np.float64], engine: str
                    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32], dict[str, Any]]:
    """Visibility of one part of a grid (runs on a worker): feature status, sphere status,
    incidence and the run's statistics (the boolean matrices follow from the status).
    The cell arrives once per worker (scattered); the ray scenes are built on the first
    part and then taken from the worker's scene cache, keyed by the meshes' content hash."""
    vis = compute_visibility(cell, Configurations(z_mm, theta_deg, 0, 0), engine=engine)
    return vis.feature_status, vis.sphere_status, vis.incidence_deg, vis.stats


def compute_visibility_distributed(cell: Cell, conf: Configurations, client: Any, *, engine: str = "auto",
                                   parts_per_worker: int = 4, progress: Progress | None = None
                                   ) -> Visibility:
    """:func:`~lrplan.visibility.engine.compute_visibility` with the θ groups spread over a dask
    cluster: the same matrices, row for row, as the serial call."""
    from distributed import as_completed

    validate_cell(cell)
    t0 = time.perf_counter()
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    [cell_future] = client.scatter([cell], broadcast=True, hash=False)  # mesh arrays sent once
    groups = theta_groups(conf.theta_deg, parts_per_worker * n_workers)
    futures = [client.submit(visibility_part, cell_future, conf.z_mm[idx], conf.theta_deg[idx], engine,
                             pure=False) for idx in groups]
    rows = {f.key: idx for f, idx in zip(futures, groups, strict=True)}
    n, f, s = len(conf), len(cell.features), len(cell.spheres)
    feat, sph = np.zeros((n, f), np.uint8), np.zeros((n, s), np.uint8)
    incidence = np.full((n, f), np.nan, np.float32)
    stats: dict[str, Any] = {"engine": engine}
    done = 0
    for future in as_completed(futures):
        idx = rows[future.key]
        feat[idx], sph[idx], incidence[idx], part = future.result()
        future.release()  # the worker may drop its copy now
        stats["engine"] = part.get("engine", engine)
        for key, value in part.items():
            if key.startswith("rays") and isinstance(value, int):
                stats[key] = stats.get(key, 0) + value
        done += len(idx)
        if progress:
            progress(done, n)
    stats.update({"seconds": time.perf_counter() - t0, "configurations": n, "features": f, "spheres": s,
                  "workers": n_workers, "parts": len(groups)})
    return Visibility(conf, feat == VISIBLE, sph == VISIBLE, incidence, feat, sph, stats)
