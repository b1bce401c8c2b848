"""A bake farm on Ray: a pass's simulation units run as Ray tasks; the driver alone writes.

:class:`RayExecutor` is an :data:`~sushi_prt.baking.passes.Executor`: ``bake(scene, out,
executor=RayExecutor(address))`` (or ``sushi-prt bake --farm ray[://HOST:PORT]``) sends each
pass's units to a Ray cluster and yields their results as they finish; the driver loads and
saves the unit journal (:mod:`sushi_prt.baking.journal`) and writes the sets, exactly as a local
bake, so a farm bake is resumable and gives the same bytes (a unit's rays depend on its points,
seed and stream only, and every worker runs the same :func:`~sushi_prt.baking.runner.run_unit`).

What travels: the shapes of a pass (one tuple for all its units) and, for a bounce, the previous
pass (one ``(ΣV, C·n²) float32`` array for all its units; factored, ``(ΣV, n²)`` and the
albedo ``(ΣV, C)``, one reference each) are put into Ray's object store once per pass
(``ray.put``); each task gets references to them and the unit's own points (positions,
normals, offsets, ids: 60 bytes a point), and returns the unit's values ``(P, K) float32``. A
worker keeps the last shared objects it fetched, so the chunks of one pass share one Mitsuba
scene and one set of bounce buffers there as they do locally.

Faults: the tasks are declared with ``max_retries`` (a worker process or node that dies
mid-unit has its unit run again elsewhere — Ray's retry of system failures, which also rebuilds
a finished result lost with its node; a unit that *raises* is not retried: its error is raised
here, as locally); at most ``in_flight`` tasks are queued at once (default: twice the
cluster's CPUs over ``cpus_per_unit``), so the driver's memory and the object store stay bounded
whatever the number of units; if the driver stops (an error, Ctrl-C), its pending tasks are
cancelled and the journal keeps every unit that came back.

Dr.Jit threads: a task asks Ray for ``cpus_per_unit`` CPUs and its worker sets Dr.Jit's thread
pool to that many threads, so the workers of a node never oversubscribe it. The default is a
whole node (the smallest node's CPUs): one worker per node, whose Dr.Jit threads use all its
cores, so a node holds one Mitsuba scene and one copy of a bounce's buffers (a worker per core
would hold one each, and measured 1.1–1.7× the local time on a bounce-heavy receiver here,
against 0.9–1.2× for a whole-node worker: ``benchmarks/farm.py``); ``cpus_per_unit=1`` runs a
worker per core. The worker's Mitsuba variant is the driver's
(:func:`sushi_prt.base.backend.variant`, sent to the workers through the job's environment and
checked on each unit), and its package versions must equal the driver's
(:func:`sushi_prt.baking.store.versions`): a mismatch fails the unit.

Ray is the optional ``farm`` extra (``pip install 'sushi-prt[farm]'``), imported only here.

Public names: :class:`RayExecutor`, :func:`executor_for`, :data:`INSTALL_HINT`.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import socket
from collections.abc import Iterator, Sequence
from urllib.parse import urlsplit

import numpy as np

from ..base.errors import InputError, SetupError, SushiPrtError
from .units import SimulationUnit, UnitResult

__all__ = ["INSTALL_HINT", "RayExecutor", "executor_for"]

log = logging.getLogger(__name__)

INSTALL_HINT = "install the farm extra: pip install 'sushi-prt[farm]'"
CONNECT_TIMEOUT_S = 5.0  # a cluster that does not accept a TCP connection in this time is down
DEFAULT_MAX_RETRIES = 3  # runs of a unit whose worker died, after the first
CLIENT_PORT = 10001  # Ray Client's default port (``ray://HOST`` without one)
GCS_PORT = 6379  # a Ray head's default GCS port (``HOST`` without one)


def executor_for(spec: str) -> RayExecutor:
    """The executor of the CLI's ``--farm`` value: ``ray`` (a local Ray instance, or the
    cluster ``$RAY_ADDRESS`` names) or ``ray://HOST[:PORT]`` (a cluster's Ray Client server).
    Raises :class:`~sushi_prt.base.errors.InputError` naming the value otherwise."""
    if spec == "ray":
        return RayExecutor()
    if spec.startswith("ray://") and len(spec) > len("ray://"):
        return RayExecutor(spec)
    raise InputError(
        f"{spec!r}: expected 'ray' (a local Ray instance) or 'ray://HOST:PORT' "
        "(a Ray cluster's client address)",
        field="--farm",
    )


class RayExecutor:
    """Runs simulation units on a Ray cluster (an :data:`~sushi_prt.baking.passes.Executor`).

    ============== ======================================================================
    ``address``    ``None``: ``$RAY_ADDRESS`` if set, else a new local Ray instance;
                   ``"ray://HOST:PORT"``: a Ray Client server; ``"HOST:PORT"``: a cluster's
                   GCS (the driver on a cluster node); ``"auto"``: the cluster on this node
    ``cpus_per_unit`` CPUs Ray reserves for a task, and its worker's Dr.Jit threads
                   (default: the CPUs of the cluster's smallest node)
    ``max_retries`` runs of a unit whose worker or node died, after the first (3)
    ``in_flight``  tasks queued at once (default: 2 × cluster CPUs / ``cpus_per_unit``)
    ``local_cpus`` CPUs of a new local instance (default: all of this machine's)
    ============== ======================================================================

    If Ray is already initialised in this process (a test's cluster, a notebook), that
    connection is used (``address`` must then be ``None``; ``local_cpus`` is ignored). A
    cluster where no Ray service answers within :data:`CONNECT_TIMEOUT_S` raises
    :class:`~sushi_prt.base.errors.SushiPrtError` naming the address; Ray not installed raises
    :class:`~sushi_prt.base.errors.SetupError` saying which extra to install. :meth:`close`
    (or leaving a ``with`` block) shuts down what this executor started.
    """

    def __init__(
        self,
        address: str | None = None,
        *,
        cpus_per_unit: int | None = None,
        max_retries: int = DEFAULT_MAX_RETRIES,
        in_flight: int | None = None,
        local_cpus: int | None = None,
    ):
        for name, value, low in (
            ("cpus_per_unit", cpus_per_unit, 1),
            ("max_retries", max_retries, 0),
            ("in_flight", in_flight, 1),
        ):
            if value is not None and (not isinstance(value, int) or value < low):
                raise InputError(f"RayExecutor {name}={value!r}: expected an integer >= {low}")
        if max_retries is None:
            raise InputError("RayExecutor max_retries=None: expected an integer >= 0")
        self._ray = ray = _import_ray()
        from ..base.backend import variant
        from .store import versions

        self.max_retries = max_retries
        self._started = False
        self._expected = {"variant": variant(), "versions": versions()}
        if not ray.is_initialized():
            self.address = address or os.environ.get("RAY_ADDRESS") or None
            self._from_env = address is None and self.address is not None
            self._connect(local_cpus)
        elif address is not None:
            raise SetupError(
                f"Ray is already initialised in this process; cannot connect to {address} "
                "as well (use RayExecutor() for the existing connection, or ray.shutdown())"
            )
        else:
            self.address, self._from_env = None, False
            log.info("using the Ray connection this process already has")
        nodes = [int(n["Resources"].get("CPU", 0)) for n in ray.nodes() if n["Alive"]]
        nodes = [c for c in nodes if c > 0]
        if not nodes or (cpus_per_unit or 1) > max(nodes):
            raise SetupError(
                f"the Ray cluster{self._where()} has no node with "
                f"{cpus_per_unit or 1} CPUs (nodes' CPUs: {nodes})"
            )
        cpus = sum(nodes)
        self.cpus_per_unit = cpus_per_unit = cpus_per_unit or min(nodes)
        self.in_flight = in_flight or max(1, 2 * cpus // cpus_per_unit)
        self._task = ray.remote(_run_on_worker).options(
            num_cpus=cpus_per_unit, max_retries=max_retries, retry_exceptions=False
        )
        log.info(
            "Ray farm%s: %d nodes, %d CPUs, %d CPUs a unit, %d tasks in flight",
            self._where(),
            len(nodes),
            cpus,
            cpus_per_unit,
            self.in_flight,
        )

    def __call__(self, units: Sequence[SimulationUnit]) -> Iterator[tuple[int, UnitResult]]:
        """Run ``units`` (one pass's, independent) on the cluster; yield ``(position, result)``
        as each finishes."""
        ray = self._ray
        shared: dict[int, object] = {}  # id of a shared object -> its ray.put reference

        def put(obj):
            if obj is None:
                return None
            if id(obj) not in shared:  # ``units`` holds the objects: ids are not reused
                shared[id(obj)] = ray.put(obj)
            return shared[id(obj)]

        def submit(k: int):
            unit = units[k]
            # the unit's own points
            own = dataclasses.replace(unit, shapes=(), previous=None, previous_albedo=None)
            # the references are boxed in lists, so the worker fetches (and keeps) them itself
            refs = [put(unit.shapes), put(unit.previous), put(unit.previous_albedo)]
            return self._task.remote(own, refs, self._expected)

        pending: dict[object, int] = {}
        queue = iter(range(len(units)))
        try:
            for k in queue:
                pending[submit(k)] = k
                if len(pending) >= self.in_flight:
                    break
            while pending:
                (ready,), _ = ray.wait(list(pending), num_returns=1)
                k = pending.pop(ready)
                result = self._result(ready, units[k])
                for j in queue:
                    pending[submit(j)] = j
                    break
                yield k, result
        finally:
            for ref in pending:  # the driver stopped early: the rest is not needed
                ray.cancel(ref)

    def close(self) -> None:
        """Shut down the Ray instance or connection this executor started."""
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
        self._started = False

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _result(self, ref, unit: SimulationUnit) -> UnitResult:
        """The unit's result, copied out of the object store (so the store frees it); a task
        that failed raises its own error (or says which unit was lost)."""
        ray = self._ray
        try:
            result = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            cause = exc.cause if isinstance(exc.cause, BaseException) else None
            if isinstance(cause, SushiPrtError):
                raise cause from exc
            raise SushiPrtError(f"unit {_describe(unit)} failed on the farm: {exc}") from exc
        except ray.exceptions.RayError as exc:  # worker or node lost more than max_retries times
            raise SushiPrtError(
                f"unit {_describe(unit)} was lost on the farm{self._where()} after "
                f"{self.max_retries} retries: {exc}"
            ) from exc
        return UnitResult(np.array(result.values), result.rays_traced)

    def _connect(self, local_cpus: int | None) -> None:
        ray = self._ray
        env = {"env_vars": {"SUSHI_PRT_VARIANT": self._expected["variant"]}}
        if self.address is None:
            kwargs = {"num_cpus": local_cpus, "include_dashboard": False}
            ray.init(runtime_env=env, **kwargs)
        else:
            try:
                _check_reachable(self.address)
            except SushiPrtError as exc:
                if self._from_env:
                    raise SushiPrtError(f"$RAY_ADDRESS: {exc}") from exc
                raise
            try:
                ray.init(address=self.address, runtime_env=env)
            except (ConnectionError, TimeoutError, OSError) as exc:
                raise SushiPrtError(
                    f"cannot connect to the Ray cluster at {self.address}: {exc}"
                ) from exc
        self._started = True

    def _where(self) -> str:
        return "" if self.address is None else f" at {self.address}"


def _import_ray():
    """The ``ray`` module, or :class:`SetupError` saying which extra to install."""
    try:
        import ray
    except ImportError as exc:
        raise SetupError(
            f"the bake farm needs Ray, which is not installed: {INSTALL_HINT}"
        ) from exc
    return ray


def _check_reachable(address: str) -> None:
    """Fail fast (each step within :data:`CONNECT_TIMEOUT_S`) unless a Ray service answers at
    ``address``: Ray's own attempts retry for half a minute (Ray Client) or indefinitely (a GCS
    address) before giving up. First a TCP connection, then one gRPC call of the service the
    address names (``ray://``: the client server's ping; else the GCS's cluster id): a reply,
    or a refusal for want of Ray's authentication token, is a Ray service; "unimplemented",
    "unavailable" or no reply is not (a proxy, another server, a dead host)."""
    if address == "auto":
        return  # the cluster on this node: Ray finds it (or says there is none) at once
    client = address.startswith("ray://")
    split = urlsplit(address if "://" in address else f"//{address}")
    try:
        host, port = split.hostname, split.port or (CLIENT_PORT if client else GCS_PORT)
    except ValueError as exc:  # a port that is not a number
        raise InputError(f"Ray cluster address {address!r}: {exc}", field="address") from exc
    if not host:
        raise InputError(f"Ray cluster address {address!r}: expected HOST:PORT", field="address")
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        timed_out = isinstance(exc, socket.timeout)
        reason = f"no answer in {CONNECT_TIMEOUT_S:g} s" if timed_out else exc.strerror or exc
        raise SushiPrtError(
            f"cannot reach the Ray cluster at {address} ({host}:{port}: {reason}); "
            "is `ray start --head` running there?"
        ) from exc
    status = _ray_rpc_status(f"{host}:{port}", client)
    if status is not None:
        service = "Ray Client server" if client else "Ray cluster (GCS)"
        raise SushiPrtError(
            f"no {service} answers at {address} ({status} within {CONNECT_TIMEOUT_S:g} s); "
            "check the address and port (Ray Client: ray://HEAD:10001; GCS: HEAD:6379)"
        )


def _ray_rpc_status(target: str, client: bool) -> str | None:
    """``None`` when a Ray service answers one gRPC call at ``target``, else what went wrong.
    Skipped (``None``) where the call cannot be made as Ray would: TLS (``$RAY_USE_TLS``), or
    no ``grpc`` module."""
    if os.environ.get("RAY_USE_TLS", "0").lower() not in ("0", "false", ""):
        return None
    try:
        import grpc
        from ray.core.generated import (
            gcs_service_pb2,
            gcs_service_pb2_grpc,
            ray_client_pb2,
            ray_client_pb2_grpc,
        )
    except ImportError:
        return None
    with grpc.insecure_channel(target) as channel:
        try:
            if client:
                request = ray_client_pb2.ClusterInfoRequest(
                    type=ray_client_pb2.ClusterInfoType.PING
                )
                stub = ray_client_pb2_grpc.RayletDriverStub(channel)
                stub.ClusterInfo(request, timeout=CONNECT_TIMEOUT_S)
            else:
                stub = gcs_service_pb2_grpc.NodeInfoGcsServiceStub(channel)
                stub.GetClusterId(gcs_service_pb2.GetClusterIdRequest(), timeout=CONNECT_TIMEOUT_S)
        except grpc.RpcError as exc:
            code = exc.code()
            if code in (grpc.StatusCode.UNAUTHENTICATED, grpc.StatusCode.PERMISSION_DENIED):
                return None  # Ray's token authentication: a Ray service, which ray.init satisfies
            return f"gRPC {code.name}: {exc.details() or 'no details'}"
    return None


def _describe(unit: SimulationUnit) -> str:
    return (
        f"(PRT {unit.prt_index}, {unit.receiver!r}, pass {unit.bounce}, "
        f"{len(unit.point_ids)} points)"
    )


# ---- worker side ---------------------------------------------------------------------------

_FETCHED: dict[str, object] = {}  # the shared objects of the current pass, by reference


def _run_on_worker(own: SimulationUnit, refs: list, expected: dict) -> UnitResult:
    """A Ray task: run one unit with the shared objects of its pass (``refs``: shapes, the
    previous pass and its factored albedo, each or ``None``) through the same
    :func:`~sushi_prt.baking.runner.run_unit` a local bake calls."""
    from ..base.backend import mitsuba, variant
    from . import runner
    from .store import versions

    if variant() != expected["variant"] or versions() != expected["versions"]:
        raise SetupError(
            f"farm worker on {socket.gethostname()} runs {variant()} {versions()}, the driver "
            f"{expected['variant']} {expected['versions']}: install the same versions everywhere"
        )
    mitsuba()  # sets the variant; imports drjit
    import drjit as dr
    import ray

    cpus = int(ray.get_runtime_context().get_assigned_resources().get("CPU", 1))
    if dr.thread_count() != max(cpus, 1):
        dr.set_thread_count(max(cpus, 1))
    shapes, previous, previous_albedo = (_fetch(ref) for ref in refs)
    unit = dataclasses.replace(
        own, shapes=shapes, previous=previous, previous_albedo=previous_albedo
    )
    return runner.run_unit(unit)


def _fetch(ref):
    """``ray.get(ref)``, kept while the pass lasts: the same objects for every unit of a pass
    on this worker (the scene and bounce caches of :mod:`~sushi_prt.baking.runner` match them
    by identity)."""
    if ref is None:
        return None
    import ray

    key = ref.hex()
    if key not in _FETCHED:
        if len(_FETCHED) >= 3:  # a pass's shapes, previous pass and its albedo: older are done
            _FETCHED.pop(next(iter(_FETCHED)))
        _FETCHED[key] = ray.get(ref)
    return _FETCHED[key]
