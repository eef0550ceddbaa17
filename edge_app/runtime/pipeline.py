"""The main loop: a scheduler around the thread-free perception core
(:class:`~edge_app.runtime.perception.Perception`: frame -> detect -> embed -> track ->
groups -> target) that paces it, publishes to the outputs and serves control requests.

Two frame policies (``runtime.realtime``):
- realtime (live sources, or ``realtime: true``): a grabber thread keeps only the newest
  frame; every ``1 / rate_hz`` the loop takes it (frames it never took are counted as
  dropped). A file is replayed at its own fps.
- ordered (files by default): every frame in order, none dropped; the loop runs as fast as
  the stages allow (``pace_ordered`` holds it to rate_hz) and reports how far it trails
  the source's clock (``realtime_lag_s``).
A frame whose work (capture read + stages + publish) exceeds the period is a deadline
miss. Re-ID and training run in the target's worker threads, outputs in their own threads:
the loop never waits on either. A paced loop lets the re-ID workers start work only in its
idle window, between the end of a step and the next tick (runtime/idle_gate.py). Control requests are answered by the loop between frames.

The pieces live in their own modules: what runs (runtime/stages.py: RunRequest, Stages,
build_stages, ManualTarget), the control queue (runtime/control_queue.py), the frame policies
and pacing (runtime/frame_policy.py) and the reports (runtime/run_report.py).
"""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from typing import Optional

from edge_app.runtime.clock import REAL_CLOCK, Clock
from edge_app.runtime.control_queue import ControlQueue
from edge_app.runtime.frame_policy import SLICE_S, FramePolicy
from edge_app.runtime.grabber import LatestFrameGrabber, ReconnectPolicy
from edge_app.runtime.host import rss_mb
from edge_app.runtime.journal import RateLimit
from edge_app.runtime.outputs.privacy import blur_faces
from edge_app.runtime.outputs import close_outputs, open_outputs
from edge_app.runtime.perception import Perception
from edge_app.runtime.pose_input import PoseFreshness, open_pose_input
from edge_app.runtime.run_report import RunReport
from edge_app.runtime.stages import ManualTarget, RunRequest, Stages, build_stages, wants_pixels
from edge_app.runtime.timing import RunTiming, Stopwatch
from edge_app.sources.base import wall_stamp
from edge_app.sources.frame_check import FrameCheck
from edge_app.types import FrameResult

# re-exported: tests, the CLI's entry points, the ROS node and benches import them from here
__all__ = ["Pipeline", "RunRequest", "Stages", "ManualTarget", "build_stages", "SLICE_S"]

log = logging.getLogger(__name__)


