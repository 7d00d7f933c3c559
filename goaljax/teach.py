"""``python -m goaljax.teach``: a person answers GoAL's queries from a browser.

    python -m goaljax.teach --task fetch_reach [train flags]     # train GoAL, a person demonstrates
    python -m goaljax.teach record --task fetch_push --goals 20   # record demos toward sampled goals

Both serve a page on 127.0.0.1 only, at a URL with a random token (printed at start);
a request without the token gets 403. The page shows the queried episode's scene
(MuJoCo's offscreen renderer for the Fetch tasks, the goal a red sphere; a drawing for
point2d) and the person drives it with the env's own action space, one env step per key:
arrows move (Fetch: in the table's plane, W/S up and down, Space opens or closes the
gripper), Enter submits, Esc declines. A submitted demo is padded to H steps with zero
actions and goes into Ω exactly as an expert's would.

How a query crosses the jitted scan (``GoalTrainer(host_queries=True)``):

* inside the graph, a query that triggers does not run the expert: its initial physics
  state and goal leave in the chunk's metrics, and its place in the budget is reserved
  (``pending``), so the pace of the query rule counts it as made;
* at each chunk boundary the host queues the new queries for the page and applies the
  answers that arrived since (``GoalTrainer.answer``: the demo enters Ω, the imitator owes
  its epochs; ``decline``: the reserved query goes back to the budget), before the chunk's
  checkpoint is written; training goes straight on, whether or not anyone answers;
* the other seeds of a run go on training; their queries wait in the same queue, oldest
  first;
* a query unanswered after ``--answer_timeout`` seconds is answered by the expert
  (``--unanswered expert``) or given back to the budget (``--unanswered none``); queries
  still pending when a run stops are given back when it resumes.

Every answered or declined query is a line of the run's ``queries.jsonl`` (who answered,
the seconds it took, whether the demo reached its goal).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: a headless GL context

import dataclasses
import io
import json
import secrets
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, HTTPServer
from typing import Optional
from urllib.parse import parse_qs, urlparse

from goaljax.hostq import HostAnswers, Query, jax_host, new_queries

TASKS = ("point2d", "fetch_reach", "fetch_push", "fetch_pick_place", "fetch_slide")
UNANSWERED = ("none", "expert")


class TeachError(RuntimeError):
    pass


# ----- teach's own settings (the train flags are goaljax.train's) ----------------------------
def _f(default, help_):
    return dataclasses.field(default=default, metadata={"help": help_})


@dataclass(frozen=True)
class TeachConfig:
    port: int = _f(0, "port on 127.0.0.1 (0: any free port)")
    answer_timeout: float = _f(300.0, "seconds a query waits for a person before --unanswered decides")
    unanswered: str = _f("none", "a query nobody answered in time: none (given back to the budget) or expert "
                                 "(the task's expert demonstrates it)")
    frame_width: int = _f(480, "rendered frame width in pixels (Fetch tasks)")
    frame_height: int = _f(360, "rendered frame height in pixels (Fetch tasks)")


@dataclass(frozen=True)
class RecordConfig:
    task: str = _f("point2d", f"task to demonstrate: {', '.join(TASKS)}")
    goals: int = _f(10, "episodes toward sampled goals to record")
    out: str = _f("demos.npz", "demo file to write (rewritten after each demo; an existing one is not overwritten)")
    seed: int = _f(0, "seed of the sampled goals")
    by: str = _f("person", "who demonstrates: person (in the browser) or expert (the task's expert, no browser)")
    port: int = _f(0, "port on 127.0.0.1 (0: any free port)")
    frame_width: int = _f(480, "rendered frame width in pixels (Fetch tasks)")
    frame_height: int = _f(360, "rendered frame height in pixels (Fetch tasks)")


# ----- one episode a person drives ---------------------------------------------------------
class Scene:
    """The env a person drives (one instance, its own backend: never the trainer's
    simulations) and how its states are drawn."""

    def __init__(self, task: str, physics: str = "auto", model=None, width: int = 480, height: int = 360):
        import jax

        from goaljax.envs import make

        if task not in TASKS:
            raise TeachError(f"--task {task}: a person can drive {', '.join(TASKS)}")
        if not (16 <= width <= 4096 and 16 <= height <= 4096):
            raise TeachError(f"--frame_width/--frame_height must be in [16, 4096] pixels, got {width} x {height}")
        self.env = make(task, physics, model=model, num_threads=1)
        self.task, self.width, self.height = task, width, height
        self.step = jax.jit(self.env.step)
        self.reset_to = jax.jit(self.env.reset_to)
        self.reset = jax.jit(self.env.reset)
        self._renderer = self._data = None
        from concurrent.futures import ThreadPoolExecutor

        self._gl = ThreadPoolExecutor(max_workers=1, thread_name_prefix="goaljax-render")

    @property
    def pixels(self) -> bool:
        return self.task != "point2d"

    def check_rendering(self) -> None:
        """Render one frame now (before training compiles): TeachError if no GL backend."""
        import jax

        self.frame(self.reset(jax.random.PRNGKey(0)))

    def frame(self, state) -> bytes:
        """The state as a PNG (the goal marked)."""
        import numpy as np
        from PIL import Image

        if not self.pixels:
            img = self._draw_point2d(np.asarray(state.obs), np.asarray(state.desired_goal))
        else:  # on the scene's own GL thread (a context made on one thread fails on another)
            img = self._gl.submit(self._render_mujoco, state).result()
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="PNG")
        return buf.getvalue()

    def _draw_point2d(self, p, g):
        from PIL import Image, ImageDraw

        n = 360
        im = Image.new("RGB", (n, n), (245, 245, 240))
        d = ImageDraw.Draw(im)
        px = lambda v: ((v[0] + 1) / 2 * (n - 1), (1 - (v[1] + 1) / 2) * (n - 1))  # +y up
        r = self.env.distance_threshold / 2 * (n - 1)
        gx, gy = px(g)
        d.ellipse([gx - r, gy - r, gx + r, gy + r], fill=(230, 80, 70))
        x, y = px(p)
        d.ellipse([x - 6, y - 6, x + 6, y + 6], fill=(40, 90, 200))
        import numpy as np

        return np.asarray(im)

    def _render_mujoco(self, state):
        import mujoco
        import numpy as np

        m = self.env.spec.model
        if self._renderer is None:
            g = m.vis.global_  # the offscreen buffer must hold the frame (this scene's own model)
            g.offwidth, g.offheight = max(g.offwidth, self.width), max(g.offheight, self.height)
            try:
                self._renderer = mujoco.Renderer(m, self.height, self.width)
            except Exception as e:  # noqa: BLE001 - no GL context: one line, what to install
                raise TeachError(f"rendering needs an OpenGL backend (MUJOCO_GL={os.environ.get('MUJOCO_GL')}: "
                                 f"{type(e).__name__}: {e}); install Debian's libegl1 (or libosmesa6 and set "
                                 "MUJOCO_GL=osmesa)")
            self._data = mujoco.MjData(m)
            self._cam = mujoco.MjvCamera()
            self._cam.lookat[:] = (1.3, 0.75, 0.45)
            self._cam.distance, self._cam.azimuth, self._cam.elevation = 1.25, 180.0, -35.0
        row = self.env.backend.to_state_row(state.physics)
        mujoco.mj_setState(m, self._data, row, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(m, self._data)
        r = self._renderer
        r.update_scene(self._data, camera=self._cam)
        sc = r.scene
        if sc.ngeom < sc.maxgeom:  # the goal: a translucent red sphere of the success radius
            mujoco.mjv_initGeom(sc.geoms[sc.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                                np.array([self.env.distance_threshold, 0, 0]),
                                np.asarray(state.desired_goal, np.float64), np.eye(3).ravel(),
                                np.array([0.9, 0.2, 0.2, 0.45], np.float32))
            sc.ngeom += 1
        return r.render()

    def close(self) -> None:
        def shut():
            if self._renderer is not None:
                self._renderer.close()
                self._renderer = None

        self._gl.submit(shut).result()
        self._gl.shutdown()


class Broker:
    """What the trainer and the page share, under one lock: the queries waiting, the
    answers not yet applied, and what the page shows."""

    def __init__(self, scene: Scene, budget: int):
        self.scene, self.lock = scene, threading.Lock()
        self.waiting: "OrderedDict[int, Query]" = OrderedDict()
        self.answers: list = []  # (query, episode dict or None, who, seconds)
        self.next_id = 1
        self.stats = {"answered": 0, "declined": 0, "by_expert": 0, "timed_out": 0, "budget": budget,
                      "queries_used": [], "env_steps": 0, "curve": [], "done": False}
        self.H = scene.env.episode_length

    # ----- trainer side --------------------------------------------------------------
    def raise_query(self, **kw) -> Query:
        with self.lock:
            q = Query(id=self.next_id, **kw)
            self.next_id += 1
            self.waiting[q.id] = q
            return q

    def take_answers(self) -> list:
        with self.lock:
            out, self.answers = self.answers, []
            return out

    def overdue(self, timeout: float) -> list:
        """Queries nobody has started driving for ``timeout`` s, removed from the queue."""
        now = time.time()
        with self.lock:
            late = [q for q in self.waiting.values() if q.started is None and now - q.raised > timeout]
            for q in late:
                del self.waiting[q.id]
            return late

    # ----- page side -------------------------------------------------------------------
    def current(self) -> Optional[Query]:
        with self.lock:
            return next(iter(self.waiting.values()), None)

    def get(self, qid) -> Query:
        with self.lock:
            q = self.waiting.get(qid)
        if q is None:
            raise LookupError(f"query {qid} is not waiting (answered, declined or timed out)")
        return q

    def begin(self, q: Query) -> None:
        """Put ``q`` at its initial state (the first time it is shown)."""
        if q.state is None:
            import jax.numpy as jnp
            import numpy as np

            s = self.scene.reset_to(jax_tree(q.physics), jnp.asarray(q.goal))
            q.state, q.obs, q.ag, q.u = s, [np.asarray(s.obs)], [np.asarray(s.achieved_goal)], []
            q.started = time.time()

    def act(self, q: Query, action) -> None:
        import numpy as np

        self.begin(q)
        if len(q.u) >= self.H:
            raise ValueError(f"the episode is over ({self.H} steps): submit with Enter or decline with Esc")
        s = self.scene.step(q.state, np.asarray(action, np.float32))
        q.state = s
        q.u.append(np.asarray(action, np.float32))
        q.obs.append(np.asarray(s.obs))
        q.ag.append(np.asarray(s.achieved_goal))

    def submit(self, q: Query, who: str = "person") -> dict:
        """The driven episode, padded to H steps with zero actions, as the answer to ``q``."""
        import numpy as np

        self.begin(q)
        if not q.u and who == "person":
            raise ValueError("no step taken: drive first, or decline with Esc")
        q.driven = len(q.u)
        while len(q.u) < self.H:
            self.act(q, np.zeros(self.scene.env.action_size, np.float32))
        ep = {"obs": np.stack(q.obs), "ag": np.stack(q.ag), "g": np.asarray(q.goal, np.float32),
              "u": np.stack(q.u), "ok": float(np.asarray(q.state.success))}
        self._finish(q, ep, who)
        return ep

    def decline(self, q: Query, who: str = "person") -> None:
        self._finish(q, None, who)

    def give_back(self, q: Query) -> None:
        """A timed-out query (already off the queue: ``overdue``) returned unanswered."""
        with self.lock:
            self.answers.append((q, None, "timeout", time.time() - q.raised))

    def answered_by_expert(self, q: Query, ep: dict) -> None:
        with self.lock:
            self.answers.append((q, ep, "expert", 0.0))
            self.stats["by_expert"] += 1

    def _finish(self, q: Query, ep, who: str) -> None:
        secs = time.time() - (q.started or q.raised)
        with self.lock:
            if self.waiting.pop(q.id, None) is None:
                raise LookupError(f"query {q.id} is not waiting (answered, declined or timed out)")
            self.answers.append((q, ep, who, secs))
            key = "declined" if ep is None else ("by_expert" if who == "expert" else "answered")
            self.stats[key] += 1

    def view(self) -> dict:
        """What the page polls: the current query, the counts and the learning curve."""
        import numpy as np

        q = self.current()
        with self.lock:
            out = dict(self.stats)
            out["waiting"] = len(self.waiting)
        if q is not None:
            s = q.state
            out["query"] = {"id": q.id, "seed": q.seed, "iteration": q.iteration, "env_steps": q.env_steps,
                            "goal": [float(x) for x in q.goal], "c": q.c, "steps": len(q.u), "H": self.H,
                            "pos": None if s is None else [float(x) for x in np.asarray(s.achieved_goal)],
                            "success": None if s is None else bool(np.asarray(s.success) > 0.5),
                            "distance": None if s is None else float(np.linalg.norm(
                                np.asarray(s.achieved_goal) - np.asarray(q.goal)))}
        return out


def jax_tree(tree):
    import jax
    import jax.numpy as jnp

    return jax.tree.map(jnp.asarray, tree)


def parse_action(body: dict, size: int):
    """The action of an /act request: ``size`` finite numbers in [-1, 1]; ValueError otherwise."""
    import numpy as np

    a = body.get("action") if isinstance(body, dict) else None
    ok = isinstance(a, list) and len(a) == size and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                         for x in a)
    if not ok or not np.all(np.isfinite(a)) or np.max(np.abs(a)) > 1:
        raise ValueError(f"action must be a list of {size} finite numbers in [-1, 1], got {json.dumps(a)[:80]}")
    return np.asarray(a, np.float32)


# ----- the page and its server ---------------------------------------------------------------
class Server:
    """One thread serving the page on 127.0.0.1 (one request at a time: the env steps and
    the renderer's GL context stay on this thread)."""

    def __init__(self, broker: Broker, port: int = 0, title: str = "goaljax teach"):
        self.broker, self.token, self.title = broker, secrets.token_urlsafe(16), title
        handler = type("Handler", (_Handler,), {"app": self})
        self.httpd = HTTPServer(("127.0.0.1", port), handler)
        self.port = self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, name="goaljax-teach", daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/?token={self.token}"

    def start(self) -> "Server":
        self.thread.start()
        return self

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


class _Handler(BaseHTTPRequestHandler):
    app: Server

    def log_message(self, *a):  # quiet: the training progress owns stderr
        pass

    def _send(self, code: int, body: bytes, ctype: str = "application/json") -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, code: int, obj) -> None:
        self._send(code, json.dumps(obj).encode())

    def _authorized(self, url) -> bool:
        tok = parse_qs(url.query).get("token", [""])[0]
        if not secrets.compare_digest(tok, self.app.token):
            self._json(403, {"error": "wrong or missing token: use the URL goaljax.teach printed"})
            return False
        return True

    def do_GET(self):
        url = urlparse(self.path)
        if not self._authorized(url):
            return
        b = self.app.broker
        if url.path == "/":
            self._send(200, PAGE.replace("__TITLE__", self.app.title).encode(), "text/html; charset=utf-8")
        elif url.path == "/state":
            self._json(200, b.view())
        elif url.path == "/frame.png":
            q = b.current()
            if q is None:
                self._json(404, {"error": "no query is waiting"})
                return
            try:
                b.begin(q)
                self._send(200, b.scene.frame(q.state), "image/png")
            except TeachError as e:
                self._json(500, {"error": str(e)})
        else:
            self._json(404, {"error": f"no such page: {url.path}"})

    def do_POST(self):
        url = urlparse(self.path)
        if not self._authorized(url):
            return
        b = self.app.broker
        try:
            n = int(self.headers.get("Content-Length") or 0)
            body = json.loads(self.rfile.read(n) or b"{}") if n <= 1 << 16 else None
            if not isinstance(body, dict):
                raise ValueError("the request body must be a JSON object (at most 64 KiB)")
            qid = body.get("query")
            if not isinstance(qid, int) or isinstance(qid, bool):
                raise ValueError("'query' must be the id of the waiting query (an integer)")
            q = b.get(qid)
            if url.path == "/act":
                b.act(q, parse_action(body, b.scene.env.action_size))
                self._json(200, b.view())
            elif url.path == "/submit":
                ep = b.submit(q)
                self._json(200, {"submitted": qid, "success": bool(ep["ok"] > 0.5)})
            elif url.path == "/decline":
                b.decline(q)
                self._json(200, {"declined": qid})
            else:
                self._json(404, {"error": f"no such action: {url.path}"})
        except LookupError as e:
            self._json(409, {"error": str(e.args[0])})
        except (ValueError, json.JSONDecodeError) as e:
            self._json(400, {"error": str(e)})


