"""The page's record button: start and stop recording the running simulation into a record
(sim/record.py) that `hvfc replay` and `hvfc export` read.

The server names the folder, `ROOT/<UTC start time>-<scenario name>` (ROOT: `records` in
the working folder unless the page is given another); the page never chooses a path. The
loop thread starts and stops the log (`Loop.start_recording` / `stop_recording`, through
the runner's command queue) and, every STREAM_PERIOD_S, hands the writer thread a copy of
what it logged since (`Loop.drain_recording`); the writer appends it to the folder's
stream/ (a crash loses at most that long of the record, which then loads as a partial one)
and at the stop writes the record's files and metrics, so the 1 kHz loop never waits for
a disk. When the record is written, the browser that stopped it (every browser, if none
did) is told where it is; a recording stopped before its first tick writes nothing, and
says so. The download button sends the newest record to the browser that pressed it, as a
zip of its folder (`zip_folder`).

Wiring (the page owns one): `Recorder(server, runner, scenario_name, root)`; call
`close()` before the runner stops (a recording still running is saved).
"""

from __future__ import annotations

import datetime as _dt
import io
import pathlib
import queue
import re
import shutil
import threading
import time
import types
import zipfile

import numpy as np
import viser

from ..sim.loop import Loop
from ..sim.realtime import RealtimeRunner
from ..sim.record import FRAME_COLUMNS, STREAM_DIR, RecordStream, record_meta, write_record
from ..sim.runner import compute_metrics
from ..study.playback import log_segments

DEFAULT_ROOT = "records"
RECORD_LABEL = "record"
STOP_LABEL = "stop recording"
SAVING_LABEL = "saving the record..."
DOWNLOAD_LABEL = "download the last record (zip)"
DOWNLOAD_MAX_BYTES = 512 * 2 ** 20  # a record folder larger than this is not sent
STREAM_PERIOD_S = 0.25  # [s] the recording is appended to its folder this often
_FOUND = FRAME_COLUMNS.index("found")


