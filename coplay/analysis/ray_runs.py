"""A study's training runs as Ray tasks: ``coplay study --ray`` (a local Ray) or ``--ray ADDRESS`` (a cluster).

Ray is an optional extra (``pip install -e ".[ray]"``, Ray core only), imported only when asked for. Each
training run is one task with one CPU, named ``train AGENT`` (the worker's process title while it runs, as
``ps`` shows it). A task whose worker process dies (killed, out of memory, its node lost) is retried on
another worker up to ``RETRIES`` times; the retry calls the same ``train``, which resumes the run from the
checkpoint (``run.pt``) in its own folder, so the work done before the last step ended is not done again. A
Python error in a run is not retried: it would only fail again.

The workers write into the study's folder: on a local Ray that is the local disk; a cluster needs a file
system shared by every node, mounted at the same path, and coplay installed on every node.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from coplay.core.errors import ConfigError

INSTALL = 'pip install -e ".[ray]"'
LOCAL = "local"  # ``--ray`` alone: start a Ray of our own for the study (Ray's own name for that address)
RETRIES = 3  # tries after the first when a run's worker process dies


def import_ray() -> Any:
    """The ``ray`` module; ConfigError naming the extra to install when it is not there."""
    try:
        import ray
    except ImportError:
        raise ConfigError(f"--ray needs Ray, an optional extra: {INSTALL} (Ray core only)") from None
    return ray


class RayTasks:
    """Submits training runs to Ray, as ``ProcessPoolExecutor.submit`` would, each one's result a ``Future``.

    ``address`` ``"local"`` starts a local Ray with ``jobs`` CPUs and no dashboard, shut down on ``close``;
    any other address (``auto``, ``HOST:PORT``, ``ray://HOST:10001``) connects to a running cluster and only
    disconnects from it. A process already connected to Ray (``ray.init`` called before) keeps its
    connection. ``slots``: how many runs to keep submitted at once (``None`` on a cluster: all that are
    ready, so that an autoscaler sees them).
    """

    def __init__(self, address: str, jobs: int) -> None:
        self.ray = ray = import_ray()
        self.address = address
        self.slots: int | None = jobs if address == LOCAL else None
        self._connected_here = not ray.is_initialized()
        if self._connected_here:
            options: dict[str, Any] = {"num_cpus": jobs, "include_dashboard": False} if address == LOCAL else {}
            try:
                ray.init(address=address, **options)
            except ConnectionError as error:
                raise ConfigError(f"--ray {address}: cannot connect to a Ray cluster there: {error}") from None
        self._remote: dict[Callable[..., Any], Any] = {}

    def cpus(self) -> int:
        """The CPUs of the Ray it runs on."""
        return int(self.ray.cluster_resources().get("CPU", 0))

    def submit(self, name: str, fn: Callable[..., Any], /, *args: Any) -> Future:
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = self.ray.remote(fn)
        task = remote.options(name=name, num_cpus=1, max_retries=RETRIES, retry_exceptions=False)
        return task.remote(*args).future()

    def close(self) -> None:
        if self._connected_here:
            self.ray.shutdown()  # a local Ray stops; a cluster goes on, only this driver leaves it
