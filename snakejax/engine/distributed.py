"""Multi-process runs: each process scores its share of a batch, every process gets every score.

``snakejax train`` / ``snakejax evaluate`` across P processes (one machine or many): every
process runs the same program on the same inputs; :func:`shared_evaluate` splits a batch of B
candidates into P contiguous shares of ``ceil(B / P)`` rows (the last shares padded with
copies of a real row, so every process compiles and runs the same shape), each process scores
its share, and the raw result arrays of every share are exchanged so that every process holds
the whole (B,) outcome, bit for bit.  Every process then runs the same ``tell`` and holds the
same annealing state; only process 0 writes the run folder (see :mod:`snakejax.train`).

Which processes: :func:`resolve` reads, field by field, the flags ``--coordinator HOST:PORT
--num-processes N --process-id I``, else the variables ``JAX_COORDINATOR_ADDRESS``,
``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``, else a SLURM step (``SLURM_NTASKS``,
``SLURM_PROCID``; coordinator: the step's first node, port from the job id or
``JAX_COORDINATOR_PORT``) or an Open MPI job (``OMPI_COMM_WORLD_SIZE`` / ``_RANK``), which is
what ``jax.distributed.initialize()`` itself auto-detects (jax 0.10.2 reads only
``JAX_COORDINATOR_ADDRESS`` of its own variables; the two others are snakejax's).  One
process (nothing set, or ``--num-processes 1``) is the plain single-process run.

The exchange: the key-value store of the ``jax.distributed`` coordination service (the
``DistributedRuntimeClient`` that ``jax.distributed.initialize`` connects), not
``jax.experimental.multihost_utils.process_allgather``.  Each process stores its share as
bytes (``np.save`` of every leaf: dtype, shape and raw values, so the gather is exact, no
reduction, no cast) under a per-round key and reads every other process's key.  Why not
``process_allgather``: on CPU it needs cross-process collectives, which are off by default
(``jax_cpu_collectives_implementation="gloo"`` must be set before the backend starts; it
worked in a probe on jax 0.10.2, but gloo opens its own TCP connections between every pair of
processes, on ports a cluster's firewall may close), its inputs go through ``jax.numpy``, so
float64 scores become float32 unless ``jax_enable_x64`` is on, and it builds a global device
array from the processes' devices.  The key-value store needs only the coordinator's port,
moves any bytes exactly, and carries an error from one process to the others (a share that
fails raises the same one-line error in every process instead of leaving them waiting).

Each round also carries a digest of the full batch each process was given: if the processes'
states ever diverged (e.g. machines whose CPUs round ``tell`` differently), every process
stops with an error instead of silently mixing two searches.

Launch: see ``docs/cluster.md``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import math
import os
import threading

import numpy as np

FLAGS = ("--coordinator", "--num-processes", "--process-id")
ENV = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
GATHER_TIMEOUT_S = float(os.environ.get("SNAKEJAX_GATHER_TIMEOUT", 24 * 3600))
"""How long a process waits for the others' shares in one round (a peer that dies is reported
sooner by the coordination service's heartbeats)."""
INIT_TIMEOUT_S = int(os.environ.get("SNAKEJAX_INIT_TIMEOUT", 300))
"""How long ``jax.distributed.initialize`` waits for every process to join."""


class PeerFailed(ValueError):
    """Another process of the run failed; the message names it and its error."""


@dataclasses.dataclass(frozen=True)
class Processes:
    """Which process this is of how many, and where they meet (``HOST:PORT``)."""

    num_processes: int = 1
    process_id: int = 0
    coordinator: str | None = None
    source: str = "single process"

    @property
    def multi(self) -> bool:
        return self.num_processes > 1

    @property
    def is_main(self) -> bool:
        """Process 0: the one that writes files and prints."""
        return self.process_id == 0


SINGLE = Processes()

# -- which processes ---------------------------------------------------------------------


def _env_int(environ, name):
    text = environ.get(name)
    if text is None or text.strip() == "":
        return None
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"{name}={text!r} must be an integer") from None


