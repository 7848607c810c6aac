"""Ray behind the executor seam: match jobs (and anything else submitted) as Ray tasks.

The one module of ours that imports Ray (torchrl's `RayCollector` imports it for itself); Ray is
an optional extra (``pip install -e '.[ray]'``), and without it every entry point here raises
`RayUnavailable`, which says how to install it.

- `ray_session(address)` connects this process to Ray and disconnects it at the end:
  ``"local"`` starts a Ray of its own on this machine (stopped again at the end), ``"auto"``
  joins the cluster running on this machine (`ray start --head` or `ray start --address`), and
  ``HOST:PORT`` or ``ray://HOST:PORT`` joins a cluster elsewhere. An address is always passed:
  a bare ``ray.init()`` attaches to whatever cluster runs here and then fails when it was asked
  for CPUs.
- `RayExecutor` is a `concurrent.futures.Executor` whose ``submit`` runs the call as a Ray task
  and returns the task's ``ObjectRef.future()``, so `matches.tournament.MatchRunner` (and
  anything else written against an executor) runs on Ray unchanged. A task whose worker process
  dies (killed, out of memory, its node gone) is retried by Ray (``max_retries``); an exception
  raised by the call itself is not retried (a job is deterministic: it would raise again).

A task's result is only ever handed back once, by its future; the driver alone writes the store,
so a retried match is still recorded once.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future
from concurrent.futures import wait as wait_all
from typing import Any

from agents.errors import ArenaError

log = logging.getLogger(__name__)

#: how to get Ray, for the error raised without it
INSTALL_HINT = "pip install -e '.[ray]' (or pip install ray==2.61.0)"
#: times Ray runs a task again when its worker process dies (not when the task raises)
MAX_RETRIES = 3


class RayUnavailable(ArenaError, ImportError):
    """Ray was asked for (``--ray``) but is not installed, or the cluster cannot be reached."""


def import_ray() -> Any:
    """The `ray` module, or `RayUnavailable` saying how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise RayUnavailable(f"--ray needs Ray, which is not installed: {INSTALL_HINT}") from exc
    return ray


def _init_kwargs(address: str, num_cpus: int | None, temp_dir: str | None) -> dict[str, Any]:
    """`ray.init` keywords for `address` (see `ray_session`)."""
    kwargs: dict[str, Any] = {
        "address": address,
        # Worker processes keep to one torch / OpenMP thread: the tasks are the parallelism.
        "runtime_env": {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}},
        "log_to_driver": True,
        "configure_logging": False,  # the CLI's logging stays as it is
    }
    if address == "local":  # a Ray of our own: sized and placed as asked, no dashboard
        kwargs["num_cpus"] = num_cpus or os.cpu_count() or 1
        kwargs["include_dashboard"] = False
        if temp_dir is not None:
            kwargs["_temp_dir"] = str(temp_dir)
    elif num_cpus is not None or temp_dir is not None:
        raise ValueError("num_cpus and temp_dir apply to a local Ray only (address='local')")
    return kwargs


@contextlib.contextmanager
def ray_session(
    address: str = "local", *, num_cpus: int | None = None, temp_dir: str | None = None
) -> Iterator[Any]:
    """Connect to Ray at `address` for the block; yield the `ray` module.

    ``"local"`` starts a Ray here with `num_cpus` CPUs (default: all cores) and its session
    files under `temp_dir` (default: ``RAY_TMPDIR`` or the system temp folder), and stops it at
    the end; ``"auto"`` or ``HOST:PORT`` (``ray://HOST:PORT`` for Ray Client) joins a running
    cluster and only disconnects from it. Where this process is connected already (a test that
    shares one Ray between tests, a command inside another), the block uses that connection and
    leaves it open.
    """
    ray = import_ray()
    if not address:
        raise ValueError("a Ray address is needed: local, auto, HOST:PORT or ray://HOST:PORT")
    if ray.is_initialized():
        yield ray
        return
    try:
        ray.init(**_init_kwargs(address, num_cpus, temp_dir))
    except ConnectionError as exc:
        raise RayUnavailable(
            f"cannot reach a Ray cluster at {address!r} ({exc}); start one with "
            "`ray start --head`, or pass --ray local to start one in this process"
        ) from None
    try:
        yield ray
    finally:
        ray.shutdown()


def cluster_cpus() -> int:
    """The CPUs of the cluster this process is connected to (at least 1)."""
    ray = import_ray()
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def _call(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """What a Ray task runs: ``fn(*args, **kwargs)`` with one torch thread (see
    `matches.series.one_torch_thread`)."""
    from matches.series import one_torch_thread

    with one_torch_thread():
        return fn(*args, **kwargs)


class RayExecutor(Executor):
    """A `concurrent.futures.Executor` over Ray tasks (one CPU each); the process must be
    connected to Ray (`ray_session`). ``shutdown(cancel_futures=True)`` cancels the tasks still
    queued or running."""

    def __init__(self, *, max_retries: int = MAX_RETRIES, num_cpus: float = 1):
        ray = import_ray()
        if not ray.is_initialized():
            raise RayUnavailable("RayExecutor: not connected to Ray (use ray_session first)")
        self._ray = ray
        self._task = ray.remote(_call).options(
            num_cpus=num_cpus, max_retries=max_retries, retry_exceptions=False
        )
        self._lock = threading.Lock()
        self._refs: dict[Future, Any] = {}  # futures not done yet -> their ObjectRefs
        self._shutdown = False

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        """Run ``fn(*args, **kwargs)`` as a Ray task; `fn` and the arguments are pickled."""
        with self._lock:
            if self._shutdown:
                raise RuntimeError("cannot submit after shutdown")
            ref = self._task.remote(fn, *args, **kwargs)
            future = ref.future()
            self._refs[future] = ref
        future.add_done_callback(self._forget)
        return future

    def _forget(self, future: Future) -> None:
        with self._lock:
            self._refs.pop(future, None)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            self._shutdown = True
            outstanding = dict(self._refs)
        if cancel_futures:
            for ref in outstanding.values():
                self._ray.cancel(ref, force=False)
        if wait:
            wait_all(list(outstanding))
