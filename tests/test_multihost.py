"""Multi-process runs (issue 15, item 7): shares, the exact gather, the flags and environment,
and ``snakejax train`` over 2 local processes bit-identical to one.  Nothing waits on the clock:
the subprocess tests wait on process exits (a generous timeout is only a safety net)."""

import json
import os
import pathlib
import socket
import subprocess
import sys
import threading

import numpy as np
import pytest

from snakejax.cli import main
from snakejax.engine import distributed as dist
from snakejax.engine.distributed import SINGLE, Exchange, PeerFailed, Processes

ROOT = pathlib.Path(__file__).resolve().parents[1]
ENV = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
for _k in [k for k in ENV if k.startswith(("SLURM_", "OMPI_", "JAX_COORDINATOR", "JAX_NUM_PROC", "JAX_PROCESS"))]:
    del ENV[_k]
SAFETY_S = 1800


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- shares -------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 5, 7, 8, 105])
@pytest.mark.parametrize("P", [1, 2, 3, 4])
def test_shares_cover_the_batch_once_and_pad_to_one_size(n, P):
    x = np.arange(n * 2, dtype=np.float64).reshape(n, 2) + 0.1
    spans = [dist.share(n, P, i) for i in range(P)]
    size = spans[0][2]
    assert size == -(-n // P) and all(s[2] == size for s in spans)
    assert [r for a, b, _ in spans for r in range(a, b)] == list(range(n))  # contiguous, in order, once
    blocks = [dist.local_block(x, P, i) for i in range(P)]
    assert all(b.shape == (size, 2) for b in blocks)  # static shape in every process
    for (a, b, _), blk in zip(spans, blocks, strict=True):
        real = x[a:b] if b > a else x[-1:]
        assert np.array_equal(blk[: len(real)], real) and (blk[len(real):] == real[-1]).all()
    assert np.array_equal(dist.assemble(blocks, n), x)


def test_share_rejects_bad_arguments():
    for args in [(0, 1, 0), (3, 0, 0), (3, 2, 2), (3, 2, -1)]:
        with pytest.raises(ValueError):
            dist.share(*args)


def _fake_eval(theta, **kw):
    """A stand-in for evaluate: float64, float32 and bool leaves, one (B, 3)."""
    theta = np.asarray(theta, np.float64)
    s = np.sin(theta).sum(1) * np.pi
    return {"score": s, "f32": s.astype(np.float32), "valid": s > 0, "wide": np.stack([s, -s, s * s], 1)}


def test_fake_one_process_goes_through_share_pad_gather():
    """One process, the whole share/pad/gather path: the engine's bits unchanged."""
    from snakejax import lee2009
    from snakejax.engine.evaluate import evaluate

    theta = np.tile(np.asarray(lee2009(), np.float64), (3, 1))
    theta[1, 0] *= 1.01
    kw = dict(n_steps=40)
    direct = evaluate(theta, **kw)
    shared = dist.shared_evaluate(theta, exchange_=Exchange(SINGLE), **kw)
    for k in ("score", "speed", "valid", "blew_up"):
        assert np.asarray(getattr(shared, k)).tobytes() == np.asarray(getattr(direct, k)).tobytes(), k
    one = dist.shared_evaluate(theta[0], exchange_=Exchange(SINGLE), **kw)
    assert np.asarray(one.score).shape == () and float(one.score) == float(direct.score[0])
    # One process, no exchange given: it is evaluate itself.
    assert dist.shared_evaluate(theta, **kw).score.tobytes() == np.asarray(direct.score).tobytes()


class FakeKV:
    """The key-value client's three calls, in memory, shared by threads standing for processes."""

    def __init__(self):
        self.store, self.cv, self.most = {}, threading.Condition(), 0

    def key_value_set_bytes(self, key, value):
        with self.cv:
            assert key not in self.store, key
            self.store[key] = bytes(value)
            self.most = max(self.most, len(self.store))
            self.cv.notify_all()

    def blocking_key_value_get_bytes(self, key, timeout_ms):
        with self.cv:
            assert self.cv.wait_for(lambda: key in self.store, 30), f"nobody wrote {key}"
            return self.store[key]

    def key_value_delete(self, key):
        with self.cv:
            del self.store[key]


def _run_processes(P, body):
    """``body(exchange)`` in P threads standing for P processes; their results or exceptions."""
    kv, results = FakeKV(), [None] * P

    def go(i):
        try:
            results[i] = body(Exchange(Processes(P, i, "127.0.0.1:1", "test"), kv))
        except Exception as e:  # noqa: BLE001 - the test looks at it
            results[i] = e

    threads = [threading.Thread(target=go, args=(i,)) for i in range(P)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    return results, kv


@pytest.mark.parametrize("P", [2, 3])
@pytest.mark.parametrize("n", [2, 7])
def test_fake_processes_gather_every_share_exactly(P, n):
    theta = np.random.default_rng(0).standard_normal((n, 4))
    want = _fake_eval(theta)

    def body(ex):
        outs = [dist.shared_evaluate(theta, evaluate_fn=_fake_eval, exchange_=ex) for _ in range(4)]
        dist.agree("same", "a token", ex)
        return outs, dist.from_main(f"main says {ex.procs.process_id}".encode(), ex)

    results, kv = _run_processes(P, body)
    for outs, said in results:
        assert said == b"main says 0"
        for out in outs:
            for k, v in want.items():
                assert out[k].dtype == v.dtype and out[k].tobytes() == v.tobytes(), k
    assert kv.most <= 2 * P  # a process deletes its key of the round before
    single, _ = _run_processes(P, lambda ex: dist.shared_evaluate(theta[0], evaluate_fn=_fake_eval, exchange_=ex))
    assert all(r["score"].shape == () and r["score"] == want["score"][0] for r in single)


def test_fake_processes_share_one_error():
    theta = np.ones((4, 2))

    def body(ex):
        def ev(t, **kw):
            if ex.procs.process_id == 1:
                raise ValueError("share 1 blew up")
            return _fake_eval(t)

        return dist.shared_evaluate(theta, evaluate_fn=ev, exchange_=ex)

    (e0, e1), _ = _run_processes(2, body)
    assert isinstance(e1, ValueError) and str(e1) == "share 1 blew up"
    assert isinstance(e0, PeerFailed) and str(e0) == "process 1 of 2 stopped: share 1 blew up"


def test_fake_processes_detect_diverged_searches_and_settings():
    def body(ex):
        theta = np.ones((4, 2)) * (1 + ex.procs.process_id)  # each process holds another population
        return dist.shared_evaluate(theta, evaluate_fn=_fake_eval, exchange_=ex)

    results, _ = _run_processes(2, body)
    assert all(isinstance(r, PeerFailed) and "diverged" in str(r) for r in results)
    results, _ = _run_processes(2, lambda ex: dist.agree(f"digest{ex.procs.process_id}", "the settings", ex))
    assert all(isinstance(r, ValueError) and "process 1 differs from process 0 on the settings" in str(r)
               for r in results)


# -- which processes ----------------------------------------------------------------------


def test_resolve_from_flags_environment_and_slurm():
    assert dist.resolve(environ={}) is SINGLE
    assert dist.resolve(num_processes=1, environ={}) is SINGLE
    p = dist.resolve("10.0.0.1:4321", 4, 3, environ={})
    assert (p.coordinator, p.num_processes, p.process_id, p.is_main, p.multi) == ("10.0.0.1:4321", 4, 3, False, True)
    env = {"JAX_COORDINATOR_ADDRESS": "h0:99", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "1"}
    p = dist.resolve(environ=env)
    assert (p.coordinator, p.num_processes, p.process_id) == ("h0:99", 2, 1)
    assert dist.resolve(process_id=0, environ=env).process_id == 0  # a flag beats the environment
    slurm = {"SLURM_JOB_ID": "4097", "SLURM_STEP_NODELIST": "node[007-009],gpu1", "SLURM_NTASKS": "3",
             "SLURM_PROCID": "2", "SLURM_LOCALID": "0"}
    p = dist.resolve(environ=slurm)
    assert (p.coordinator, p.num_processes, p.process_id) == (f"node007:{4097 % 4096 + 61440}", 3, 2)
    assert dist.resolve(environ={**slurm, "JAX_COORDINATOR_PORT": "5000"}).coordinator == "node007:5000"
    assert dist.resolve(environ={**slurm, "SLURM_NTASKS": "1", "SLURM_PROCID": "0"}) is SINGLE
    assert dist.resolve(num_processes=1, environ=slurm) is SINGLE  # --num-processes 1: run alone
    ompi = {"OMPI_COMM_WORLD_SIZE": "2", "OMPI_COMM_WORLD_RANK": "1",
            "OMPI_MCA_orte_hnp_uri": "1531576320.0;tcp://10.96.0.1,10.148.0.1:34911"}
    p = dist.resolve(environ=ompi)
    assert (p.coordinator.split(":")[0], p.num_processes, p.process_id) == ("10.96.0.1", 2, 1)


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(num_processes=2), "--num-processes 2 needs --coordinator HOST:PORT"),
        (dict(num_processes=2, coordinator="h:1"), "--num-processes 2 needs --process-id I"),
        (dict(num_processes=2, coordinator="h:1", process_id=2), "--process-id 2 is out of range for 2 processes"),
        (dict(num_processes=2, coordinator="h:1", process_id=-1), "--process-id must be >= 0, got -1"),
        (dict(num_processes=0), "--num-processes must be >= 1, got 0"),
        (dict(process_id=1), "--process-id needs --num-processes N"),
        (dict(coordinator="h:1"), "--coordinator needs --num-processes N"),
        (dict(num_processes=2, coordinator="h", process_id=0), "--coordinator 'h' must be HOST:PORT"),
        (dict(num_processes=2, coordinator="h:99999", process_id=0), "--coordinator 'h:99999' must be HOST:PORT"),
    ],
)
def test_resolve_errors_name_the_flag(kw, message):
    with pytest.raises(ValueError) as e:
        dist.resolve(environ={}, **kw)
    assert message in str(e.value)