def _cluster(environ):
    """(coordinator, num_processes, process_id, name) of a SLURM step or Open MPI job, as
    ``jax.distributed.initialize`` would detect them; None outside one."""
    port = environ.get("JAX_COORDINATOR_PORT")
    if all(k in environ for k in ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_NTASKS", "SLURM_PROCID")):
        nodes = environ["SLURM_STEP_NODELIST"]
        cut = next((i for i, ch in enumerate(nodes) if ch in ",["), len(nodes))
        host = nodes[:cut]
        if cut < len(nodes) and nodes[cut] == "[":  # node[001-004,007],other -> node001
            rest = nodes[cut + 1:]
            host += rest[:next((i for i, ch in enumerate(rest) if ch in ",-]"), len(rest))]
        if port is None:  # jax's choice: the ephemeral range, from the job id
            port = str(int(environ["SLURM_JOB_ID"]) % 2**12 + (65535 - 2**12 + 1))
        return f"{host}:{port}", _env_int(environ, "SLURM_NTASKS"), _env_int(environ, "SLURM_PROCID"), "SLURM"
    if "OMPI_COMM_WORLD_SIZE" in environ and "OMPI_COMM_WORLD_RANK" in environ:
        coordinator = None
        uri = environ.get("OMPI_MCA_orte_hnp_uri")
        if uri:  # "<jobid>.0;tcp://10.0.0.1,...:port": jax's rule
            import re

            m = re.search(r"tcp://(.+?)[,:]|tcp6://\[(.+?)[,\]]", uri)
            if m:
                if port is None:
                    port = str(int(uri.split(".", 1)[0]) // 2**12 % 2**12 + (65535 - 2**12 + 1))
                coordinator = f"{next(g for g in m.groups() if g)}:{port}"
        return (coordinator, _env_int(environ, "OMPI_COMM_WORLD_SIZE"), _env_int(environ, "OMPI_COMM_WORLD_RANK"),
                "Open MPI")
    return None


def _check_address(address: str, what: str) -> str:
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{what} {address!r} must be HOST:PORT with a port in 1..65535 (e.g. 10.0.0.1:4321)")
    return address


def resolve(coordinator=None, num_processes=None, process_id=None, environ=None) -> Processes:
    """The :class:`Processes` of this run from the flags' values (None: not typed), else the
    environment (see the module doc); ``ValueError`` naming the flag or variable at fault."""
    environ = os.environ if environ is None else environ
    cluster = _cluster(environ) or (None, None, None, None)
    fields = {}
    for i, (flag, var, typed) in enumerate(zip(FLAGS, ENV, (coordinator, num_processes, process_id), strict=True)):
        if typed is not None:
            fields[i] = (typed, flag)
        elif var in environ and environ[var].strip():
            fields[i] = (environ[var] if i == 0 else _env_int(environ, var), var)
        elif cluster[i] is not None:
            fields[i] = (cluster[i], f"{cluster[3]}'s {('coordinator', 'task count', 'task id')[i]}")
        else:
            fields[i] = (None, flag)
    (addr, addr_from), (n, n_from), (pid, pid_from) = fields[0], fields[1], fields[2]
    if n is not None and n < 1:
        raise ValueError(f"{n_from} must be >= 1, got {n}")
    if num_processes == 1 and process_id in (None, 0):
        return SINGLE  # --num-processes 1: run alone, whatever the environment says
    if pid is not None and pid < 0:
        raise ValueError(f"{pid_from} must be >= 0, got {pid}")
    if n is None:
        if pid is not None or addr is not None:
            given = pid_from if pid is not None else addr_from
            raise ValueError(f"{given} needs --num-processes N (or JAX_NUM_PROCESSES)")
        return SINGLE
    if pid is not None and pid >= n:
        raise ValueError(f"{pid_from} {pid} is out of range for {n} processes ({n_from} {n}): use 0..{n - 1}")
    if n == 1:
        return SINGLE
    if addr is None:
        raise ValueError(f"{n_from} {n} needs --coordinator HOST:PORT (or JAX_COORDINATOR_ADDRESS): the address "
                         f"of process 0, where the processes meet")
    if pid is None:
        raise ValueError(f"{n_from} {n} needs --process-id I (0..{n - 1}; or JAX_PROCESS_ID) in every process")
    _check_address(str(addr), addr_from)
    sources = sorted({s for s in (addr_from, n_from, pid_from)})
    return Processes(int(n), int(pid), str(addr), ", ".join(sources))


def add_arguments(parser) -> None:
    """The three flags of a multi-process run (for ``train`` and ``evaluate``)."""
    g = parser.add_argument_group("multi-process runs (see docs/cluster.md)")
    g.add_argument("--coordinator", metavar="HOST:PORT", default=None,
                   help="address of process 0, where the processes meet (default: JAX_COORDINATOR_ADDRESS, SLURM)")
    g.add_argument("--num-processes", type=int, metavar="N", default=None,
                   help="processes sharing the run (default: JAX_NUM_PROCESSES, SLURM_NTASKS, ...; else 1)")
    g.add_argument("--process-id", type=int, metavar="I", default=None,
                   help="this process, 0..N-1; process 0 writes and prints (default: JAX_PROCESS_ID, SLURM_PROCID)")


# -- the exchange ------------------------------------------------------------------------


_OK, _ERR = b"\x00", b"\x01"


class Exchange:
    """All-gathers of bytes among the processes through a key-value store ``client`` (the
    ``jax.distributed`` client, or a stand-in with ``key_value_set_bytes``,
    ``blocking_key_value_get_bytes`` and ``key_value_delete``).  Every process makes the same
    sequence of calls; call r uses keys ``snakejax/<r>/<process>``."""

    def __init__(self, procs: Processes, client=None, prefix: str = "snakejax"):
        if procs.multi and client is None:
            raise ValueError("a multi-process exchange needs a key-value client")
        self.procs, self.client, self.prefix = procs, client, prefix
        self.round = 0

    def _key(self, r: int, pid: int) -> str:
        return f"{self.prefix}/{r}/{pid}"

    def allgather(self, payload: bytes) -> list[bytes]:
        """Every process's ``payload`` of this round, in process order."""
        return self._exchange(_OK + bytes(payload))

    def fail(self, error: BaseException) -> None:
        """Tell the others this process stopped (they raise :class:`PeerFailed` in the round
        they wait in); call once, instead of the next :meth:`allgather`."""
        if self.procs.multi:
            with contextlib.suppress(Exception):
                self._exchange(_ERR + _message(error).encode(), wait=False)

    def _exchange(self, record: bytes, wait: bool = True) -> list[bytes]:
        r, me, n = self.round, self.procs.process_id, self.procs.num_processes
        self.round += 1
        if not self.procs.multi:
            records = [record]
        else:
            self.client.key_value_set_bytes(self._key(r, me), record)
            if not wait:
                return []
            records = [record if j == me else
                       bytes(self.client.blocking_key_value_get_bytes(self._key(r, j), int(GATHER_TIMEOUT_S * 1000)))
                       for j in range(n)]
            if r >= 1:
                # Process j published round r only after reading every round r-1 key, this
                # process's among them: no one reads that key again.
                with contextlib.suppress(Exception):
                    self.client.key_value_delete(self._key(r - 1, me))
        for j, rec in enumerate(records):
            if rec[:1] == _ERR and j != me:
                raise PeerFailed(f"process {j} of {n} stopped: {rec[1:].decode(errors='replace')}")
        return [rec[1:] for rec in records]


def _message(error: BaseException) -> str:
    text = str(error) or type(error).__name__
    return " ".join(text.split())


# -- the process-wide state --------------------------------------------------------------

_lock = threading.Lock()
_current: tuple[Processes, Exchange] = (SINGLE, Exchange(SINGLE))


def current() -> Processes:
    """This process's :class:`Processes` (:data:`SINGLE` unless :func:`initialize` joined a run)."""
    return _current[0]


def exchange() -> Exchange:
    return _current[1]


def initialize(procs: Processes) -> Processes:
    """Join the run of ``procs`` (``jax.distributed.initialize``; nothing for one process).
    Must come before anything starts jax's backend (``jax.devices()``, any computation)."""
    global _current
    if not procs.multi:
        return procs
    import jax

    with _lock:
        if current().multi:
            if current() != procs:
                raise ValueError(f"this process already joined another run ({current()})")
            return procs
        try:
            jax.distributed.initialize(procs.coordinator, procs.num_processes, procs.process_id,
                                       cluster_detection_method="deactivate", initialization_timeout=INIT_TIMEOUT_S)
        except RuntimeError as e:
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            if "before any JAX" in first or "backend" in first:
                raise ValueError(f"cannot join a multi-process run: jax already started in this process ({first})") \
                    from None
            raise ConnectionError(
                f"process {procs.process_id} of {procs.num_processes} could not join the run at "
                f"{procs.coordinator} ({procs.source}): {first}") from None
        from jax._src import distributed as _jd  # the connected DistributedRuntimeClient

        _current = (procs, Exchange(procs, _jd.global_state.client))
    return procs


def shutdown(error: BaseException | None = None) -> None:
    """Leave the run (after telling the others of ``error``, if one stopped this process)."""
    global _current
    procs, ex = _current
    if not procs.multi:
        return
    if error is not None:
        ex.fail(error)
    import jax

    with contextlib.suppress(Exception):
        jax.distributed.shutdown()
    _current = (SINGLE, Exchange(SINGLE))


@contextlib.contextmanager
def joined(args):
    """For a CLI command with :func:`add_arguments`' flags: join the run they (or the
    environment) name for the ``with`` block, and leave it however the block ends."""
    if not hasattr(args, "num_processes"):
        yield SINGLE
        return
    procs = initialize(resolve(args.coordinator, args.num_processes, args.process_id))
    try:
        yield procs
    except BaseException as e:
        shutdown(e)
        raise
    shutdown()


# -- shares ------------------------------------------------------------------------------


def share(n: int, num_processes: int, process_id: int) -> tuple[int, int, int]:
    """(start, stop, size): process ``process_id``'s contiguous rows ``start:stop`` of ``n``,
    every share padded to ``size = ceil(n / num_processes)`` rows (a share may be empty)."""
    if n < 1 or num_processes < 1 or not 0 <= process_id < num_processes:
        raise ValueError(f"share: need n >= 1 and 0 <= process_id < num_processes, got {n}, {process_id}, "
                         f"{num_processes}")
    size = math.ceil(n / num_processes)
    start = min(process_id * size, n)
    return start, min(start + size, n), size


def local_block(x: np.ndarray, num_processes: int, process_id: int) -> np.ndarray:
    """This process's ``size`` rows of ``x`` (axis 0): its share, padded by repeating its last
    row (an empty share repeats the batch's last row)."""
    x = np.asarray(x)
    start, stop, size = share(x.shape[0], num_processes, process_id)
    block = x[start:stop] if stop > start else x[-1:]
    if block.shape[0] < size:
        block = np.concatenate([block, np.repeat(block[-1:], size - block.shape[0], axis=0)])
    return block


def assemble(blocks, n: int) -> np.ndarray:
    """The (n, ...) batch from every process's padded block (in process order): shares are
    contiguous and only the last non-empty one is partial, so it is the blocks end to end,
    cut at n."""
    return np.concatenate([np.asarray(b) for b in blocks])[:n]


def _pack(leaves) -> bytes:
    buf = io.BytesIO()
    for leaf in leaves:
        np.save(buf, np.asarray(leaf), allow_pickle=False)
    return buf.getvalue()


def _unpack(data: bytes, count: int) -> list[np.ndarray]:
    buf = io.BytesIO(data)
    return [np.load(buf, allow_pickle=False) for _ in range(count)]


def _digest(x: np.ndarray) -> bytes:
    x = np.ascontiguousarray(x)
    return hashlib.sha256(f"{x.dtype.str}{x.shape}".encode() + x.tobytes()).digest()


def shared_evaluate(params, *, evaluate_fn=None, exchange_: Exchange | None = None, **kwargs):
    """:func:`snakejax.engine.evaluate.evaluate` of ``params`` (B, P) or (P,), each process
    scoring its :func:`share`; every process returns the whole outcome (leaves as numpy
    arrays), the same bits as one process scoring all B.  With one process it is ``evaluate``.

    A share that raises makes every process raise (:class:`PeerFailed` in the others)."""
    ex = exchange() if exchange_ is None else exchange_
    if evaluate_fn is None:
        from .evaluate import evaluate as evaluate_fn
    if not ex.procs.multi and exchange_ is None:
        return evaluate_fn(params, **kwargs)
    import jax

    theta = np.asarray(params)
    single = theta.ndim == 1
    theta = np.atleast_2d(theta)
    procs = ex.procs
    if theta.shape[0] == 0:
        raise ValueError("params holds no candidates")
    try:
        if kwargs.get("variation") is not None and np.ndim(kwargs["variation"]) == 2:  # one row per candidate
            kwargs = {**kwargs, "variation": local_block(np.asarray(kwargs["variation"]), procs.num_processes,
                                                         procs.process_id)}
        out = evaluate_fn(local_block(theta, procs.num_processes, procs.process_id), **kwargs)
        leaves, treedef = jax.tree_util.tree_flatten(out)
        payload = _digest(theta) + _pack(leaves)
    except Exception as e:
        ex.fail(e)
        raise
    records = ex.allgather(payload)
    if any(rec[:32] != records[0][:32] for rec in records):
        bad = next(j for j, rec in enumerate(records) if rec[:32] != records[0][:32])
        raise PeerFailed(f"process {bad} was given other candidates than process 0: the processes' searches "
                         f"diverged (different settings, or machines that round differently)")
    blocks = [_unpack(rec[32:], len(leaves)) for rec in records]
    n = theta.shape[0]
    whole = [assemble([b[i] for b in blocks], n) for i in range(len(leaves))]
    out = jax.tree_util.tree_unflatten(treedef, whole)
    return jax.tree_util.tree_map(lambda x: x[0], out) if single else out


def agree(token: str, what: str, exchange_: Exchange | None = None) -> None:
    """Every process must hold the same ``token`` (e.g. a config digest); else ``ValueError``
    naming the first process that differs and ``what`` the token stands for."""
    ex = exchange() if exchange_ is None else exchange_
    if not ex.procs.multi:
        return
    tokens = ex.allgather(token.encode())
    for j, t in enumerate(tokens):
        if t != tokens[0]:
            raise ValueError(f"process {j} differs from process 0 on {what} ({t.decode()!r} vs "
                             f"{tokens[0].decode()!r}): give every process the same flags")


def from_main(value: bytes, exchange_: Exchange | None = None) -> bytes:
    """Process 0's ``value`` in every process (each passes its own; only process 0's is kept)."""
    ex = exchange() if exchange_ is None else exchange_
    if not ex.procs.multi:
        return value
    return ex.allgather(value if ex.procs.is_main else b"")[0]
