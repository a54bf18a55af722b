"""Where the parallel work of a map build and of batch registration runs: in this process, or
as Ray tasks (a local Ray instance sized to the machine, or an existing cluster).

``make_executor("auto")`` gives a local Ray instance when Ray is installed (the optional extra
``egoreg_ros[ray]``) and the in-process executor otherwise; ``make_executor("ray",
address=ADDR)`` joins an existing cluster (``--ray-address``); ``make_executor("local")`` runs
everything here, one job after the other (``--no-ray``). Both run the same task functions on
the same inputs, so the results do not depend on the executor (tested: a map built serially
and through Ray registers the same images).

A task is a module-level function ``fn(*args)``. Large inputs that several tasks share (the
features of an image) are handed over once with ``put`` and read in the task with
``resolve``; on Ray they travel through the object store, so tasks may run on other nodes
(which must have egoreg_ros installed; inputs are bytes and arrays, never paths, except for
the map of batch registration, which must be readable at the same path on every node).
Each Ray task uses one CPU and single-threaded BLAS/OpenCV/torch.
"""
from __future__ import annotations

import logging
import os
import time
from typing import Any, Callable, Iterable, Iterator

log = logging.getLogger(__name__)

THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


class LocalExecutor:
    """Runs every job in this process, in order."""
    kind = "local"
    workers = 1

    def put(self, obj):
        return obj

    def map_unordered(self, fn: Callable, jobs: Iterable[tuple]) -> Iterator[tuple[int, Any]]:
        for i, job in enumerate(jobs):
            yield i, fn(*job)

    def describe(self) -> str:
        return "in-process"

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class RayExecutor(LocalExecutor):
    """Runs jobs as Ray tasks (one CPU each), at most ``2 x workers`` in flight."""
    kind = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None):
        import ray
        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            kw = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING,
                      runtime_env={"env_vars": dict(THREAD_ENV)})
            t0 = time.perf_counter()
            if address:
                ray.init(address=address, **kw)
            else:
                ray.init(num_cpus=int(workers or os.cpu_count() or 1), **kw)
            self._started = True
            log.info("Ray %s (%s, %.1f s to start)", ray.__version__, address or "local instance",
                     time.perf_counter() - t0)
        self.address = address
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        self._remote = {}

    def put(self, obj):
        return self._ray.put(obj)

    def map_unordered(self, fn: Callable, jobs: Iterable[tuple]) -> Iterator[tuple[int, Any]]:
        ray = self._ray
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = ray.remote(num_cpus=1, max_retries=1)(_call).options(name=fn.__name__)
        pending: dict = {}
        it = iter(enumerate(jobs))
        limit = 2 * max(1, self.workers)
        exhausted = False
        while pending or not exhausted:
            while not exhausted and len(pending) < limit:
                try:
                    i, job = next(it)
                except StopIteration:
                    exhausted = True
                    break
                pending[remote.remote(fn, *job)] = i
            if not pending:
                break
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                yield pending.pop(ref), ray.get(ref)

    def describe(self) -> str:
        return f"Ray ({self.address or 'local'}, {self.workers} CPUs)"

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False


def _call(fn, *args):
    import cv2
    cv2.setNumThreads(1)
    return fn(*args)


def resolve(handle):
    """The object behind a ``put`` handle (inside a task)."""
    if type(handle).__name__ == "ObjectRef":
        import ray
        return ray.get(handle)
    return handle


def resolve_many(handles: list) -> list:
    refs = [h for h in handles if type(h).__name__ == "ObjectRef"]
    if not refs:
        return list(handles)
    import ray
    got = iter(ray.get(refs))
    return [next(got) if type(h).__name__ == "ObjectRef" else h for h in handles]


def make_executor(kind: str = "auto", workers: int | None = None, address: str | None = None):
    """``auto``: Ray when installed (a local instance of ``workers`` CPUs, default all; or the
    cluster at ``address``), else in-process. ``ray``: Ray or an error. ``local``: in-process."""
    if kind not in ("auto", "ray", "local"):
        raise ValueError(f"unknown executor {kind!r}")
    if kind == "local":
        if address:
            raise ValueError("--ray-address and --no-ray exclude each other")
        return LocalExecutor()
    if not ray_available():
        if kind == "ray" or address:
            raise ValueError("Ray is not installed: pip install 'egoreg_ros[ray]' (or -r requirements-ray.txt), "
                             "or run without --ray-address")
        log.info("Ray is not installed: running in-process")
        return LocalExecutor()
    return RayExecutor(address=address, workers=workers)


def add_arguments(parser) -> None:
    """The executor flags of ``egoreg map build`` and ``egoreg register``."""
    g = parser.add_argument_group("parallel execution (Ray)")
    g.add_argument("--ray-address", metavar="ADDR",
                   help="run the tasks on this existing Ray cluster (e.g. ray://host:10001 or auto)")
    g.add_argument("--workers", type=int, metavar="N",
                   help="CPUs of the local Ray instance (default: all of this machine's)")
    g.add_argument("--no-ray", action="store_true",
                   help="run everything in this process (the default when Ray is not installed)")


def executor_from_args(args):
    if args.workers is not None and args.workers < 1:
        raise ValueError("--workers must be >= 1")
    return make_executor("local" if args.no_ray else "auto", workers=args.workers, address=args.ray_address)