# ----- the trainer hook -------------------------------------------------------------------------
class Teacher(HostAnswers):
    """goaljax.train's hook: queries out to the Broker at each chunk's end, answers in."""

    prog = "python -m goaljax.teach"  # what resumes a teach run (goaljax.train's messages say it)

    def __init__(self, broker: Broker, tc: TeachConfig, logdir: str):
        self.broker, self.tc, self.logdir = broker, tc, logdir

    def start(self, tr, env, carry, seeds, per_iter):
        import jax

        carry = super().start(tr, env, carry, seeds, per_iter)
        if self.tc.unanswered == "expert":  # the trainer's demonstrator is the task's expert
            def demo(phys, goal, key):
                s0 = jax.vmap(env.reset_to)(jax.tree.map(lambda x: x[None], phys), goal[None])
                eps, ok = tr.demo_rollout(s0, key)
                return jax.tree.map(lambda x: x[0], eps), ok[0]

            self._expert = jax.jit(demo)
        return carry

    def after_chunk(self, carry, m, ci, steps):
        import numpy as np

        for _, kw in new_queries(m, self.seeds, ci, self.eval_every, self.per_iter):
            self.broker.raise_query(**kw)
        for q in self.broker.overdue(self.tc.answer_timeout):
            with self.broker.lock:
                self.broker.stats["timed_out"] += 1
            if self.tc.unanswered == "expert":
                self._by_expert(q)
            else:
                self.broker.give_back(q)
        carry = self.apply(carry, self.broker.take_answers(), ci + 1)
        with self.broker.lock:
            st = self.broker.stats
            st["env_steps"] = steps
            # after this chunk's answers: Ω's demos, queries still reserved, the budget left, per seed
            st["omega_size"] = [int(x) for x in np.asarray(carry.omega.size)]
            st["pending"] = [int(x) for x in np.asarray(carry.pending)]
            st["budget_left"] = [int(x) for x in np.asarray(carry.budget_left)]
            st["queries_used"] = [int(x) for x in np.asarray(m["queries_used"])]
            st["curve"].append([steps, float(np.mean(m["eval_success"]))])
        return carry

    def _by_expert(self, q: Query) -> None:
        import jax
        import numpy as np

        eps, ok = self._expert(jax_tree(q.physics), jax.numpy.asarray(q.goal), jax.random.PRNGKey(q.id))
        self.broker.answered_by_expert(q, {"obs": np.asarray(eps.obs), "ag": np.asarray(eps.ag),
                                           "g": np.asarray(eps.g), "u": np.asarray(eps.u), "ok": float(ok)})

