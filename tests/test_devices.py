"""``--devices N``: seeds sharded over local devices (CPU devices forced by XLA_FLAGS in a
subprocess, since this test session's JAX has one), equal per seed to the one-device run."""

import json
import os
import subprocess
import sys

import pytest

from goaljax import sharding, train
from goaljax.config import ConfigError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = ["--task", "point2d", "--algo", "her", "--num_envs", "8", "--eval_every", "2", "--eval_episodes", "16",
         "--buffer_episodes", "200", "--n_batches", "4", "--hidden", "32", "--num_seeds", "4"]


def forced(n: int, code: str, timeout: int = 400) -> subprocess.CompletedProcess:
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={n}"}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env,
                          timeout=timeout)


def rows(d):
    return [json.loads(ln) for ln in open(os.path.join(d, "metrics.jsonl"))]


@pytest.mark.timeout(60)
def test_bad_device_requests_are_one_line(capsys, tmp_path):
    for args, msg in ((["--devices", "4"], "--devices 4: only 1 local cpu device here; on CPU, XLA_FLAGS="),
                      (["--devices", "two"], "--devices must be a positive integer or all"),
                      (["--devices", "0"], "--devices must be a positive integer or all")):
        assert train.main(SMALL + args + ["--logdir", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, err
    assert not os.path.exists(tmp_path / "x")  # nothing written


def test_device_count_needs_whole_seeds_per_device(monkeypatch):
    import jax

    monkeypatch.setattr(jax, "local_devices", lambda: ["d0", "d1", "d2", "d3"])
    assert sharding.device_count("all", 8) == 4 and sharding.device_count("2", 6) == 2
    with pytest.raises(ConfigError, match="--devices 4 needs --num_seeds divisible by 4, got 6"):
        sharding.device_count("4", 6)


@pytest.mark.timeout(600)
def test_native_callbacks_run_per_shard_without_collectives():
    """Each device's pure_callback gets only its own seeds' simulations, and the compiled
    chunk moves nothing between devices."""
    p = forced(2, """
import collections, jax, numpy as np
from goaljax import sharding
from goaljax.algos import build_trainer
from goaljax.config import Config, DDPGConfig, EnvConfig, RunConfig, validate
from goaljax.envs import make
from goaljax.envs.physics import native
calls = collections.Counter()
orig = native.NativeBackend._host_step
def counted(self, rows, *a):
    calls[np.asarray(rows).shape[:-1]] += 1
    return orig(self, rows, *a)
native.NativeBackend._host_step = counted
cfg = validate(Config(EnvConfig(task="fetch_reach", num_envs=4), DDPGConfig(buffer_episodes=100, n_batches=2, hidden=16),
                      RunConfig(algo="her", eval_every=1, eval_episodes=4, num_seeds=4)))
tr = build_trainer(cfg, make("fetch_reach", "native"))
init, chunk = sharding.seed_parallel(tr.init, 2), sharding.seed_parallel(tr.chunk, 2)
c = init(sharding.place(jax.numpy.stack([jax.random.PRNGKey(s) for s in range(4)]), 2))
hlo = chunk.lower(c).compile().as_text()
print(sum(hlo.count(k) for k in ("all-gather", "all-reduce", "all-to-all", "collective-permute")))
jax.block_until_ready(chunk(c))
print(sorted(calls.items()))
""")
    assert p.returncode == 0, p.stderr[-2000:]
    collectives, calls = p.stdout.strip().splitlines()[-2:]
    assert collectives == "0"
    # 2 devices x (50 collect + 50 eval steps), each call with its 2 seeds x 4 envs
    assert calls == "[((2, 4), 200)]"


@pytest.mark.timeout(60)
def test_process_flags_and_an_unreachable_coordinator_are_one_line(capsys, tmp_path):
    for args, msg in ((["--num_processes", "2"], "--coordinator HOST:PORT and --num_processes P > 1 go together"),
                      (["--coordinator", "127.0.0.1:1"], "go together (got --coordinator 127.0.0.1:1 with one process)"),
                      (["--coordinator", "nohost", "--num_processes", "2"], "--coordinator must be HOST:PORT"),
                      (["--coordinator", "h:1", "--num_processes", "2", "--process_id", "2"],
                       "--process_id must be in [0, 2), got 2")):
        assert train.main(SMALL + args + ["--logdir", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1, err
    # nobody at the coordinator: one line after --coordinator_timeout, not JAX's abort (a stack dump)
    p = subprocess.run([sys.executable, "-m", "goaljax.train", *SMALL, "--coordinator", "127.0.0.1:1",
                        "--num_processes", "2", "--process_id", "1", "--coordinator_timeout", "2",
                        "--logdir", str(tmp_path / "x")], capture_output=True, text=True, cwd=ROOT, timeout=50)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr[-1500:]
    assert "process 1 of 2 could not join the coordinator within 2 s" in p.stderr
    assert not os.path.exists(tmp_path / "x")


@pytest.mark.timeout(900)
def test_sharded_and_multi_process_runs_equal_the_one_device_run(tmp_path, capsys):
    """One process with 4 CPU devices and two processes on 127.0.0.1 with 2 each give the
    same metrics, exactly (each device runs the same program on the same seed); against one
    device holding all 4 seeds they agree to float rounding (XLA compiles the per-seed work
    for another batch). Process 0 alone writes the logs, every process its checkpoint
    shards, and one process with 2 devices resumes their checkpoint."""
    import socket

    one, four, two = str(tmp_path / "one"), str(tmp_path / "four"), str(tmp_path / "two")
    assert train.main(SMALL + ["--total_env_steps", "2400", "--logdir", one]) == 0
    capsys.readouterr()
    flags = SMALL + ["--devices", "all", "--total_env_steps", "1600"]
    p = forced(4, f"import sys; from goaljax import train; sys.exit(train.main({flags + ['--logdir', four]!r}))")
    assert p.returncode == 0 and "sharded over 4 cpu devices (1 per device)" in p.stderr, p.stderr[-2000:]
    with socket.socket() as s_:
        s_.bind(("127.0.0.1", 0))
        port = s_.getsockname()[1]
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    procs = [subprocess.Popen([sys.executable, "-m", "goaljax.train", *flags, "--coordinator", f"127.0.0.1:{port}",
                               "--num_processes", "2", "--process_id", str(i), "--logdir", two],
                              stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env) for i in (0, 1)]
    errs = [p.communicate(timeout=600)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errs[0][-1500:] + errs[1][-1500:]
    assert "sharded over 4 cpu devices of 2 processes (1 per device)" in errs[0] and "run " not in errs[1]
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]
    assert strip(rows(two)) == strip(rows(four)) and len(rows(two)) == 8
    # their checkpoint (each process wrote its shards), resumed by one process with 2 devices
    p = forced(2, "import sys; from goaljax import train; "
                  f"sys.exit(train.main(['--resume', {two!r}, '--devices', '2', '--total_env_steps', '2400']))")
    assert p.returncode == 0 and "(2 per device)" in p.stderr, p.stderr[-2000:]
    a, b = rows(one), rows(two)
    assert [(r["seed"], r["env_steps"]) for r in a] == [(r["seed"], r["env_steps"]) for r in b] and len(a) == 12
    for ra, rb in zip(a, b):  # the same function per seed; XLA's float rounding may differ in the last bits
        assert ra["success_rate"] == rb["success_rate"]
        for k in ("critic_loss", "actor_loss", "train_success"):
            assert rb[k] == pytest.approx(ra[k], rel=1e-5, abs=1e-7), (ra["seed"], ra["chunk"], k)
    assert len({r["critic_loss"] for r in b}) == 12  # seeds distinct: not one seed copied to every device
