"""Runs that survive what machines do to them: a second process on a locked logdir, a full
disk while checkpointing, an unreadable newest checkpoint, SIGINT/SIGTERM, physics faults.

Each case compares against one uninterrupted run (``reference``): whatever happened, the
metrics after recovering equal it (wall time aside)."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from goaljax import interrupt, rundir, train

SMALL = ["--task", "point2d", "--algo", "her", "--num_envs", "8", "--eval_every", "2", "--eval_episodes", "16",
         "--buffer_episodes", "200", "--n_batches", "4", "--hidden", "32", "--checkpoint_every", "1"]
CHUNK = 800  # env steps per chunk of SMALL: 2 iterations x 8 envs x 50 steps
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_cli(args, capsys):
    code = train.main(args)
    return code, capsys.readouterr().err


def rows(d):
    return [{k: v for k, v in json.loads(ln).items() if k != "wall_s"} for ln in open(os.path.join(d, "metrics.jsonl"))]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted SMALL run of 5 chunks: its metrics rows."""
    d = str(tmp_path_factory.mktemp("ref") / "run")
    assert train.main(SMALL + ["--total_env_steps", str(5 * CHUNK), "--logdir", d]) == 0
    return rows(d)


@pytest.mark.timeout(60)
def test_second_process_on_a_locked_logdir_touches_nothing(tmp_path, capsys):
    d = tmp_path / "busy"
    d.mkdir()
    (d / "metrics.jsonl").write_text('{"seed": 0}\n')
    (d / "config.json").write_text("{}")
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    with rundir.RunLock(str(d)):  # the holder: this process, through another file description
        for args in (SMALL + ["--logdir", str(d)], ["--resume", str(d)]):
            code, err = run_cli(args, capsys)
            if "--resume" in args:  # the resume reads config.json before it looks at the lock
                assert code == 2 and len(err.strip().splitlines()) == 1, err
                continue
            assert code == 2 and len(err.strip().splitlines()) == 1, err
            assert f"{d} is in use by another run (PID {os.getpid()}" in err
    after = {p.name: p.read_bytes() for p in d.iterdir() if p.name != rundir.LOCK}
    assert after == {k: v for k, v in before.items()}


@pytest.mark.timeout(60)
def test_lock_is_exclusive_across_processes_and_a_dead_holder_is_reported(tmp_path):
    d = str(tmp_path)
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from goaljax import rundir; "
                               f"l = rundir.RunLock({d!r}).acquire(); print('held', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(rundir.LogdirLocked, match=f"PID {holder.pid}"):
            rundir.RunLock(d).acquire()
    finally:
        holder.kill()  # dies holding it: the kernel drops the flock, the file keeps its PID
        holder.wait()
    lock = rundir.RunLock(d).acquire()
    try:
        assert lock.stale == holder.pid
    finally:
        lock.release()
    with rundir.RunLock(d) as again:  # released cleanly: nothing stale
        assert again.stale is None


def _full_disk(tmp_path, monkeypatch):
    """A logdir whose next checkpoint write fails with ENOSPC: on a small tmpfs filled up,
    where this machine lets us mount one; otherwise orbax's save patched to fail as it does
    on a full disk (a partial folder left behind, then an OS error)."""
    mnt = tmp_path / "tmpfs"
    mnt.mkdir()
    ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mnt)],
                        capture_output=True).returncode == 0 if os.geteuid() == 0 else False

    def fill():
        if ok:
            with open(mnt / "filler", "wb") as f:  # leave ~16 KiB: the next checkpoint cannot fit
                try:
                    while rundir.free_bytes(str(mnt)) > 16 * 1024:
                        f.write(b"\0" * min(1 << 20, max(rundir.free_bytes(str(mnt)) - 16 * 1024, 4096)))
                        f.flush()
                except OSError:
                    pass
            return
        import orbax.checkpoint as ocp

        def failing_save(self, step, *a, **k):
            os.makedirs(os.path.join(str(self.directory), f"{step}{rundir.ORBAX_TMP}-1"), exist_ok=True)
            raise ValueError("RESOURCE_EXHAUSTED: Failed writing: No space left on device [os_error_code='28']")

        monkeypatch.setattr(ocp.CheckpointManager, "save", failing_save)

    def free():
        if ok:
            os.remove(mnt / "filler")
        else:
            monkeypatch.undo()

    def cleanup():
        if ok:
            subprocess.run(["umount", "-l", str(mnt)], capture_output=True)  # lazy: an open file cannot keep it

    return str(mnt / "run"), fill, free, cleanup