# ----- the commands ---------------------------------------------------------------------------
def teach_main(argv) -> int:
    import argparse

    from goaljax import train
    from goaljax.cli import add_flags
    from goaljax.config import ConfigError

    p = argparse.ArgumentParser(prog="python -m goaljax.teach", allow_abbrev=False,
                                description="Train GoAL with a person answering its queries in a browser "
                                            "(every other flag is goaljax.train's; --algo is goal).")
    add_flags(p, TeachConfig)
    ns, rest = p.parse_known_args(argv)
    tc = TeachConfig(**vars(ns))
    if tc.unanswered not in UNANSWERED:
        return _fail(f"unknown --unanswered {tc.unanswered!r}; valid: {', '.join(UNANSWERED)}")
    if not tc.answer_timeout > 0:
        return _fail(f"--answer_timeout must be positive, got {tc.answer_timeout:g}")
    if "--algo" in rest and rest[rest.index("--algo") + 1:rest.index("--algo") + 2] != ["goal"]:
        return _fail("goaljax.teach trains GoAL: drop --algo (or pass --algo goal)")
    given = {a.split("=")[0] for a in rest}
    defaults = [] if "--query_rule" in given else ["--query_rule", "paced"]  # a person's time, spread out
    if "--num_seeds" not in given:
        defaults += ["--num_seeds", "1"]
    if "--resume" in given:  # the run's own settings
        defaults = []
    try:
        cfg = train.resolve(["--algo", "goal", *defaults, *rest])
        if cfg.env.task not in TASKS:
            raise ConfigError(f"--task {cfg.env.task}: a person can drive {', '.join(TASKS)}")
        if cfg.run.grid is not None:
            raise ConfigError("--grid: a person answers one program's queries; run the grid with goaljax.train")
        if cfg.run.coordinator is not None:
            raise ConfigError("--coordinator: the teaching page serves one process's run; drop it")
        scene = Scene(cfg.env.task, cfg.env.physics, cfg.env.model, tc.frame_width, tc.frame_height)
        scene.check_rendering()
        lock = train.open_logdir(cfg)
    except (ConfigError, TeachError, train.rundir.LogdirLocked) as e:
        return _fail(str(e))
    broker = Broker(scene, cfg.goal.query_budget)
    server = Server(broker, tc.port, f"goaljax teach: {cfg.env.task}").start()
    print(f"teach: open {server.url} (answer the queries there; Ctrl-C stops, with a checkpoint)",
          file=sys.stderr, flush=True)
    try:
        rc = train.run(cfg, Teacher(broker, tc, cfg.run.logdir))
    except KeyboardInterrupt:  # before the run's own handling is installed (while compiling, restoring)
        print(f"{train.fresh_line()}interrupted before training began", file=sys.stderr)
        rc = 130
    finally:
        with broker.lock:
            broker.stats["done"] = True
        lock.release()
        server.stop()
        scene.close()
    st = broker.stats
    print(f"teach: {st['answered']} queries answered by you, {st['declined']} declined, {st['by_expert']} by the "
          f"expert, {st['timed_out']} timed out", file=sys.stderr)
    return rc


