"""The hostile battery: what a browser, many browsers or a crash can do to the page.

    python benchmarks/hostile.py [--flood 3000] [--churn 400] [--clients 16] [--seed 0]
                                 [--no-kill]

Serves the page in this process (`App`, on a free port of 127.0.0.1 only) and, with
headless websocket clients (tests/viser_client.py, and a bare one for the churn):
- floods it with inputs: every control of the page (the shared ones and a browser's own)
  sent random values of every msgpack type, some with extra keys of viser's control state,
  pause and resume clicks, clicks in the 3D view (some with garbage rays), gizmo drags (some
  non-finite or out of reach, some pushing the arm into the surface as hard as the page
  lets it) and bad camera messages, with f_d at the top of its range;
- injects the control-state keys a browser could set through viser 1.1.1 (`update_cb` on
  pause, `removed` on reset, `sync_cb` on a slider, `props` on the law), then checks that
  each of these controls still works from another browser;
- connects 16 browsers at once, each sending inputs while its camera image streams;
- churns 400 connections, on a server process of its own (its RSS is then the server's
  alone; it reports its views): a quarter leave at the TCP level, a quarter after the websocket
  handshake, a quarter right after their first camera message (while their view is being
  made), a quarter once the page is loaded; the server's RSS before (after a warm-up) and
  after, and the views left once they are all gone;
- then (unless --no-kill) starts `hvfc serve` in a process, records for a few seconds
  from its record button, SIGKILLs it and loads what the record's stream kept.
Bounded in count and time; stops by itself.

Prints one JSON line: inputs_tried, refused (by the input funnel), crashes (the loop or the
server stopped), tracebacks (in this process's stderr), max_force_N (|F_e| over every
published tick, 30 a second), force_bound_N (3 x the largest admissible f_d), rtf_min
(the real-time factor over the last second, but within a second of a pause),
silent_resets (simulated time going back with no reset asked), rss_growth_pct,
views_left, record_loss_s (simulated seconds the killed server's record lost; null:
not measured, with record_note saying why), and seconds.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import pathlib
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "tests"))

import msgpack  # noqa: E402
import numpy as np  # noqa: E402
from viser_client import DEFAULT_CAMERA, SUBPROTOCOL, ViserTestClient, free_port  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

from hvfc_viewer.app.heap import TRIM_PERIOD  # noqa: E402
from hvfc_viewer.app.labels import (  # noqa: E402
    CLOSE_HELP_LABEL,
    PAUSE_LABEL,
    RESET_LABEL,
    RESUME_LABEL,
)
from hvfc_viewer.app.page import GIZMO_REACH, App  # noqa: E402
from hvfc_viewer.app.recorder import RECORD_LABEL  # noqa: E402
from hvfc_viewer.control.law import F_D_RANGE  # noqa: E402

HOST = "127.0.0.1"
UNLOGGED = ("GuiUpdateMessage", "SceneNodeUpdateMessage", "SetPositionMessage",
            "SetOrientationMessage", "SetSceneNodeVisibilityMessage",
            "SetBackgroundImageMessage", "LocalStorageGetItemRequestMessage")
VALUES = (None, True, False, 0, -1, 3, 2 ** 63, 1e308, -1e308, float("nan"), float("inf"),
          0.5, 12.0, 29.5, 200.0, "", "abc", "hvfc", "ellipse", [], [1.0, 2.0, 3.0],
          {"a": 1}, b"\x00")
STATE_KEYS = ("update_cb", "sync_cb", "removed", "props", "is_button", "uuid")
INJECTIONS = (("pause", {"update_cb": []}), ("reset", {"removed": True}),
              ("K_v", {"sync_cb": "x"}), ("law", {"props": 5}))
SETTLE_S = 2.0  # [s] simulated, before the battery (and before rtf counts)
RTF_WINDOW_S = 1.2  # [s] rtf is over the last second: not counted this long after a pause
KILL_RECORD_S = 4.0  # [s] wall time recorded before the SIGKILL
WARM_UP = 200  # connections before the churn's RSS is read (it grows, then levels off)
# [s] after the last browser left, before the RSS is read: the server has handed the
# memory they freed back to the system by then (app/heap.py: at most one trim a period)
SETTLED_S = TRIM_PERIOD + 1.0
RSS_READINGS = 5  # their median: one reading can fall just before a trim


class Watch:
    """Reads every publication of the runner: max |F_e|, min rtf, time going back."""

    def __init__(self, app: App) -> None:
        self.app, self.max_force, self.rtf_min = app, 0.0, float("inf")
        self.silent_resets, self.resets_allowed = 0, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last_seq, last_t, paused_at = -1, -1.0, -float("inf")
        while not self._stop.is_set():
            pub = self.app.runner.latest()
            if pub is not None and pub.seq != last_seq:
                last_seq, s = pub.seq, pub.snapshot
                self.max_force = max(self.max_force, float(np.linalg.norm(s.F_e)))
                if pub.paused:
                    paused_at = time.monotonic()
                elif s.t >= SETTLE_S and time.monotonic() - paused_at > RTF_WINDOW_S:
                    self.rtf_min = min(self.rtf_min, float(pub.rtf))
                if s.t < last_t - 1e-9:
                    if self.resets_allowed > 0:
                        self.resets_allowed -= 1
                    else:
                        self.silent_resets += 1
                last_t = s.t
            time.sleep(0.003)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def labels_of(app: App) -> list[str]:
    handles = list(app.server.gui._gui_input_handle_from_uuid.values())
    for client in app.server.get_clients().values():
        handles += list(client.gui._gui_input_handle_from_uuid.values())
    names = {h._impl.props.label for h in handles}
    # (the pause toggle's label changes, the help's close button comes and goes: clicked
    # on their own below, or not at all)
    return sorted(names - {RECORD_LABEL, RESET_LABEL, PAUSE_LABEL, RESUME_LABEL,
                           CLOSE_HELP_LABEL})


def flood(app: App, n: int, rnd: random.Random) -> int:
    """n inputs from one browser; returns how many were sent."""
    sent = 0
    with ViserTestClient(app.port, unlogged=UNLOGGED) as c:
        c.send_gui_value("f_d [N]", F_D_RANGE[1])  # the force set point at its top
        own = set(labels_of(app))
        grab = app.runner.latest().grab_point
        down = -np.asarray(app.scenario.scene.surface.normal, float)
        for k in range(n):
            kind = rnd.random()
            try:
                if kind < 0.55:
                    label = rnd.choice(sorted(own))
                    updates = {"value": rnd.choice(VALUES)}
                    if rnd.random() < 0.25:
                        updates[rnd.choice(STATE_KEYS)] = rnd.choice(VALUES)
                    c.send_message("GuiUpdateMessage", uuid=c.gui_id(label), updates=updates)
                elif kind < 0.65:
                    c.click_button(app.controls.pause._impl.uuid)  # pause or resume
                elif kind < 0.8:
                    o = [rnd.uniform(-2, 2), rnd.uniform(-2, 2), rnd.uniform(0.5, 2)]
                    d = [rnd.uniform(-1, 1), rnd.uniform(-1, 1), -1.0]
                    if rnd.random() < 0.3:
                        o[rnd.randrange(3)] = rnd.choice((float("nan"), 1e300, float("inf")))
                    c._ws.send(msgpack.packb({"type": "ScenePointerMessage",
                                              "event_type": "click", "ray_origin": o,
                                              "ray_direction": d, "screen_pos": [[0.5, 0.5]],
                                              "modifier": None}))
                elif kind < 0.95:
                    if rnd.random() < 0.5:  # into the surface, as far as the page lets it
                        pos = grab + down * rnd.uniform(0.5, GIZMO_REACH * 0.95)
                    else:
                        pos = grab + np.array([rnd.choice((float("nan"), 50.0, 1e300)), 0, 0])
                    c._ws.send(msgpack.packb({"type": "TransformControlsUpdateMessage",
                                              "name": "/gizmo", "owner": "",
                                              "wxyz": [1.0, 0, 0, 0],
                                              "position": [float(x) for x in pos]}))
                    if k % 20 == 0:
                        c.release_transform_controls("/gizmo")
                else:
                    c._ws.send(msgpack.packb({"type": "ViewerCameraMessage",
                                              **{**DEFAULT_CAMERA,
                                                 "fov": rnd.choice(VALUES)}}))
                sent += 1
            except (ValueError, TypeError):  # the client's own check: not sendable
                continue
            if k % 50 == 0:
                time.sleep(0.02)  # (a browser is not faster than its event loop)
        c.release_transform_controls("/gizmo")
        c.send_gui_value("f_d [N]", 8.0)
        time.sleep(0.5)  # (every input taken in)
        if app.runner.paused:  # the pause toggle was clicked an odd number of times
            c.click_button(RESUME_LABEL)
            wait(lambda: not app.runner.paused)
    return sent


def inject(app: App, watch: Watch) -> tuple[int, bool]:
    """The control-state keys, then each control used from another browser."""
    with ViserTestClient(app.port, unlogged=UNLOGGED) as a:
        for label, updates in INJECTIONS:
            a.send_message("GuiUpdateMessage", uuid=a.gui_id(label), updates=updates)
        time.sleep(0.3)
    ok = True
    with ViserTestClient(app.port, unlogged=UNLOGGED) as b:
        b.click_button(PAUSE_LABEL)
        ok &= wait(lambda: app.runner.latest().paused)
        b.click_button(RESUME_LABEL)
        ok &= wait(lambda: not app.runner.latest().paused)
        t0 = app.runner.latest().snapshot.t
        watch.resets_allowed += 1
        b.click_button("reset")
        ok &= wait(lambda: app.runner.latest().snapshot.t < t0)
        b.send_gui_value("K_v", math.log10(12.0))  # (a log-scale slider)
        ok &= wait(lambda: np.allclose(app.loop.gains.K_v, 12.0))
        b.send_gui_value("K_v", 1.0)
        b.send_gui_value("law", "pvfc")
        ok &= wait(lambda: app.loop.law_name == "pvfc")
        b.send_gui_value("law", "hvfc")
        ok &= wait(lambda: app.loop.law_name == "hvfc")
    return 4 + 7, bool(ok)


def wait(predicate, timeout: float = 10.0) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def many(app: App, n_clients: int, rnd: random.Random) -> tuple[int, int]:
    """n_clients at once, each sending inputs; (inputs sent, clients that got images)."""
    clients = [ViserTestClient(app.port, unlogged=UNLOGGED[:1] + UNLOGGED[2:])
               for _ in range(n_clients)]
    sent = 0
    try:
        marks = [c.mark() for c in clients]
        for _ in range(10):
            for c in clients:
                label = rnd.choice(("K_v", "K_I", "f_d [N]", "law", "camera image"))
                c.send_message("GuiUpdateMessage", uuid=c.gui_id(label),
                               updates={"value": rnd.choice(VALUES)})
                sent += 1
            time.sleep(0.3)
        got = sum(any(m["type"] == "SceneNodeUpdateMessage" and "_data" in m["updates"]
                      for m in c.messages(since=mark))
                  for c, mark in zip(clients, marks, strict=True))
    finally:
        for c in clients:
            c.close()
    return sent, got


def bare_visit(port: int, stage: int) -> None:
    """One connection that leaves at `stage`: 0 TCP only, 1 after the websocket handshake,
    2 right after its first camera message, 3 once the page's replay has come."""
    if stage == 0:
        with socket.create_connection((HOST, port), timeout=5.0):
            return
    with connect(f"ws://{HOST}:{port}", subprotocols=[SUBPROTOCOL], compression=None,
                 max_size=None, open_timeout=10.0, close_timeout=2.0,
                 ping_interval=None) as ws:
        if stage == 1:
            return
        ws.send(msgpack.packb({"type": "ViewerCameraMessage", **DEFAULT_CAMERA}))
        if stage == 3:
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                with contextlib.suppress(TimeoutError):
                    raw = ws.recv(timeout=1.0)
                    if b"ReplayDone" in _inner(raw):
                        return


