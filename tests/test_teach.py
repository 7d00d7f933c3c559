"""A person as the demonstrator: the page's server, demo files, and the whole loop in a
real (headless) browser."""

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from goaljax import demofile
from goaljax.config import ConfigError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def point2d_scene():
    from goaljax.teach import Scene

    return Scene("point2d")


def request(url, body=None):
    """(status, JSON) of a GET, or of a POST of ``body`` (bytes or JSON-able)."""
    data = None if body is None else (body if isinstance(body, bytes) else json.dumps(body).encode())
    req = urllib.request.Request(url, data=data, method="GET" if body is None else "POST")
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


@pytest.fixture
def served(point2d_scene):
    """A server with one point2d query waiting (goal (0.1, -0.2), from the centre)."""
    from goaljax.teach import Broker, Server

    b = Broker(point2d_scene, budget=3)
    q = b.raise_query(seed=0, chunk=1, iteration=1, env_steps=400, goal=np.array([0.1, -0.2], np.float32),
                      physics=np.zeros(2, np.float32), c=None, threshold=None)
    srv = Server(b).start()
    base = f"http://127.0.0.1:{srv.port}"
    yield b, q, srv, base
    srv.stop()


@pytest.mark.timeout(120)
def test_wrong_token_is_refused(served):
    b, q, srv, base = served
    for path in ("/", "/state", "/frame.png"):
        assert request(f"{base}{path}?token=nope")[0] == 403
        assert request(f"{base}{path}")[0] == 403
    code, _ = request(f"{base}/act?token=wrong", {"query": q.id, "action": [1, 0]})
    assert code == 403 and q.u == []
    code, st = request(f"{base}/state?token={srv.token}")
    assert code == 200 and st["query"]["id"] == q.id


@pytest.mark.timeout(60)
def test_bound_to_loopback_only(served):
    _, _, srv, _ = served
    assert srv.httpd.server_address[0] == "127.0.0.1"
    try:  # this machine's address on its default route, if it has one
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect(("10.255.255.255", 1))
        addr = s.getsockname()[0]
        s.close()
    except OSError:
        addr = None
    if addr is None or addr.startswith("127."):
        pytest.skip("no non-loopback address on this machine")
    with pytest.raises(OSError):
        socket.create_connection((addr, srv.port), timeout=5).close()


@pytest.mark.timeout(120)
def test_malformed_requests_store_nothing(served):
    b, q, srv, base = served
    act = f"{base}/act?token={srv.token}"
    for bad in ({"query": q.id, "action": [2.0, 0.0]}, {"query": q.id, "action": [0.5]},
                {"query": q.id, "action": ["x", 0]}, {"query": q.id, "action": [True, 0]},
                {"query": q.id}, {"action": [0, 1]}, [1, 2]):
        code, out = request(act, bad)
        assert code == 400 and "error" in out, bad
    assert request(act, b"{not json")[0] == 400
    assert request(act, {"query": 999, "action": [0, 1]})[0] == 409  # no such query waiting
    code, out = request(f"{base}/submit?token={srv.token}", {"query": q.id})  # nothing driven yet
    assert code == 400 and "no step" in out["error"]
    assert q.u == [] and b.take_answers() == [] and b.current() is q


@pytest.mark.timeout(120)
def test_driven_demo_is_padded_and_answers_once(served):
    b, q, srv, base = served
    tok = srv.token
    for a in ([1, 0], [1, 0], [0, -1], [0, -1], [0, -1], [0, -1]):  # to (0.1, -0.2)
        code, st = request(f"{base}/act?token={tok}", {"query": q.id, "action": a})
        assert code == 200
    assert st["query"]["steps"] == 6 and st["query"]["success"]
    code, png = None, urllib.request.urlopen(f"{base}/frame.png?token={tok}").read()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    code, out = request(f"{base}/submit?token={tok}", {"query": q.id})
    assert code == 200 and out["success"]
    assert request(f"{base}/submit?token={tok}", {"query": q.id})[0] == 409  # answered already
    (got, ep, who, _), = b.take_answers()
    H = b.H
    assert got is q and who == "person" and q.driven == 6
    assert ep["u"].shape == (H, 2) and ep["obs"].shape == (H + 1, 2)
    np.testing.assert_allclose(ep["u"][6:], 0.0)  # padded with zero actions
    np.testing.assert_allclose(ep["obs"][-1], [0.1, -0.2], atol=1e-6)
    assert ep["ok"] == 1.0