def record_main(argv) -> int:
    import argparse

    import jax
    import numpy as np

    from goaljax import demofile
    from goaljax.cli import add_flags

    p = argparse.ArgumentParser(prog="python -m goaljax.teach record", allow_abbrev=False,
                                description="Record demonstrations toward sampled goals into a demo file "
                                            "(--demos FILE of goaljax.train reads it).")
    add_flags(p, RecordConfig)
    rc = RecordConfig(**vars(p.parse_args(argv)))
    if rc.by not in ("person", "expert"):
        return _fail(f"unknown --by {rc.by!r}; valid: person, expert")
    if rc.goals <= 0:
        return _fail(f"--goals must be positive, got {rc.goals}")
    if os.path.exists(rc.out):
        return _fail(f"--out {rc.out} exists; pass another path (nothing is overwritten)")
    from goaljax import expert as ex

    try:
        scene = Scene(rc.task, width=rc.frame_width, height=rc.frame_height)
        if rc.by == "person":
            scene.check_rendering()
        expert = ex.resolve(rc.task, "shipped", env=scene.env) if rc.by == "expert" else None
        if expert is not None:
            pol = expert
            expert = jax.jit(lambda o, g: pol(o, g))
    except (TeachError, ex.ExpertError) as e:
        return _fail(str(e))
    env, broker = scene.env, Broker(scene, rc.goals)
    keys = jax.random.split(jax.random.PRNGKey(rc.seed), rc.goals)
    states = [scene.reset(k) for k in keys]
    kept = []
    server = None
    if rc.by == "person":
        server = Server(broker, rc.port, f"goaljax record: {rc.task}").start()
        print(f"record: open {server.url} ({rc.goals} goals; Enter submits, Esc skips)", file=sys.stderr, flush=True)
    try:
        for i, s in enumerate(states):
            q = broker.raise_query(seed=i, chunk=0, iteration=0, env_steps=0, goal=np.asarray(s.desired_goal),
                                   physics=jax_host(s.init_physics), c=None, threshold=None)
            if expert is not None:
                broker.begin(q)
                for _ in range(env.episode_length):
                    o, g = q.state.obs, q.state.desired_goal
                    broker.act(q, np.clip(np.asarray(expert(o, g)), -1, 1))
                broker.submit(q, who="expert")
            while broker.current() is not None:
                time.sleep(0.05)
            (q_done, ep, who, secs), = broker.take_answers()
            if ep is not None:
                kept.append((ep, secs))
                arr = {k: np.stack([e[k] for e, _ in kept]) for k in demofile.FIELDS}
                demofile.save(rc.out, arr, {"task": rc.task, "by": rc.by, "seed": rc.seed,
                                            "seconds": [round(t, 2) for _, t in kept]})
            print(f"record: goal {i + 1}/{rc.goals} {'skipped' if ep is None else ('reached' if ep['ok'] > 0.5 else 'missed')}"
                  f" ({secs:.1f} s)", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        print(f"\nrecord: stopped; {len(kept)} demos in {rc.out if kept else '(none written)'}", file=sys.stderr)
        return 130
    finally:
        if server is not None:
            server.stop()
        scene.close()
    ok = sum(e["ok"] > 0.5 for e, _ in kept)
    print(f"record: {len(kept)} demos ({ok} reached their goal) in {rc.out}", file=sys.stderr)
    return 0


def _fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["record"]:
        return record_main(argv[1:])
    return teach_main(argv)


PAGE = r"""<!doctype html>
<html><head><meta charset="utf-8"><title>__TITLE__</title>
<style>
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222;max-width:980px}
#wrap{display:flex;gap:1.5em;flex-wrap:wrap}
#frame{border:1px solid #bbb;min-width:360px;min-height:270px;background:#eee}
.k{font-family:monospace;background:#eee;padding:0 .3em;border-radius:3px}
#status{margin:.5em 0;font-weight:600}
#curve{border:1px solid #ccc;background:#fafafa}
</style></head><body>
<h2>__TITLE__</h2>
<div id="status">connecting...</div>
<div id="wrap">
 <div><img id="frame" alt="the queried episode"><div id="query"></div></div>
 <div>
  <p>Keys: <span class="k">arrows</span> move, <span class="k">W</span>/<span class="k">S</span> up/down (Fetch),
   <span class="k">Space</span> opens/closes the gripper (Fetch); <span class="k">Enter</span> submits,
   <span class="k">Esc</span> declines.</p>
  <p id="counts"></p>
  <svg id="curve" width="360" height="200"></svg>
  <div>success rate (evaluation) over env steps</div>
 </div>
</div>
<script>
const token = new URLSearchParams(location.search).get("token");
const api = p => p + (p.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(token);
let q = null, grip = 1;
async function post(path, body) {
  const r = await fetch(api(path), {method: "POST", body: JSON.stringify(body)});
  const j = await r.json(); if (!r.ok) document.getElementById("status").textContent = j.error; return j;
}
function draw(s) {
  const c = s.curve || [], svg = document.getElementById("curve");
  if (!c.length) { svg.innerHTML = ""; return; }
  const xm = Math.max(...c.map(p => p[0])), W = 340, Ht = 180;
  const pts = c.map(p => `${10 + W * p[0] / xm},${Ht + 10 - Ht * p[1]}`).join(" ");
  svg.innerHTML = `<polyline fill="none" stroke="#2a6" stroke-width="2" points="${pts}"/>`;
}
async function refresh() {
  const s = await (await fetch(api("/state"))).json();
  const used = (s.queries_used || []).join(", ");
  document.getElementById("counts").textContent =
    `answered ${s.answered}, declined ${s.declined}, by the expert ${s.by_expert}, waiting ${s.waiting}; ` +
    `budget ${s.budget}, used per seed [${used}]; env steps ${s.env_steps}`;
  draw(s);
  const nq = s.query || null;
  if (s.done && !nq) { document.getElementById("status").textContent = "training finished"; }
  else if (!nq) { document.getElementById("status").textContent = "training; no query waiting"; }
  else {
    document.getElementById("status").textContent =
      `query ${nq.id} (seed ${nq.seed}, iteration ${nq.iteration}): step ${nq.steps}/${nq.H}` +
      (nq.distance === null ? "" : `, distance to goal ${nq.distance.toFixed(3)}`) + (nq.success ? ", at the goal" : "");
    document.getElementById("query").textContent = `goal ${nq.goal.map(x => x.toFixed(3)).join(", ")}`;
    if (!q || q.id !== nq.id || q.steps !== nq.steps) document.getElementById("frame").src = api("/frame.png?v=" + nq.id + "_" + nq.steps);
  }
  document.body.dataset.query = nq ? nq.id : "";
  document.body.dataset.steps = nq ? nq.steps : "";
  document.body.dataset.answered = s.answered; document.body.dataset.declined = s.declined;
  q = nq;
}
const MOVES = {ArrowRight: [0, 1], ArrowLeft: [0, -1], ArrowUp: [1, 1], ArrowDown: [1, -1], KeyW: [2, 1], KeyS: [2, -1]};
// keys are handled in order, one request at a time (at most 64 wait)
let chain = Promise.resolve(), queued = 0;
document.addEventListener("keydown", ev => {
  if (["ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight", "Space"].includes(ev.code)) ev.preventDefault();
  if (queued >= 64) return;
  queued++; chain = chain.then(() => handle(ev.code)).finally(() => queued--);
});
async function handle(code) {
  if (!q) return;
  const fetchTask = q.goal.length === 3;
  let a = null;
  if (code === "Enter") { const id = q.id; q = null; await post("/submit", {query: id}); return refresh(); }
  if (code === "Escape") { const id = q.id; q = null; await post("/decline", {query: id}); return refresh(); }
  if (code === "Space" && fetchTask) { grip = -grip; a = [0, 0, 0, grip]; }
  else if (MOVES[code]) {
    const [axis, sign] = MOVES[code];
    if (fetchTask) {  // the camera faces the robot: up = away (-x), right = +y
      a = [0, 0, 0, grip];
      if (axis === 0) a[1] = sign; else if (axis === 1) a[0] = -sign; else a[2] = sign;
    } else if (axis < 2) { a = [0, 0]; a[axis] = sign; }
  }
  if (!a) return;
  await post("/act", {query: q.id, action: a});
  await refresh();
}
refresh(); setInterval(refresh, 700);
</script></body></html>
"""

if __name__ == "__main__":
    sys.exit(main())
