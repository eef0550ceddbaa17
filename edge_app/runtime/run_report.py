"""What a run reports: the ``status`` answer, the systemd STATUS= line, the timing summary
(``timing.json``, the ``timing`` control answer, what ``run()`` returns) and the timing plots.

:class:`RunReport` is mixed into :class:`~edge_app.runtime.pipeline.Pipeline`; it reads the
loop's state (timing, grabber, source, stages, outputs) and changes none of it.
"""
from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Optional

from edge_app.runtime.host import rss_mb

log = logging.getLogger("edge_app.runtime.pipeline")   # the loop's log, one name in the journal


class RunReport:
    """Status and summary of a :class:`~edge_app.runtime.pipeline.Pipeline` run."""


    def status(self) -> dict:
        last = self.last_result or {}
        return {"running": self._running, "frame": last.get("frame"), "t": last.get("t"),
                "frames": self.timing.frames, "hz": round(self.timing.achieved_hz, 3),
                "realtime": self.realtime, "deadline_misses": self.timing.deadline_misses,
                "dropped_frames": self._dropped(), "persons": len(last.get("persons", [])),
                "person_ids": [p["id"] for p in last.get("persons", []) if p.get("id") is not None],
                "groups": len(last.get("groups", [])), "target": last.get("target"),
                "providers": self.stages.providers(), "source": getattr(self.source, "name", ""),
                "source_lost": self.source_lost, "source_reconnects": self._reconnects(),
                "source_pending": bool(getattr(self.source, "pending", False)),
                "source_error": self._source_error_text(), "frame_errors": self.frame_errors,
                "rejected_frames": dict(self.frame_check.rejected),
                "depth_dropped": dict(self.frame_check.depth_dropped),
                "output_errors": {o.name: o.errors for o in self.outputs if getattr(o, "errors", 0)},
                "pose_stale_frames": self.pose.stale_frames, "faces_blurred": self.faces_blurred,
                "target_reset_by_restart": self.target_reset_by_restart,
                "rss_mb": round(rss_mb(), 1)}

    @property
    def source_lost(self) -> bool:
        return bool(self.grabber is not None and self.grabber.source_lost)

    def _reconnects(self) -> int:
        return 0 if self.grabber is None else self.grabber.reconnects

    def _source_error_text(self) -> Optional[str]:
        if self.source_error:
            return self.source_error
        return None if self.grabber is None else self.grabber.last_source_error


    def _status_text(self) -> str:
        tgt = (self.last_result or {}).get("target") or {}
        lost = "SOURCE LOST (reconnecting), " if self.source_lost else ""
        if getattr(self.source, "pending", False):
            lost = f"SOURCE {getattr(self.source, 'name', '')} NOT THERE YET (retrying), "
        if self.stages.warnings:
            lost = "WARNING " + "; ".join(self.stages.warnings) + " | " + lost
        return (lost + f"{self.timing.achieved_hz:.1f} Hz on {'+'.join(self.stages.providers()) or '?'}, "
                f"frame {self.timing.frames}, misses {self.timing.deadline_misses}, "
                f"target {tgt.get('state', 'none')}")

    def _dropped(self) -> int:
        if self.grabber is None:
            return 0
        return self.grabber.dropped - getattr(self, "_dropped_base", 0)

    def _workers(self) -> dict:
        w: dict = {}
        target = self.stages.target
        if target is not None and hasattr(target, "stats"):
            try:
                w.update(target.stats() or {})
            except Exception as e:  # noqa: BLE001
                w["stats_error"] = str(e)
        if self.pose_input is not None:
            w["pose_input"] = self.pose_input.stats()
        out_lag = max((o.lag for o in self.outputs), default=0)
        w["output_queue_lag"] = out_lag
        return w

    def summary(self) -> dict:
        self.timing.dropped_frames = self._dropped()
        self.timing.unreadable_frames = int(getattr(self.source, "skipped", 0))
        workers = self._workers()
        stages = {}
        for name in ("reid", "train"):  # the target workers' own timings (OCBP Table II)
            s = workers.get(f"{name}_ms")
            if isinstance(s, dict) and s.get("n"):
                stages[name] = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in s.items()}
        queues = workers.get("queues") or {}
        lag = workers.get("reid_lag_ms") or {}
        doc = self.timing.summary(workers, extra={
            "providers": self.stages.providers(),
            "sessions": self.stages.sessions(),
            "mode": "realtime" if self.realtime else "ordered",
            "source": {"name": getattr(self.source, "name", self.request.source_uri),
                       "is_live": bool(getattr(self.source, "is_live", False)),
                       "fps": getattr(self.source, "fps", None),
                       "skipped": int(getattr(self.source, "skipped", 0)),
                       "end_error": getattr(self.source, "end_error", None)},
            "frame_errors": self.frame_errors,
            "dropped_detections": self.dropped_detections,
            "source_error": self.source_error,
            "rejected_frames": dict(self.frame_check.rejected),
            "depth_dropped": dict(self.frame_check.depth_dropped),
            "source_reconnects": self._reconnects(),
            "source_lost_s": round(0.0 if self.grabber is None else self.grabber.lost_s_total, 3),
            "stages_missing": self.stages.missing,
            # how far the workers trail the loop: re-ID result age, pending training samples,
            # and the deepest output queue (frames)
            "worker_queue_lag": {"reid_lag_ms_p95": lag.get("p95"),
                                 "reid_age_frames_max": (workers.get("reid_age_frames") or {}).get("max"),
                                 "train_samples_pending": queues.get("samples_pending"),
                                 "output_frames_pending": workers.get("output_queue_lag", 0)},
            "train_steps_per_s": workers.get("train_steps_per_s"),
            "idle_gate": workers.get("idle_gate"),   # units run in the loop's idle window / forced
            "outputs": {o.name: o.stats() for o in self.outputs},
            "rss_mb_start": round(self.rss_start, 1),
            "rss_mb": round(rss_mb(), 1),
        })
        doc["stages"].update(stages)
        return doc

    def _write_timing(self, doc: Optional[dict] = None) -> None:
        path = Path(self.request.out_dir) / "timing.json"
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(doc or self.summary(), indent=1, allow_nan=False))
        os.replace(tmp, path)  # atomic: a reader never sees half a file

    def _write_plots(self) -> None:
        from edge_app.runtime.timing_plots import write_timing_plots

        try:
            for p in write_timing_plots(self.timing.samples(), self.request.out_dir, self.rt.rate_hz):
                log.info("wrote %s", p)
        except Exception as e:  # noqa: BLE001 - a plot must never cost the run's results
            log.warning("timing plots not written: %s", e)