@pytest.mark.timeout(600)
def test_checkpoint_into_a_full_disk_keeps_the_last_good_one(tmp_path, capsys, monkeypatch, reference):
    d, fill, free, cleanup = _full_disk(tmp_path, monkeypatch)
    try:
        os.makedirs(d)
        with open(os.path.join(d, rundir.LOCK), "w") as f:
            f.write("999999999\n")  # a lock file left by a holder that died (no flock held)
        code, err = run_cli(SMALL + ["--total_env_steps", str(CHUNK), "--logdir", d], capsys)
        assert code == 0 and "took over the lock" in err and "PID 999999999" in err
        fill()
        code, err = run_cli(["--resume", d, "--total_env_steps", str(3 * CHUNK)], capsys)
        lines = [ln for ln in err.splitlines() if ln.startswith("error")]
        assert code == 1 and len(lines) == 1, err
        # what fails first on a full disk: chunk 2's policy snapshot (best/) or its checkpoint
        assert re.search(r"(checkpoint 2|policy snapshot \S+best/s0-c2) could not be written: no space left on "
                         r"device", lines[0]), lines[0]
        assert "the last good checkpoint is 1" in lines[0] and f"--resume {d}" in lines[0]
        assert "Traceback" not in err and "ERROR:absl" not in err
        assert rundir.checkpoint_folders(d) == [1]
        assert not [n for n in os.listdir(os.path.join(d, "checkpoints")) if rundir.ORBAX_TMP in n]
        free()
        code, err = run_cli(["--resume", d, "--total_env_steps", str(3 * CHUNK)], capsys)
        assert code == 0, err
        assert rows(d) == reference[:3]
    finally:
        cleanup()