class Pipeline(FramePolicy, RunReport):
    """One run of the main loop over one source; ``run()`` returns the timing summary."""

    def __init__(self, cfg, stages: Stages, source, outputs: list, request: RunRequest,
                 notifier=None, clock: Clock = REAL_CLOCK):
        self.cfg = cfg
        self.clock = clock
        self.rt = cfg.runtime
        self.stages = stages
        self.source = source
        self.outputs = outputs
        self.request = request
        self.notifier = notifier
        rt = cfg.runtime.realtime
        self.realtime = bool(source.is_live) if rt == "auto" else bool(rt)
        # a paced loop offers the re-ID workers its idle window (runtime/idle_gate.py)
        self.idle_gate = getattr(stages.target, "idle_gate", None) if self.realtime or self.rt.pace_ordered else None
        self.timing = RunTiming(self.rt.rate_hz, self.rt.timing_window, clock=clock.monotonic)
        self.sw = Stopwatch(self.timing, perf=clock.perf)
        self._requests = ControlQueue()
        self._running = False
        self.control = None
        self.last_result: Optional[dict] = None
        self.frame_errors = 0
        self.source_error: Optional[str] = None
        self.grabber: Optional[LatestFrameGrabber] = None
        self.rss_start = rss_mb()
        self.pose_input = open_pose_input(self.rt.pose, self.rt.zmq_auth)
        self.pose = PoseFreshness(self.rt.pose, self.pose_input)
        self.target_reset_by_restart = bool(request.restarted)
        self._snapshot: dict = {}
        self._pose_stale = False
        st = stages
        self.perception = Perception(st.detector, st.embedder, st.tracker, st.groups, st.target,
                                     positions=st.positions, sanitize=st.sanitize, want_maps=st.want_maps,
                                     timer=self.sw, pose_for=self._pose_for)
        self._error_limit = RateLimit(first=5, every=100)
        self.faces_blurred = 0
        self._retention_t = self.clock.monotonic()
        self._snapshot_t = self._timing_t = -float("inf")
        self.frame_check = FrameCheck(self.rt.adopt_size_after, max_pixels=self.rt.max_image_pixels)
        self._stream_generation = 0

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_config(cls, cfg, request: RunRequest, notifier=None, stages: Optional[Stages] = None,
                    source=None, clock: Clock = REAL_CLOCK) -> "Pipeline":
        """Open the source, build (warm) the stages, open the outputs and the control socket."""
        if source is None:
            from edge_app.runtime.late_source import PendingSource, is_live_uri
            from edge_app.sources import SourceError, open_source

            try:
                source = open_source(request.source_uri, cfg.source)
            except SourceError as e:
                if not (request.wait_for_source and is_live_uri(request.source_uri)):
                    raise
                uri, settings = request.source_uri, cfg.source
                source = PendingSource(uri, lambda: open_source(uri, settings), e)
        try:
            if stages is None:
                from edge_app.runtime.startup_status import startup_status

                with startup_status(notifier, cfg.inference):
                    stages = build_stages(cfg)
        except BaseException:
            source.close()
            raise
        try:
            meta = {"source": getattr(source, "name", request.source_uri),
                    "providers": ",".join(stages.providers())}
            from edge_app.reid.geometry import camera_to_robot

            outputs = open_outputs(cfg.outputs, request.out_dir, source.fps or cfg.runtime.rate_hz,
                                   request.save_video, request.record_path, meta, cfg.runtime,
                                   camera_to_robot(cfg.reid.transform), request.foxglove_port)
        except BaseException:
            stages.close(cfg.runtime.worker_join_timeout_s)  # the target's worker threads
            source.close()
            raise
        pipe = cls(cfg, stages, source, outputs, request, notifier, clock=clock)
        if request.control_endpoint:
            from edge_app.runtime.control import ControlServer

            rt = cfg.runtime
            try:
                pipe.control = ControlServer(request.control_endpoint, pipe.handle_control,
                                             max_bytes=rt.control_max_bytes, max_depth=rt.control_max_depth,
                                             auth=rt.zmq_auth, ipc_mode=int(rt.ipc_socket_mode, 8),
                                             ipc_group=rt.ipc_socket_group)
            except BaseException:
                pipe._shutdown()
                raise
        return pipe

    # ------------------------------------------------------------------ control

    def handle_control(self, req: dict) -> dict:
        """Called from the control thread. ``status``/``timing``: the snapshot the loop
        refreshes (never computed on request); a target command goes to the loop, which
        answers it between frames."""
        if req["cmd"] in ("status", "timing"):
            snap = self._snapshot.get(req["cmd"])
            if snap is None:
                return {"ok": False, "error": f"no {req['cmd']} yet (the loop has not started)"}
            if req["cmd"] == "status":
                snap = dict(snap, snapshot_age_s=round(time.time() - snap["snapshot_t"], 3),
                            control=self.control.stats() if self.control is not None else None,
                            control_restarts=self.control.restarts if self.control is not None else 0)
            return {"ok": True, req["cmd"]: snap}
        if not self._running:
            return {"ok": False, "error": "the pipeline is not running"}
        return self._requests.ask(req, self.rt.control_reply_timeout_s)

    def _serve_requests(self) -> None:
        self._requests.serve(self._apply)

    def _refresh_snapshot(self, now: float, force: bool = False) -> None:
        """What ``status``/``timing`` requests are answered from (built here, in the loop)."""
        if force or now - self._snapshot_t >= self.rt.control_snapshot_every_s:
            self._snapshot_t = now
            self._snapshot["status"] = dict(self.status(), snapshot_age_s=0.0, snapshot_t=time.time())
        if self.control is not None and (force or now - self._timing_t >= self.rt.control_timing_every_s):
            self._timing_t = now
            self._snapshot["timing"] = self.summary()

    def _apply(self, req: dict) -> dict:
        cmd = req["cmd"]
        target = self.stages.target
        if target is None:
            return {"ok": False, "error": "no target stage in this run"}
        if cmd == "set_target":
            target.select(int(req["id"]))
        elif cmd == "clear_target":
            target.select(None)
        self.target_reset_by_restart = False   # a target was chosen (or cleared) since the start
        last = (self.last_result or {}).get("target")
        return {"ok": True, "selected": req.get("id"), "target": last}

    # ------------------------------------------------------------------ one frame

    def _pose_for(self, frame) -> tuple:
        pose = self.pose.for_frame(frame)
        self._pose_stale = pose.stale
        return pose.pose, pose.stale

    @property
    def dropped_detections(self) -> int:
        return self.perception.dropped_detections

    def _publish(self, frame, result: FrameResult) -> None:
        t0 = self.clock.perf()
        result.timing_ms = dict(self.sw.last)
        if result.target is not None:
            # never identity for a stale pose; a follow controller must not wait for a
            # target that a restart forgot
            result.target.pose_stale = self._pose_stale
            result.target.reset_by_restart = self.target_reset_by_restart
        result.stamp = wall_stamp(frame)   # capture time on the wall clock (ROS header stamps)
        record = result.to_json()
        record["timing_ms"]["output"] = round((self.clock.perf() - t0) * 1000.0, 3)
        # realtime: never wait for an output; ordered (offline): wait a bounded time, lose nothing
        wait = 0.0 if self.realtime else self.cfg.outputs.ordered_wait_s
        shown = self._shown(frame, result)
        for o in self.outputs:
            if getattr(o, "wants_frame", False):
                o.submit(record, shown, wait)
            else:
                o.submit(record, shown.bgr if getattr(o, "wants_image", False) else None, wait)
        self.last_result = record
        self.sw.record("output", (self.clock.perf() - t0) * 1000.0)

    def _shown(self, frame, result: FrameResult):
        """The frame the outputs get: faces pixelated (outputs.blur_faces) when one keeps images."""
        o = self.cfg.outputs
        if not o.blur_faces or not any(wants_pixels(x) for x in self.outputs):
            return frame
        bgr, n = blur_faces(frame.bgr, result.detections, o.face_keypoint_conf, o.face_scale)
        self.faces_blurred += n
        return dataclasses.replace(frame, bgr=bgr)

    def _admit(self, frame) -> bool:
        """The frame check (sources/frame_check.py): a rejected frame is logged and counted."""
        if self.grabber is not None and self.grabber.stream_generation != self._stream_generation:
            self._stream_generation = self.grabber.stream_generation
            self.frame_check.reset()   # reconnected: a new stream, any size and clock
        why = self.frame_check.admit(frame)
        if why is None:
            return True
        n = sum(self.frame_check.rejected.values())
        if n <= 10 or n % 100 == 0:   # rate-limited: a broken camera must not flood the journal
            log.warning("%s: frame %s rejected (%s); %d rejected so far",
                        getattr(self.source, "name", "source"), getattr(frame, "index", "?"), why, n)
        return False

    def _process(self, frame, capture_ms: float, capture_is_work: bool) -> None:
        if not self._admit(frame):
            return
        self.sw.start_frame()
        self.sw.record("capture", capture_ms)
        t0 = self.clock.perf()
        try:
            result = self.perception.step(frame)
        except Exception as e:  # noqa: BLE001 - one bad frame is logged, counted and skipped
            self.frame_errors += 1
            self._consecutive_errors += 1
            show, n = self._error_limit.check(f"{type(e).__name__}: {e}"[:200])
            if show:   # rate-limited like rejected frames: a failing stage must not flood the journal
                log.error("frame %d (%s): processing failed: %s (%d such so far)", frame.index,
                          getattr(self.source, "name", "source"), e, n, exc_info=n <= self._error_limit.first)
            if self._consecutive_errors >= self.rt_max_errors:
                raise RuntimeError(f"{self._consecutive_errors} frames in a row failed; "
                                   f"last: {type(e).__name__}: {e}") from e
            return
        self._consecutive_errors = 0
        self._publish(frame, result)
        work_ms = (self.clock.perf() - t0) * 1000.0 + (capture_ms if capture_is_work else 0.0)
        # the source stamps t_capture on the monotonic clock (the loop's clock: a test's virtual one)
        e2e = (self.clock.monotonic() - frame.t_capture) * 1000.0 if frame.t_capture else None
        self.timing.frame_done(work_ms, e2e, media_t=frame.t)
        if self.watchdog is not None:
            self.watchdog.frame_published()

    # ------------------------------------------------------------------ the loop

    def _housekeeping(self) -> None:
        now = self.clock.monotonic()
        self._refresh_snapshot(now)
        if self.request.retention is not None and now - self._retention_t >= self.cfg.outputs.retention_check_s:
            self._retention_t = now
            try:
                self.request.retention()
            except OSError as e:
                log.error("retention failed: %s", e)
        if self.rt.log_every_s and now - self._last_log >= self.rt.log_every_s:
            self._last_log = now
            self.timing.dropped_frames = self._dropped()
            log.info("%s rss=%.0fMB", self.timing.status_line(self._workers()), rss_mb())
            if self.request.out_dir:
                self._write_timing()
        if self.notifier is not None and now - self._last_status >= self.rt.status_every_s:
            self._last_status = now
            self.notifier.status(self._status_text())

    def run(self, stop: Optional[threading.Event] = None) -> dict:
        """Process the source until it ends, ``max_frames``/``max_seconds`` or ``stop``."""
        stop = self._start(stop or threading.Event())
        paced = self.realtime or self.rt.pace_ordered
        period = 1.0 / self.rt.rate_hz
        warm_left = self.request.warmup_frames
        bar = self._progress_bar()
        try:
            self.timing.reset()
            next_tick = self.clock.monotonic()
            while not stop.is_set():
                if self._limit_reached(warm_left):
                    break
                self._serve_requests()
                t0 = self.clock.perf()
                frame = self._next_frame(stop)
                if frame is None:
                    break
                if self.idle_gate is not None:
                    self.idle_gate.close()    # the step has the cores until _pace opens it
                self._process(frame, (self.clock.perf() - t0) * 1000.0, not self.realtime)
                bar.update()
                warm_left = self._count_warmup(warm_left)
                self._housekeeping()
                if paced:
                    next_tick = self._pace(next_tick, period, stop)
        finally:
            bar.close()
            self._running = False
            summary = self._shutdown()
        return summary

    def _progress_bar(self):
        from edge_app.progress import progress

        req = self.request
        total = req.max_frames if req.max_frames else (getattr(self.source, "frame_count", 0) or None)
        return progress(total=(total + req.warmup_frames) if total else None, unit="frame",
                        desc=str(getattr(self.source, "name", req.source_uri))[-40:])

    def _start(self, stop: threading.Event) -> threading.Event:
        """Watchdog, grabber (realtime), provider probe, READY=1; the loop may begin."""
        from edge_app.runtime.systemd import Watchdog, watchdog_interval_s

        self.stop = stop
        req = self.request
        self.rt_max_errors = self.rt.max_consecutive_errors
        self._consecutive_errors = 0
        self.watchdog = None
        if self.notifier is not None:
            self.watchdog = Watchdog(self.notifier, watchdog_interval_s(), self.rt.watchdog_fraction,
                                     clock=self.clock.monotonic)
        if self.realtime:
            pace = None if self.source.is_live else self.source.fps
            policy = ReconnectPolicy(self.rt.reconnect_backoff_s, self.rt.reconnect_max_backoff_s,
                                     self.rt.reconnect_max_attempts)
            self.grabber = LatestFrameGrabber(self.source, pace_fps=pace, reconnect=policy, clock=self.clock).start()
        self._last_log = self._last_status = self.clock.monotonic()
        if self.stages.probe is not None:
            self.stages.probe.start()
        self._running = True
        self._refresh_snapshot(self.clock.monotonic(), force=True)
        if self.notifier is not None:
            self.notifier.ready(self._status_text())
        log.info("running %s: %s, %.1f Hz, providers %s", getattr(self.source, "name", req.source_uri),
                 "realtime (newest frame)" if self.realtime else "ordered (every frame)",
                 self.rt.rate_hz, self.stages.providers())
        return stop

    def _shutdown(self) -> dict:
        """Stop workers, grabber and control; flush and close outputs; write timing.json."""
        timeout = self.rt.worker_join_timeout_s
        if self.control is not None:
            self.control.close(timeout)
        if self.pose_input is not None:
            self.pose_input.close()
        if self.grabber is not None and not self.grabber.close(timeout):
            log.warning("%s: a read is still blocked after %.1f s; closing the source anyway",
                        getattr(self.source, "name", "source"), timeout)
        summary = self.summary()  # after the grabber stopped (exact drops), before the workers
        try:
            self.stages.close(timeout)
        except Exception as e:  # noqa: BLE001 - closing must go on to the outputs
            log.error("closing the stages failed: %s", e)
        try:
            self.source.close()
        except Exception as e:  # noqa: BLE001
            log.error("closing the source failed: %s", e)
        summary["outputs"] = close_outputs(self.outputs, timeout)
        if self.request.out_dir:
            self._write_timing(summary)
            if self.request.plots and self.cfg.outputs.plots:
                self._write_plots()
        log.info("done: %s", self.timing.status_line())
        return summary
