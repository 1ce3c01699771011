"""Connecting to a cluster: ``local`` / ``local:N`` (a :class:`distributed.LocalCluster` of N
single-threaded worker processes on this machine, each using one PoCL compute unit; their
host-side copies of large arrays use every core, :mod:`btfcl.core.threads`) or a
scheduler's address; every worker opens its OpenCL device once, when it joins
(:class:`OpenClDevice`)."""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager

from btfcl.compute.device import DEVICE_ENV, get_device
from btfcl.core.errors import BtfclError
from btfcl.core.memory import reuse_freed_memory
from btfcl.core.threads import usable_cores

INSTALL_HINT = "--cluster needs Dask: pip install 'btfcl[cluster]'"
try:
    import dask
    import distributed
except ModuleNotFoundError:       # the optional "cluster" extra
    raise BtfclError(INSTALL_HINT) from None

CONNECT_SECONDS = 30          # to reach a scheduler, or to start a local cluster
WORKER_ENVIRON = {"MALLOC_ARENA_MAX": "1"}   # a local worker's environment from its start
_LOCAL = re.compile(r"^local(?::(.*))?$")


class ClusterError(BtfclError):
    """A scheduler that cannot be reached, or workers that cannot fit."""


class OpenClDevice(distributed.WorkerPlugin):
    """A worker plugin: the worker opens the OpenCL device ``spec`` names (as ``--device``
    does; None: the worker's own ``BTFCL_DEVICE`` or PoCL's CPU device) when it starts, so a
    worker without a usable device fails at once, naming itself, instead of at its first
    task; it also has the worker reuse freed memory (:func:`btfcl.core.memory.reuse_freed_memory`:
    Dask starts workers with ``MALLOC_TRIM_THRESHOLD_=65536``, which handed every freed
    store chunk back to the kernel, and a worker read tiles 1.7 times slower than one
    process)."""

    idempotent = True

    def __init__(self, spec: str | None):
        self.spec = spec

    def setup(self, worker) -> None:
        reuse_freed_memory()
        if self.spec is not None:
            os.environ[DEVICE_ENV] = self.spec
        try:
            device = get_device()
        except BtfclError as error:
            raise ClusterError(f"worker {worker.address}: {error}") from None
        worker.btfcl_device = device.info.label


PROBE_SECONDS = 5            # to open a connection to a worker from the client


async def _reaches(address: str, connection_args: dict) -> bool:
    """Whether this process can open a connection to ``address`` within PROBE_SECONDS."""
    try:
        comm = await distributed.comm.connect(address, timeout=PROBE_SECONDS,
                                              **connection_args)
    except (OSError, TimeoutError):
        return False
    comm.abort()
    return True


def _choose_transfers(client: distributed.Client, worker: str, log) -> None:
    """Have the client send work to and take results from the workers directly where it
    reaches ``worker``, one of them (through the scheduler, every result crosses the
    network twice and is pickled again with protocol 4, which copies its arrays), else
    through the scheduler; Dask's ``distributed.client.direct-to-workers`` decides where it
    is set."""
    if dask.config.get("distributed.client.direct-to-workers", None) is not None:
        return
    direct = client.sync(_reaches, worker, client.connection_args)
    client.direct_to_workers = direct
    if not direct:
        log(f"the worker {worker} cannot be reached from here: work and results go "
            "through the scheduler")


def _client(address: str, timeout: float) -> distributed.Client:
    module = distributed
    local = _LOCAL.match(address)
    if local:
        count = local.group(1)
        if count is not None and not (count.isascii() and count.isdecimal()):
            raise ClusterError(f"--cluster {address}: local:N takes a whole number of "
                               f"workers N, not {count!r}")
        workers = int(count or usable_cores())
        if workers < 1:
            raise ClusterError(f"--cluster {address}: a local cluster needs at least 1 worker")
        # one PoCL compute unit a worker, so N workers share the cores instead of each
        # starting a thread per core; one allocator arena, set before the process starts
        # (glibc fixes the number of arenas when a thread first needs its own, before the
        # plugin's reuse_freed_memory runs); the nanny also sets these variables in this
        # process's environment, so that they reach any process it starts later; the
        # workers' own log stays quiet: the client reports a failed task with its worker
        environ = {**dask.config.get("distributed.nanny.pre-spawn-environ", {}),
                   **WORKER_ENVIRON}
        with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
            cluster = module.LocalCluster(n_workers=workers, threads_per_worker=1,
                                          processes=True, dashboard_address=":0",
                                          silence_logs=logging.CRITICAL,
                                          env={"POCL_MAX_PTHREAD_COUNT": "1"})
        return module.Client(cluster, timeout=timeout)
    try:
        return module.Client(address, timeout=timeout)
    except ValueError as error:         # Dask's parse of the address
        raise ClusterError(f"--cluster {address}: not a scheduler address such as "
                           f"tcp://HOST:PORT, nor local / local:N ({error})") from None
    except (OSError, TimeoutError) as error:
        raise ClusterError(f"cannot reach the Dask scheduler at {address} within "
                           f"{timeout:g} s ({error})") from None


@contextmanager
def connect(address: str, device: str | None = None, log=lambda line: None,
            timeout: float = CONNECT_SECONDS) -> Iterator[distributed.Client]:
    """A Dask client of the cluster at ``address`` (``local``, ``local:N`` or a scheduler's
    address), its workers' devices opened; a local cluster ends with the block. Reaching the
    scheduler and finding a worker each wait at most ``timeout`` seconds."""
    client = _client(address, timeout)
    try:
        try:
            client.wait_for_workers(1, timeout=timeout)
        except TimeoutError:
            raise ClusterError(f"the Dask scheduler at {address} has no workers (waited "
                               f"{timeout:g} s); start some with `dask worker "
                               f"{client.scheduler.address}`") from None
        client.register_plugin(OpenClDevice(device), name="btfcl-device")
        devices = client.run(lambda dask_worker: dask_worker.btfcl_device)
        _choose_transfers(client, min(devices), log)
        log(f"cluster {client.scheduler.address}: {len(devices)} workers "
            f"({', '.join(sorted(set(devices.values())))}); dashboard {client.dashboard_link}")
        yield client
    finally:
        cluster = client.cluster
        client.close()
        if cluster is not None:
            cluster.close()