def test_demo_file_round_trip_and_refusals(tmp_path, point2d_scene):
    env = point2d_scene.env
    H, n = env.episode_length, 3
    rng = np.random.default_rng(0)
    arr = {"obs": rng.uniform(-1, 1, (n, H + 1, 2)), "ag": rng.uniform(-1, 1, (n, H + 1, 2)),
           "g": rng.uniform(-1, 1, (n, 2)), "u": rng.uniform(-1, 1, (n, H, 2)), "ok": np.array([1.0, 0.0, 1.0])}
    path = str(tmp_path / "d.npz")
    demofile.save(path, arr, {"task": "point2d", "by": "test"})
    got, meta = demofile.load(path, env)
    assert meta["by"] == "test"
    for k in demofile.FIELDS:
        np.testing.assert_allclose(got[k], arr[k], rtol=1e-6)
    bad = dict(arr, u=arr["u"][:, :-1])
    demofile.save(str(tmp_path / "short.npz"), bad, {"task": "point2d"})
    with pytest.raises(demofile.DemoFileError, match="u has shape"):
        demofile.load(str(tmp_path / "short.npz"), env)
    demofile.save(str(tmp_path / "other.npz"), arr, {"task": "fetch_reach"})
    with pytest.raises(demofile.DemoFileError, match="fetch_reach"):
        demofile.load(str(tmp_path / "other.npz"), env)
    demofile.save(str(tmp_path / "nan.npz"), dict(arr, obs=arr["obs"] * np.nan), {"task": "point2d"})
    with pytest.raises(demofile.DemoFileError, match="non-finite"):
        demofile.load(str(tmp_path / "nan.npz"), env)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(demofile.DemoFileError, match="not a readable"):
        demofile.load(str(tmp_path / "junk.npz"), env)
    from goaljax.train import resolve

    with pytest.raises(ConfigError, match="holds 3 demos"):
        resolve(["--task", "point2d", "--algo", "ddpg_demo", "--demos", path, "--num_demos", "5"])
    with pytest.raises(ConfigError, match="no such file"):
        resolve(["--task", "point2d", "--algo", "ddpg_demo", "--demos", str(tmp_path / "none.npz")])
    with pytest.raises(ConfigError, match="u has shape"):
        resolve(["--task", "point2d", "--algo", "ddpg_demo", "--demos", str(tmp_path / "short.npz")])
    with pytest.raises(ConfigError, match="not --algo her"):
        resolve(["--task", "point2d", "--algo", "her", "--demos", path])
    assert resolve(["--task", "point2d", "--algo", "ddpg_demo", "--demos", path]).goal.num_demos == 3


def run_cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "goaljax.teach", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.timeout(300)
def test_teach_bad_input_one_line(tmp_path):
    for args, msg in ((["--task", "hand_block"], "a person can drive"),
                      (["--task", "point2d", "--unanswered", "maybe"], "unknown --unanswered"),
                      (["--task", "point2d", "--algo", "her"], "trains GoAL"),
                      (["record", "--task", "point2d", "--by", "robot"], "unknown --by")):
        r = run_cli(*args, "--logdir", str(tmp_path / "x")) if args[0] != "record" else run_cli(*args)
        assert r.returncode == 2 and msg in r.stderr, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    out = tmp_path / "exists.npz"
    out.write_bytes(b"keep")
    r = run_cli("record", "--task", "point2d", "--out", str(out))
    assert r.returncode == 2 and "nothing is overwritten" in r.stderr and out.read_bytes() == b"keep"


@pytest.mark.timeout(600)
def test_record_by_expert_feeds_ddpg_demo(tmp_path):
    """record --by expert writes a file that --algo ddpg_demo --demos trains from."""
    out = str(tmp_path / "demos.npz")
    r = run_cli("record", "--task", "point2d", "--goals", "4", "--by", "expert", "--out", out)
    assert r.returncode == 0, r.stderr
    env = __import__("goaljax.envs", fromlist=["make"]).make("point2d")
    arr, meta = demofile.load(out, env)
    assert arr["ok"].shape == (4,) and meta["by"] == "expert" and arr["ok"].mean() >= 0.75
    d = str(tmp_path / "run")
    t = subprocess.run([sys.executable, "-m", "goaljax.train", "--task", "point2d", "--algo", "ddpg_demo", "--demos",
                        out, "--total_env_steps", "400", "--eval_every", "1", "--eval_episodes", "4",
                        "--logdir", d], cwd=ROOT, capture_output=True, text=True, timeout=500)
    assert t.returncode == 0, t.stderr
    assert json.load(open(os.path.join(d, "config.json")))["goal"]["num_demos"] == 4
    # GoAL starts Omega with the file's demos (its queries still go to the expert)
    from goaljax import train
    from goaljax.algos import build_trainer

    cfg = train.resolve(["--task", "point2d", "--algo", "goal", "--expert", "scripted", "--demos", out,
                         "--query_budget", "2"])
    tr = build_trainer(cfg, env)
    c = __import__("jax").jit(tr.init)(__import__("jax").random.PRNGKey(0))
    assert int(c.omega.size) == 4 and c.omega.ok.shape == (6,) and int(c.owed) > 0
    np.testing.assert_allclose(np.asarray(c.omega.data.u[:4]), arr["u"])