@pytest.mark.timeout(600)
def test_unreadable_newest_checkpoint_falls_back_to_an_older_one(tmp_path, capsys, reference):
    d = str(tmp_path / "run")
    assert run_cli(SMALL + ["--total_env_steps", str(3 * CHUNK), "--logdir", d], capsys)[0] == 0
    for root, _, files in os.walk(os.path.join(d, "checkpoints", "3")):
        for f in files:
            p = os.path.join(root, f)
            if os.path.getsize(p) > 0:
                with open(p, "r+b") as fh:
                    fh.truncate(os.path.getsize(p) // 2)
    code, err = run_cli(["--resume", d, "--total_env_steps", str(4 * CHUNK)], capsys)
    assert code == 0, err
    assert "checkpoint 3 is unreadable" in err and "resuming from checkpoint 2, not 3" in err
    assert os.path.isdir(os.path.join(d, rundir.SET_ASIDE, "3"))  # moved, not deleted
    assert rows(d) == reference[:4]
    # --resume_step: back to an older readable one; the newer set aside; an absent one is a clear error
    code, err = run_cli(["--resume", d, "--resume_step", "9"], capsys)
    assert code == 2 and "--resume_step 9: no such checkpoint" in err and "have: 2, 3, 4" in err
    code, err = run_cli(["--resume", d, "--resume_step", "2", "--total_env_steps", str(5 * CHUNK)], capsys)
    assert code == 0 and "resuming from checkpoint 2, not 4" in err, err
    assert rows(d) == reference


@pytest.mark.timeout(600)
def test_sigterm_stops_at_a_chunk_boundary_and_resume_equals_uninterrupted(tmp_path, capsys, reference):
    d = str(tmp_path / "run")
    p = subprocess.Popen([sys.executable, "-m", "goaljax.train", *SMALL, "--total_env_steps", str(100 * CHUNK),
                          "--logdir", d], stderr=subprocess.PIPE, text=True, cwd=ROOT)
    metrics = os.path.join(d, "metrics.jsonl")
    t0 = time.time()
    while not (os.path.exists(metrics) and open(metrics).read().count("\n") >= 1):
        assert p.poll() is None and time.time() - t0 < 300
        time.sleep(0.05)
    p.send_signal(signal.SIGTERM)
    err = p.communicate(timeout=300)[1]
    assert p.returncode == 143, err
    assert "Traceback" not in err and "stopped by SIGTERM at" in err and f"continue with python -m goaljax.train --resume {d}" in err
    done = rundir.latest_checkpoint(d)
    assert 1 <= done < 5 and len(rows(d)) == done  # the last chunk run is checkpointed
    assert open(os.path.join(d, rundir.LOCK)).read() == ""  # released cleanly
    code, err = run_cli(["--resume", d, "--total_env_steps", str(5 * CHUNK)], capsys)
    assert code == 0, err
    assert rows(d) == reference


@pytest.mark.timeout(30)
def test_stop_requests_counts_a_signal_and_restores_the_handlers():
    before = signal.getsignal(signal.SIGTERM)
    with interrupt.StopRequests() as s:
        assert not s.requested
        os.kill(os.getpid(), signal.SIGTERM)
        t0 = time.time()
        while not s.requested and time.time() - t0 < 5:  # the watcher thread sees the wakeup byte
            time.sleep(0.01)
        assert s.signum == signal.SIGTERM and interrupt.exit_code(s.signum) == 143
    assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.timeout(30)
def test_a_stop_pending_from_a_loop_of_runs_is_the_runs_first_signal(monkeypatch):
    """A signal a sweep received while no run had its handler installed (interrupt.PENDING)
    makes the next run stop after its first chunk: requested on entry, and a second
    signal is then the one that ends the process."""
    monkeypatch.setitem(interrupt.PENDING, "signum", signal.SIGINT)
    with interrupt.StopRequests() as s:
        assert s.requested and s.signum == signal.SIGINT and s.count == 1
    monkeypatch.setitem(interrupt.PENDING, "signum", None)
    with interrupt.StopRequests() as s:
        assert not s.requested


@pytest.mark.timeout(600)
def test_forced_simulation_resets_are_counted_and_stop_the_run(tmp_path, capsys, monkeypatch):
    """The first simulation of every physics step gets a huge applied force on its first
    dof: its acceleration blows up, MuJoCo warns (bad qacc) and resets it to qpos0; each
    collected episode of env 0 is hit."""
    import mujoco

    from goaljax.envs.physics import native
    from goaljax.envs.physics.base import bits_to_f64, f64_to_bits

    orig = native.NativeBackend._host_step
    S = mujoco.mjtState
    before = (S.mjSTATE_TIME, S.mjSTATE_QPOS, S.mjSTATE_QVEL, S.mjSTATE_ACT, S.mjSTATE_WARMSTART, S.mjSTATE_CTRL)

    def bad_step(self, row_bits, base_bits, mocap_delta, ctrl):
        rows_ = bits_to_f64(np.asarray(row_bits)).copy()
        flat = rows_.reshape(-1, rows_.shape[-1])
        qfrc = sum(mujoco.mj_stateSize(self.spec.model, int(b)) for b in before)  # where qfrc_applied starts
        flat[0, qfrc] = 1e12
        return orig(self, f64_to_bits(flat.reshape(rows_.shape)), base_bits, mocap_delta, ctrl)

    monkeypatch.setattr(native.NativeBackend, "_host_step", bad_step)
    d = str(tmp_path / "run")
    args = ["--task", "fetch_reach", "--algo", "her", "--num_envs", "4", "--eval_every", "2", "--eval_episodes", "4",
            "--buffer_episodes", "100", "--n_batches", "2", "--hidden", "16", "--logdir", d]
    code, err = run_cli(args + ["--total_env_steps", "800", "--max_physics_fault_rate", "1"], capsys)
    assert code == 0, err
    assert [r["physics_faults"] for r in rows(d)] == [2, 2]  # env 0 of each of the 2 iterations per chunk
    assert err.count("warning: physics faults") == 1 and "2 of the 8 collected episodes (25.0%)" in err
    code, err = run_cli(["--resume", d, "--total_env_steps", "1200", "--max_physics_fault_rate", "0.1"], capsys)
    lines = [ln for ln in err.splitlines() if ln.startswith("error")]
    assert code == 1 and len(lines) == 1 and "above --max_physics_fault_rate 0.1" in lines[0], err
    assert rundir.checkpoint_folders(d) == [1, 2]  # the faulty chunk was not checkpointed


def test_disk_space_warning_names_the_buffer():
    mb = 2**20
    msg = train.disk_space_warning("/runs/x", free=30 * mb, size=8 * mb, buffer=7 * mb, keep=3)
    assert msg.startswith("warning: 30.0 MiB free under /runs/x") and "fewer than --keep_checkpoints 3 + 1" in msg
    assert "up to 8.0 MiB each (the replay buffer is 7.0 MiB of it)" in msg
    assert train.disk_space_warning("/runs/x", free=32 * mb, size=8 * mb, buffer=7 * mb, keep=3) is None