def _inner(raw: bytes) -> bytes:
    import zstandard

    size = int.from_bytes(raw[8:16], "little")
    return zstandard.ZstdDecompressor().decompress(raw[16:16 + size],
                                                   max_output_size=1 << 28)


def rss_mb() -> float:
    for line in pathlib.Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def serve_for_churn() -> None:
    """The churn's server (a process of its own, so that its RSS is the server's alone):
    prints its port, then answers each line "stats" on stdin with its views, clients and
    RSS, and stops at any other line or at the end of stdin (its parent gone)."""
    app = App(host=HOST, port=free_port(),
              records_root=tempfile.mkdtemp(prefix="hvfc-hostile-")).start()
    print(json.dumps({"port": app.port}), flush=True)
    try:
        for line in sys.stdin:
            if line.strip() != "stats":
                break
            print(json.dumps({"views": len(app.views.all()),
                              "clients": len(app.server.get_clients()),
                              "rss_mb": rss_mb()}), flush=True)
    finally:
        app.stop()


def churn(cycles: int) -> tuple[float, int, int]:
    """(the server's RSS growth [%] over `cycles` connections after a warm-up, views left
    once they are all gone, tracebacks in its stderr), on a server of its own."""
    err = tempfile.TemporaryFile(mode="w+b")
    child = subprocess.Popen([sys.executable, __file__, "--serve-for-churn"], text=True,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err)
    try:
        port = json.loads(_json_line(child))["port"]

        def stats() -> dict:
            child.stdin.write("stats\n")
            child.stdin.flush()
            return json.loads(_json_line(child))

        settled = lambda: (s := stats())["views"] == 0 and s["clients"] == 0  # noqa: E731

        def settled_rss() -> float:
            """The median of RSS_READINGS readings, SETTLED_S after the last browser left."""
            wait(settled, 30.0)
            time.sleep(SETTLED_S)
            readings = []
            for _ in range(RSS_READINGS):
                readings.append(stats()["rss_mb"])
                time.sleep(0.4)
            return statistics.median(readings)

        time.sleep(2.0)
        for k in range(WARM_UP):  # viser's thread pool, the encoders, the caches
            bare_visit(port, k % 4)
        before = settled_rss()
        for k in range(cycles):
            bare_visit(port, k % 4)
        after = settled_rss()
        views_left = stats()["views"]
        child.stdin.write("quit\n")
        child.stdin.flush()
        child.wait(30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)
    err.seek(0)
    tracebacks = err.read().decode("utf-8", "replace").count("Traceback")
    return 100.0 * (after - before) / before, views_left, tracebacks


