"""Where batch tasks run: Ray (a local cluster started in-process, or an existing one) or local processes.

Both engines offer the same three calls: ``submit(fn, arg)`` returns a handle, ``wait(handles,
timeout_s)`` returns the finished ones, ``result(handle)`` returns the task's value or raises
what killed it. Task functions are plain module-level functions of dicts.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import Any


class EngineError(RuntimeError):
    """An engine that cannot start (Ray missing, cluster unreachable); the message says what to do."""


def ray_available() -> bool:
    """True when the ``ray`` package imports."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


class LocalEngine:
    """A pool of ``workers`` local processes (spawned: nothing of the driver's state is inherited)."""

    name = "local"

    def __init__(self, workers: int) -> None:
        self.workers = max(1, int(workers))
        self._pool = self._new_pool()

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"))

    @property
    def slots(self) -> int:
        """Tasks worth keeping in flight."""
        return self.workers

    def submit(self, fn: Callable[[Any], Any], arg: Any) -> cf.Future:
        try:
            return self._pool.submit(fn, arg)
        except cf.process.BrokenProcessPool:
            # A worker died (killed, out of memory): its tasks failed; the rest go to a fresh pool.
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new_pool()
            return self._pool.submit(fn, arg)

    def wait(self, handles: Iterable[cf.Future], timeout_s: float) -> list[cf.Future]:
        done, _ = cf.wait(list(handles), timeout=timeout_s, return_when=cf.FIRST_COMPLETED)
        return list(done)

    def result(self, handle: cf.Future) -> Any:
        return handle.result()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


@contextlib.contextmanager
def _environment(**values: str) -> Iterator[None]:
    """``os.environ`` with ``values`` set inside the block and as it was after it."""
    before = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class RayEngine:
    """Ray tasks, one CPU each, never retried (a failure is recorded, not hidden).

    Workers run with ``OMP_NUM_THREADS=1`` (a local cluster: the driver's value when it has one).

    Args:
        workers: CPUs of the local cluster started here; with ``address``, the most tasks in
            flight at once (0: two per CPU of the cluster).
        address: ``None`` starts a local cluster in this process; ``"auto"`` joins the cluster
            this machine belongs to; ``"ray://HOST:PORT"`` connects a Ray client.
    """

    name = "ray"

    def __init__(self, workers: int, address: str | None = None) -> None:
        token_mode = address and "RAY_AUTH_MODE" not in os.environ and os.path.isfile(os.path.expanduser("~/.ray/auth_token"))
        if token_mode:
            # A cluster started on this machine or account by Ray ≥ 2.5x authenticates with this token;
            # a driver joining by address must say so itself. Ray reads the mode when it is imported.
            os.environ["RAY_AUTH_MODE"] = "token"
        already_imported = "ray" in sys.modules
        try:
            import ray
        except ImportError:
            raise EngineError("the ray engine needs Ray: pip install 'fsglove-sdk[batch]' (or use --engine local)") from None
        if token_mode and already_imported:
            # Imported before the mode was set: re-read the configuration, as Ray's own token setup does.
            from ray._raylet import Config

            Config.initialize("")
        self._ray = ray
        self._remotes: dict[Callable, Any] = {}
        try:
            if address:
                # One thread per task's BLAS/torch: the cluster's CPUs are the parallelism.
                ray.init(address=address, runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}}, log_to_driver=False)
            else:
                # The same for a local cluster through the environment its processes inherit: its
                # prestarted workers then serve the tasks, where a runtime_env starts a second set
                # (measured: ~6 s before the first result and ~3 CPU-s more per cluster start).
                with _environment(OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1")):
                    ray.init(num_cpus=max(1, int(workers)), include_dashboard=False, log_to_driver=False)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise EngineError(f"cannot start or reach the Ray cluster at {address or 'a new local cluster'}: {exc}") from None
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self._slots = int(workers) if (address and workers) else (2 * cpus if address else max(1, int(workers)))

    @property
    def slots(self) -> int:
        return self._slots

    def submit(self, fn: Callable[[Any], Any], arg: Any) -> Any:
        if fn not in self._remotes:
            self._remotes[fn] = self._ray.remote(num_cpus=1, max_retries=0)(fn)
        return self._remotes[fn].remote(arg)

    def wait(self, handles: Iterable[Any], timeout_s: float) -> list[Any]:
        handles = list(handles)
        if not handles:
            return []
        done, _ = self._ray.wait(handles, num_returns=1, timeout=timeout_s)
        return list(done)

    def result(self, handle: Any) -> Any:
        return self._ray.get(handle)

    def close(self) -> None:
        self._ray.shutdown()


def make_engine(kind: str, workers: int, address: str | None = None) -> LocalEngine | RayEngine:
    """``"ray"``, ``"local"``, or ``"auto"`` (Ray when installed, else local processes)."""
    if kind == "auto":
        kind = "ray" if ray_available() else "local"
    if kind == "ray":
        return RayEngine(workers, address)
    if kind == "local":
        if address:
            raise EngineError("--address needs --engine ray")
        return LocalEngine(workers)
    raise EngineError(f"unknown engine {kind!r}; use ray, local or auto")


def default_workers() -> int:
    """CPUs this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1