def record_folder(root: pathlib.Path, scenario_name: str, now: _dt.datetime) -> pathlib.Path:
    """`root/<UTC time, to the second>-<scenario name>`, made unique with -2, -3, ..."""
    stamp = now.astimezone(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", pathlib.Path(scenario_name).stem) or "run"
    folder = root / f"{stamp}-{name}"
    k = 2
    while folder.exists():
        folder = root / f"{stamp}-{name}-{k}"
        k += 1
    return folder


def _recorded_run(loop: Loop, log, events: list, frames: list, start: dict):
    """What runner.compute_metrics reads of a loop, for the recorded stretch only (copies,
    taken on the loop thread; the metrics are computed on the writer's)."""
    found = np.array([f[_FOUND] for f in frames], float)
    return types.SimpleNamespace(
        log=log, scenario=loop.scenario, dt=loop.dt, f_d=loop.f_d,
        force_bound=loop.force_bound, camera=loop.camera,
        guard=types.SimpleNamespace(rejected=loop.guard.rejected - start["rejected"],
                                    limits=loop.guard.limits.copy()),
        plant=types.SimpleNamespace(unstable=getattr(loop.plant, "unstable", None)),
        marker_lost_frames=int(np.count_nonzero(found < 0.5)),
        safety_stops=sum(e["kind"] == "safe_stop" for e in events),
        safety_reason=loop.safety_reason, steps=log.n, law_name=loop.law_name,
        vision=loop.vision, readout=loop.readout)


def _record_metrics(run, wall_s: float) -> dict:
    """runner.compute_metrics of the recorded stretch; after a reset, of the stretch since
    the last one (its windows are in sim time, which a reset sends back to 0)."""
    arrays = run.log.arrays()
    starts = log_segments(arrays["t"], run.dt)
    i0 = int(starts[-1])
    if i0 > 0:
        part = {k: v[i0:] for k, v in arrays.items()}
        run = types.SimpleNamespace(**{**vars(run), "log": types.SimpleNamespace(
            arrays=lambda: part, n=len(part["t"])), "steps": len(part["t"])})
    metrics = compute_metrics(run, wall_s)
    # the record's own pace: its ticks over the wall time it took (not the sim time's)
    metrics["real_time_factor"] = len(arrays["t"]) * run.dt / wall_s if wall_s > 0 else 0.0
    metrics["metrics_from_tick"] = i0  # > 0: from the last reset on
    return metrics


def zip_folder(folder: pathlib.Path) -> bytes:
    """The files under `folder` as a zip, each named `<folder name>/<its path in it>`."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(p for p in folder.rglob("*") if p.is_file()):
            archive.write(path, f"{folder.name}/{path.relative_to(folder).as_posix()}")
    return buffer.getvalue()


class Recorder:
    """The record button and the recordings it makes (`saved`, newest last)."""

    def __init__(self, server: viser.ViserServer, runner: RealtimeRunner,
                 scenario_name: str = "run", root: str | pathlib.Path = DEFAULT_ROOT) -> None:
        self.server, self.runner = server, runner
        self.scenario_name = scenario_name
        self.root = pathlib.Path(root)
        self.saved: list[pathlib.Path] = []
        self.errors: list[str] = []  # saves that failed, with the reason
        self.state = "idle"  # "recording", "saving"
        self._lock = threading.Lock()
        self._folder: pathlib.Path | None = None
        self._writer: threading.Thread | None = None
        self._inbox: queue.Queue | None = None
        self._client: viser.ClientHandle | None = None
        self._abandon = threading.Event()
        self._idle = threading.Event()
        self._idle.set()
        self.button = server.gui.add_button(RECORD_LABEL, icon=viser.Icon.PLAYER_RECORD,
                                            hint="record the run into a folder the server "
                                                 "names (records/<UTC time>-<scenario>)")
        self.button.on_click(self._on_click)
        self.download = server.gui.add_button(
            DOWNLOAD_LABEL, icon=viser.Icon.FILE_ZIP, disabled=True,
            hint="Download the newest record as a zip of its folder (none yet: record one)")
        self.download.on_click(self._on_download)

    @property
    def folder(self) -> pathlib.Path | None:
        """Where the recording under way (or being saved) goes."""
        return self._folder

    def _on_click(self, event) -> None:
        client = event.client
        with self._lock:
            state = self.state
        if state == "idle":
            self.start(client)
        elif state == "recording":
            self.stop(client)

    def _on_download(self, event) -> None:
        """Send the newest record to the browser that asked (a plain callback: it runs on
        viser's thread pool, the zip is made there)."""
        client = event.client
        if client is None or not self.saved:
            return
        folder = self.saved[-1]
        try:
            size = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
            if size > DOWNLOAD_MAX_BYTES:
                raise ValueError(f"{size / 2 ** 20:.0f} MB, more than the "
                                 f"{DOWNLOAD_MAX_BYTES // 2 ** 20} MB a download may be")
            data = zip_folder(folder)
        except (OSError, ValueError) as exc:
            self._notify(client, "Record not sent", f"{folder}: {exc}", "red")
            return
        client.send_file_download(f"{folder.name}.zip", data, save_immediately=True)

    # -- start / stop (any thread) -------------------------------------------------------
    def start(self, client: viser.ClientHandle | None = None) -> pathlib.Path:
        """Start recording from the loop's next tick; returns the folder it will fill."""
        with self._lock:
            if self.state != "idle":
                raise RuntimeError(f"recorder: cannot start while {self.state}")
            self.state = "recording"
            self._idle.clear()
            now = _dt.datetime.now(_dt.timezone.utc)
            folder = self._folder = record_folder(self.root, self.scenario_name, now)
            start = self._start = {"wall": time.perf_counter(), "rejected": 0,
                                   "utc": now.isoformat(timespec="seconds")}
            inbox = self._inbox = queue.Queue()
            self._abandon = threading.Event()

        def begin(loop: Loop) -> None:
            start["rejected"] = loop.guard.rejected
            start["t"] = loop.plant.time
            loop.start_recording()
            inbox.put(("meta", self._meta(loop)))

        self.runner.submit(begin)
        self._writer = threading.Thread(target=self._stream, args=(folder, inbox),
                                        name="hvfc-record-writer", daemon=True)
        self._writer.start()
        self.button.label = STOP_LABEL
        self.button.icon = viser.Icon.PLAYER_STOP
        return folder

    def _meta(self, loop: Loop) -> dict:
        meta = record_meta(loop)
        meta.update(source="page", started_utc=self._start["utc"])
        return meta

    def stop(self, client: viser.ClientHandle | None = None) -> pathlib.Path:
        """Stop recording; the record is written off the loop thread (`wait` for it)."""
        with self._lock:
            if self.state != "recording":
                raise RuntimeError(f"recorder: cannot stop while {self.state}")
            self.state = "saving"
            folder, start, inbox = self._folder, self._start, self._inbox
            self._client = client
        self.button.label = SAVING_LABEL
        self.button.disabled = True

        def end(loop: Loop) -> None:
            if not loop.recording:  # its start failed (runner.errors says why)
                inbox.put(("end", None))
                return
            tail = loop.drain_recording()
            log, events, frames = loop.stop_recording()
            run = _recorded_run(loop, log, events, frames, start)
            wall = time.perf_counter() - start["wall"]
            inbox.put(("end", (tail, self._meta(loop), log, events, frames, run, wall)))

        self.runner.submit(end)
        return folder

    def wait(self, timeout: float = 30.0) -> pathlib.Path | None:
        """Block until no recording is being saved; the newest record (None: none yet)."""
        if not self._idle.wait(timeout):
            raise TimeoutError(f"recorder: still {self.state} after {timeout} s")
        return self.saved[-1] if self.saved else None

    def close(self, timeout: float = 30.0) -> bool:
        """Save a recording still under way and wait for it (call it while the runner
        still runs: the loop thread stops the log); False if it was not saved in time
        (what was streamed stays in its folder, a partial record)."""
        with self._lock:
            recording = self.state == "recording"
        if recording:
            self.stop()
        if self._idle.wait(timeout):
            return True
        self._abandon.set()
        self.errors.append(f"record {self._folder}: not saved within {timeout} s")
        return False

    # -- the writer thread ---------------------------------------------------------------
    def _stream(self, folder: pathlib.Path, inbox: queue.Queue) -> None:
        """Append what the loop hands over to folder/stream/ every STREAM_PERIOD_S until
        the stop, then write the record."""
        stream: RecordStream | None = None
        next_drain = time.monotonic() + STREAM_PERIOD_S
        try:
            while not self._abandon.is_set():
                try:
                    kind, payload = inbox.get(timeout=max(0.0, next_drain - time.monotonic()))
                except queue.Empty:
                    self.runner.submit(lambda loop: inbox.put(("parts", loop.drain_recording())))
                    next_drain = time.monotonic() + STREAM_PERIOD_S
                    continue
                if kind == "meta":
                    stream = RecordStream(folder, payload)
                elif kind == "parts":
                    stream = self._append(stream, folder, payload)
                else:  # "end"
                    if payload is not None:
                        stream = self._append(stream, folder, payload[0])
                    if stream is not None:
                        stream.close()
                    self._finish(folder, payload)
                    return
        finally:
            if stream is not None:
                stream.close()
            with self._lock:
                self.state = "idle"
            self.button.label = RECORD_LABEL
            self.button.icon = viser.Icon.PLAYER_RECORD
            self.button.disabled = False
            self._idle.set()

    def _append(self, stream: RecordStream | None, folder, parts) -> RecordStream | None:
        """Append `parts` to the stream; a failure (a full disk) is said once, and the
        recording goes on in memory (the stop still writes the record)."""
        if stream is None:
            return None
        try:
            stream.append(*parts)
            return stream
        except Exception as exc:
            message = f"{type(exc).__name__}: {exc}"
            self.errors.append(f"record {folder}: streaming stopped: {message}")
            self._notify(None, "Record not streamed", f"{folder}: {message} (the recording "
                         f"goes on in memory, written at the stop)", "yellow")
            stream.close()
            return None

    def _finish(self, folder: pathlib.Path, payload) -> None:
        """Write the record (nothing if no tick was recorded) and tell the browser."""
        client = self._client
        log = None if payload is None else payload[2]
        if log is None or log.n == 0:
            shutil.rmtree(folder / STREAM_DIR, ignore_errors=True)
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
            self._notify(client, "Nothing recorded", "the recording stopped before the "
                         "loop's first tick (was the run paused?): no record written",
                         "yellow")
            return
        _tail, meta, log, events, frames, run, wall = payload
        try:
            metrics = _record_metrics(run, wall)
        except Exception as exc:  # the record is worth keeping without its metrics
            metrics = None
            self.errors.append(f"record {folder}: no metrics: {type(exc).__name__}: {exc}")
        try:
            write_record(folder, meta, log, events, frames, metrics)
        except Exception as exc:  # a failed save must not take the page down
            message = f"{type(exc).__name__}: {exc}"
            self.errors.append(f"record {folder}: {message}")
            self._notify(client, "Record not saved", f"{folder}: {message} (what was "
                         f"streamed is there, a partial record)", "red")
            return
        self.saved.append(folder)
        self.download.disabled = False
        seconds = log.n * float(meta["dt"])
        self._notify(client, "Record saved",
                     f"{folder.resolve()} ({seconds:.1f} s, {log.n} ticks, "
                     f"{len(frames)} camera frames); replay it with: hvfc replay {folder}",
                     "green")

    def _notify(self, client, title: str, body: str, color: str) -> None:
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            try:
                c.add_notification(title, body, auto_close_seconds=15.0, color=color)
            except Exception:  # a browser that left meanwhile
                pass