@pytest.mark.timeout(600)
@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium (.ci/run installs Debian's chromium)")
def test_browser_answers_and_declines_queries(tmp_path):
    """The whole loop in headless Chromium: a scripted key sequence solves a point2d query,
    Enter submits it (the demo reaches Ω, the budget is charged once), Esc declines the
    next (the budget gets it back), and training goes on."""
    playwright = pytest.importorskip("playwright.sync_api")
    d = str(tmp_path / "run")
    p = subprocess.Popen([sys.executable, "-m", "goaljax.teach", "--task", "point2d", "--eval_every", "1",
                          "--eval_episodes", "10", "--query_budget", "3", "--total_env_steps", "40000",
                          "--answer_timeout", "500", "--logdir", d],
                         cwd=ROOT, stderr=subprocess.PIPE, text=True)
    lines = []
    try:
        url = None
        while url is None:
            ln = p.stderr.readline()
            assert ln, "teach ended before serving: " + "".join(lines)
            lines.append(ln)
            m = re.search(r"(http://127\.0\.0\.1:\d+/\?token=\S+)", ln)
            url = m.group(1) if m else None
        threading.Thread(target=lambda: lines.extend(p.stderr), daemon=True).start()
        state_url = url.replace("/?token=", "/state?token=")

        def wait_for(pred, what, limit=300):
            t0 = time.time()
            while time.time() - t0 < limit:
                st = request(state_url)[1]
                if pred(st):
                    return st
                time.sleep(0.2)
            raise AssertionError(f"timed out waiting for {what}: {st}; " + "".join(lines[-5:]))

        with playwright.sync_playwright() as pw:
            br = pw.chromium.launch(executable_path=CHROMIUM, args=[
                "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                "--disable-sync", "--no-first-run"])
            page = br.new_page()
            page.goto(url)
            st = wait_for(lambda s: s.get("query"), "a query")
            q = st["query"]
            gx, gy = q["goal"]
            nx, ny = round(gx / 0.05), round(gy / 0.05)
            page.wait_for_function(f"document.body.dataset.query == '{q['id']}'")
            keys = ["ArrowRight" if nx > 0 else "ArrowLeft"] * abs(nx) + ["ArrowUp" if ny > 0 else "ArrowDown"] * abs(ny)
            for k in keys:
                page.keyboard.press(k)
            page.wait_for_function(f"document.body.dataset.steps == '{len(keys)}'", timeout=60_000)
            assert request(state_url)[1]["query"]["success"]
            page.keyboard.press("Enter")
            page.wait_for_function("document.body.dataset.answered == '1'", timeout=60_000)
            st = wait_for(lambda s: s.get("query") and s["query"]["id"] != q["id"], "a second query")
            page.wait_for_function(f"document.body.dataset.query == '{st['query']['id']}'")
            page.keyboard.press("Escape")
            page.wait_for_function("document.body.dataset.declined == '1'", timeout=60_000)
            page.screenshot(path=str(tmp_path / "page.png"))
            br.close()
        # applied at the next chunk boundary: the demo in Ω, the budget charged once for it
        st = wait_for(lambda s: s.get("omega_size") == [1] and s["answered"] == 1 and s["declined"] == 1,
                      "the answers applied")
        steps = st["env_steps"]
        used = 3 - st["budget_left"][0]
        assert used == 1 + st["pending"][0], st  # the answered one; the declined one given back
        wait_for(lambda s: s["env_steps"] > steps, "training to go on")
    finally:
        p.send_signal(signal.SIGINT)
        p.wait(timeout=120)
    rows = [json.loads(x) for x in open(os.path.join(d, "queries.jsonl"))]
    assert [r["answered_by"] for r in rows[:2]] == ["person", None] and rows[1]["declined"]
    assert rows[0]["demo_success"] and rows[0]["steps_driven"] == len(keys)


@pytest.mark.timeout(600)
def test_unanswered_queries_go_to_the_expert_and_training_goes_on(tmp_path):
    """Nobody at the page: each query times out and, with --unanswered expert, the expert
    demonstrates it from the same initial state; the demos reach Ω and the run finishes."""
    d = str(tmp_path / "run")
    r = run_cli("--task", "point2d", "--expert", "scripted", "--eval_every", "1", "--eval_episodes", "10",
                "--query_budget", "3", "--total_env_steps", "2400", "--answer_timeout", "0.001",
                "--unanswered", "expert", "--logdir", d, timeout=500)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(x) for x in open(os.path.join(d, "queries.jsonl"))]
    assert rows and all(x["answered_by"] == "expert" and not x["declined"] for x in rows)
    assert all(x["demo_success"] for x in rows)  # the scripted point2d expert reaches every goal
    assert all(x["chunk"] >= x["raised_in_chunk"] for x in rows)  # applied at that boundary or a later one
    assert "by the expert" in r.stderr and f"{len(rows)} by the expert" in r.stderr
    last = [json.loads(x) for x in open(os.path.join(d, "metrics.jsonl"))][-1]
    assert last["env_steps"] == 2400 and last["queries_used"] <= 3