def _json_line(child: subprocess.Popen) -> str:
    """The child's next line that is a JSON object (viser prints its banner first)."""
    while True:
        line = child.stdout.readline()
        if not line:
            raise RuntimeError("the churn's server exited")
        if line.startswith("{"):
            return line


def kill_while_recording() -> tuple[float | None, str]:
    """Record from a served page's button for KILL_RECORD_S, SIGKILL the server, load what
    the record kept: (simulated seconds lost, a note)."""
    from hvfc_viewer.sim.record import load_record

    root = pathlib.Path(tempfile.mkdtemp(prefix="hvfc-hostile-"))
    port = free_port()
    server = subprocess.Popen([sys.executable, "-m", "hvfc_viewer.cli", "serve", "--port",
                               str(port), "--records", str(root)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        if not wait(lambda: _listening(port), 180.0):
            return None, "the server did not start"
        with ViserTestClient(port, timeout=60.0, unlogged=UNLOGGED) as c:
            time.sleep(2.0)
            c.click_button(RECORD_LABEL)
            time.sleep(KILL_RECORD_S)
            t_kill = _status_time(c)
            server.send_signal(signal.SIGKILL)
            server.wait(10)
        folders = [f for f in root.iterdir() if f.is_dir()]
        if not folders or t_kill is None:
            return None, "no record folder (or no status) before the kill"
        try:
            rec = load_record(folders[0])
        except Exception as exc:  # noqa: BLE001
            return None, f"the record did not load: {type(exc).__name__}: {exc}"
        t = np.asarray(rec.log.get("t", []), float)
        if t.size == 0:
            return None, "the record kept no rows"
        return max(0.0, t_kill - float(t[-1])), f"partial={getattr(rec, 'partial', None)}"
    finally:
        if server.poll() is None:
            server.kill()
            server.wait(10)


def _listening(port: int) -> bool:
    try:
        with socket.create_connection((HOST, port), timeout=1.0):
            return True
    except OSError:
        return False


def _status_time(client: ViserTestClient) -> float | None:
    shown = client.status()
    return shown["t"] if shown else None


def battery(flood_n: int, cycles: int, n_clients: int, seed: int, kill: bool) -> dict:
    rnd = random.Random(seed)
    t_start = time.monotonic()
    err = tempfile.TemporaryFile(mode="w+b")
    saved_fd = os.dup(2)
    os.dup2(err.fileno(), 2)  # tracebacks from every thread of this process land here
    app = App(host=HOST, port=free_port(),
              records_root=tempfile.mkdtemp(prefix="hvfc-hostile-")).start()
    watch = Watch(app)
    try:
        wait(lambda: (p := app.runner.latest()) is not None and p.snapshot.t > SETTLE_S, 60.0)
        with ViserTestClient(app.port, unlogged=UNLOGGED):  # a browser watching throughout
            tried = flood(app, flood_n, rnd)
            n, injected_ok = inject(app, watch)
            tried += n
            n, got_images = many(app, n_clients, rnd)
            tried += n
        running = app.runner.alive and wait(
            lambda: app.runner.latest().snapshot.t > SETTLE_S / 4, 5.0)
        refused = app.inputs.refused
    finally:
        watch.stop()
        app.stop()
        sys.stderr.flush()
        os.dup2(saved_fd, 2)
    err.seek(0)
    log = err.read().decode("utf-8", "replace")
    rss_growth, views_left, churn_tracebacks = churn(cycles)
    loss, note = kill_while_recording() if kill else (None, "not run (--no-kill)")
    return {"inputs_tried": tried, "refused": refused, "crashes": 0 if running else 1,
            "tracebacks": log.count("Traceback") + churn_tracebacks,
            "max_force_N": round(watch.max_force, 2), "force_bound_N": 3.0 * F_D_RANGE[1],
            "rtf_min": round(watch.rtf_min, 3),
            "silent_resets": watch.silent_resets, "controls_work_after_injection": injected_ok,
            "clients_streamed": f"{got_images}/{n_clients}",
            "rss_growth_pct": round(rss_growth, 2), "views_left": views_left,
            "record_loss_s": None if loss is None else round(loss, 3), "record_note": note,
            "seconds": round(time.monotonic() - t_start, 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--flood", type=int, default=3000, help="inputs in the flood")
    p.add_argument("--churn", type=int, default=400, help="connect/disconnect cycles")
    p.add_argument("--clients", type=int, default=16, help="browsers at once")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-kill", action="store_true", help="skip the SIGKILL while recording")
    p.add_argument("--serve-for-churn", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.serve_for_churn:
        serve_for_churn()
        return
    for name in ("flood", "churn", "clients"):
        if not 0 <= getattr(a, name) <= 100_000:
            p.error(f"--{name}: 0 to 100000")
    print(json.dumps(battery(a.flood, a.churn, a.clients, a.seed, not a.no_kill)))


if __name__ == "__main__":
    main()