def test_resolve_errors_name_the_variable():
    with pytest.raises(ValueError, match="JAX_NUM_PROCESSES='two' must be an integer"):
        dist.resolve(environ={"JAX_NUM_PROCESSES": "two"})
    with pytest.raises(ValueError, match="JAX_PROCESS_ID 3 is out of range for 2 processes"):
        dist.resolve(environ={"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "3"})


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--num-processes", "2"], "--num-processes 2 needs --coordinator HOST:PORT"),
        (["--num-processes", "2", "--coordinator", "127.0.0.1:1", "--process-id", "5"],
         "--process-id 5 is out of range for 2 processes"),
        (["--process-id", "1"], "--process-id needs --num-processes N"),
    ],
)
@pytest.mark.parametrize("command", [["train", "--out", "never"], ["evaluate", "lee2009"]])
def test_cli_bad_process_flags_are_one_line(tmp_path, capsys, monkeypatch, command, flags, message):
    monkeypatch.chdir(tmp_path)
    assert main([*command, *flags]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"snakejax {command[0]}: error: ") and message in err, err
    assert not (tmp_path / "never").exists()


# -- real processes -----------------------------------------------------------------------

_KV_SCRIPT = """
import json, sys
import numpy as np
from snakejax.engine import distributed as dist
procs = dist.initialize(dist.resolve(sys.argv[1], 2, int(sys.argv[2])))
theta = np.random.default_rng(0).standard_normal((5, 3))
def ev(t, **kw):
    t = np.asarray(t, np.float64)
    return {"score": np.sin(t).sum(1) * np.pi, "valid": t[:, 0] > 0}
out = dist.shared_evaluate(theta, evaluate_fn=ev)
want = ev(theta)
same = all(out[k].dtype == want[k].dtype and out[k].tobytes() == want[k].tobytes() for k in want)
dist.agree("token", "a token")
main_says = dist.from_main(b"from %d" % procs.process_id).decode()
import jax
print(json.dumps(dict(same=same, main_says=main_says, local=len(jax.local_devices()), devices=len(jax.devices()))))
dist.shutdown()
"""


def _spawn(cmd, cwd):
    return subprocess.Popen(cmd, cwd=cwd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_all(procs):
    outs = []
    for p in procs:
        try:
            out, err = p.communicate(timeout=SAFETY_S)
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise
        outs.append((p.returncode, out, err))
    return outs


def _explain(outs) -> str:
    return "\n".join(f"--- process {i} rc {rc}\nstdout:\n{o}\nstderr:\n{e}" for i, (rc, o, e) in enumerate(outs))


def test_two_local_processes_gather_through_the_coordinator(tmp_path):
    """The jax.distributed key-value store between 2 real processes (no engine: fast)."""
    addr = f"127.0.0.1:{_free_port()}"
    outs = _wait_all([_spawn([sys.executable, "-c", _KV_SCRIPT, addr, str(i)], tmp_path) for i in range(2)])
    assert all(rc == 0 for rc, _, _ in outs), _explain(outs)
    for _, out, _ in outs:
        res = json.loads(out.strip().splitlines()[-1])
        assert res == dict(same=True, main_says="from 0", local=1, devices=2), _explain(outs)


TRAIN = ["--population", "8", "--iterations", "2", "--march-time", "0.4", "--max-pause", "0.2", "--cycles", "1",
         "--no-figures", "--json", "--seed", "3", "--body", "permeable"]


def _numbers(path):
    return json.loads(pathlib.Path(path).read_text(), parse_float=str, parse_int=str)  # compare the digits


def _history_scores(run):
    rows = (pathlib.Path(run) / "history.csv").read_text().strip().splitlines()
    header = rows[0].split(",")
    return [[v for h, v in zip(header, r.split(","), strict=True) if h != "wall_time"] for r in rows[1:]]


@pytest.mark.slow  # ~35 s on 2 busy cores: three processes compile the engine
def test_train_on_two_processes_equals_one(tmp_path):
    """2 processes, each in its own folder as if on its own machine (no shared filesystem), and
    one process alone: the same best controller and history, digit for digit; process 1 prints
    and writes nothing (its folder stays empty)."""
    addr = f"127.0.0.1:{_free_port()}"
    train = [sys.executable, "-m", "snakejax", "train", *TRAIN]
    homes = [tmp_path / "p0", tmp_path / "p1", tmp_path / "alone"]
    for h in homes:
        h.mkdir()
    procs = [_spawn([*train, "--out", "run", "--coordinator", addr, "--num-processes", "2", "--process-id", str(i)],
                    homes[i]) for i in range(2)]
    procs.append(_spawn([*train, "--out", "run"], homes[2]))
    outs = _wait_all(procs)
    assert all(rc == 0 for rc, _, _ in outs), _explain(outs)
    multi, single = homes[0] / "run", homes[2] / "run"
    assert _numbers(multi / "best_controller.json") == _numbers(single / "best_controller.json")
    assert _history_scores(multi) == _history_scores(single)
    assert len(_history_scores(multi)) == 2
    s_multi, s_single = (json.loads(outs[i][1]) for i in (0, 2))
    for k in ("best_speed", "evaluations", "sim_steps", "iterations", "run_dir", "artifacts"):
        assert s_multi[k] == s_single[k], k
    assert sorted(p.name for p in multi.iterdir()) == sorted(p.name for p in single.iterdir())
    assert outs[1][1] == "" and list(homes[1].iterdir()) == [], _explain(outs)


@pytest.mark.slow  # ~35 s: three processes score the 15-s horizon
def test_evaluate_on_two_processes_prints_once_and_equals_one(tmp_path):
    addr = f"127.0.0.1:{_free_port()}"
    ev = [sys.executable, "-m", "snakejax", "evaluate", "lee2009", "--nudges", "5", "--json"]
    procs = [_spawn([*ev, "--coordinator", addr, "--num-processes", "2", "--process-id", str(i)], tmp_path)
             for i in range(2)]
    outs = _wait_all([*procs, _spawn(ev, tmp_path)])
    assert all(rc == 0 for rc, _, _ in outs), _explain(outs)
    assert outs[0][1] == outs[2][1] and json.loads(outs[0][1])["nudged"]["count"] == 5
    assert outs[1][1] == ""
