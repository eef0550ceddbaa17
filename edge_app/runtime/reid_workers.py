"""Target re-ID at run time: the state machine in the main loop, training and scoring in workers.

The main loop calls :meth:`TargetReID.update` once per frame; it never waits: samples go
to the trainer through a bounded queue (the oldest is dropped), scoring jobs through a
one-slot mailbox (the latest wins), and results come back the same way. The trainer owns
the memory manager and the online weights and publishes immutable snapshots; the scorer
reads the newest snapshot of the current generation. A worker that dies is restarted
with doubling back-off; meanwhile ``stats()['degraded']`` is true and no re-ID happens
(the target is kept while visible, never replaced by a guess).
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
from pathlib import Path
from typing import Optional

import numpy as np

from edge_app.reid.birth_hint import birth_hint
from edge_app.reid.geometry import TargetGeometry, pose_from_message
from edge_app.reid.memory import MemoryManager
from edge_app.reid.ocbp import OnlineTrainer, OnnxScorer, Weights
from edge_app.reid.parts import finite_sample, part_features
from edge_app.reid.target import LOST, TargetSelectionError, TargetStateMachine  # noqa: F401 (re-export)
from edge_app.reid.target_filter import TargetFilter
from edge_app.runtime.idle_gate import IdleGate, next_unit_time
from edge_app.runtime.reid_jobs import Job, PersonView, _TrainState, track_lifetime_s  # noqa: F401 (re-export)
from edge_app.runtime.worker_threads import BoundedQueue, Mailbox, Worker, cap_blas_threads
from edge_app.types import Frame, TargetState

log = logging.getLogger(__name__)
TIMINGS_KEPT = 200


class TargetReID:
    """The facade the main loop calls once per frame (see module doc)."""

    def __init__(self, cfg, embedder=None, models_dir: Optional[str | Path] = None, start: bool = True):
        self.cfg = cfg
        self.s = cfg.reid
        self.embedder = embedder
        self.machine = TargetStateMachine(self.s, track_lifetime_s(cfg.tracking))
        self.geometry = TargetGeometry(self.s.transform)
        self.filter = TargetFilter(self.s.transform)
        self.samples = BoundedQueue(self.s.workers.sample_queue)
        self.score_jobs = Mailbox()
        self.results = Mailbox()
        self._weights: Optional[Weights] = None     # replaced atomically by the trainer
        self._train_status = {"generation": -1, "positives": 0, "negatives": 0, "positives_seen": 0, "steps": 0}
        self._lock = threading.Lock()               # guards select() vs update()
        self.counters = collections.Counter()
        self.train_ms = collections.deque(maxlen=TIMINGS_KEPT)
        self.reid_ms = collections.deque(maxlen=TIMINGS_KEPT)
        self.reid_lag_ms = collections.deque(maxlen=TIMINGS_KEPT)      # job submitted -> result applied
        self.reid_ready_ms = collections.deque(maxlen=TIMINGS_KEPT)    # job submitted -> result ready
        self.reid_age_frames = collections.deque(maxlen=TIMINGS_KEPT)  # frames from the job to its use
        self._step_times = collections.deque(maxlen=TIMINGS_KEPT)
        self._last_tracks: list = []
        self._measured_t: Optional[float] = None
        self._onnx = None
        self._sync: Optional[_TrainState] = None    # replay mode (start=False): run_workers_once
        self._started = start
        if self.s.workers.scorer == "onnxruntime":
            self._onnx = self._onnx_scorer(models_dir)
        rt = self.cfg.runtime
        # open until a paced scheduler uses it (pipeline.py): replay and tests run ungated
        self.gate = IdleGate(rt.idle_gate_max_wait_s, rt.idle_gate_min_share, rt.idle_gate_margin)
        self._train_ticket, self._score_ticket = self.gate.ticket(), self.gate.ticket()
        nice = rt.background_nice
        self.trainer_worker = Worker("reid-train", self._train_loop, self.s.workers.restart_backoff_s, nice)
        self.scorer_worker = Worker("reid-score", self._score_loop, self.s.workers.restart_backoff_s, nice)
        if start:
            self.trainer_worker.start()
            self.scorer_worker.start()

    def _onnx_scorer(self, models_dir) -> OnnxScorer:
        from dataclasses import replace

        from edge_app.inference.session import create_session

        if models_dir is None:
            raise ValueError("reid.workers.scorer=onnxruntime needs models_dir (the exported 'ocbp' graph)")
        inf = replace(self.cfg.inference, providers=["cpu"], intra_op_threads=self.s.workers.blas_threads)
        sess, _, entry = create_session(models_dir, "ocbp", inf)
        m = self.s.model
        for key in ("d_model", "layers", "heads", "ffn_mult", "head_hidden"):
            if entry.meta.get(key) != getattr(m, key):
                raise ValueError(f"{entry.path}: exported with {key}={entry.meta.get(key)} but reid.model.{key}="
                                 f"{getattr(m, key)}; re-run `edge-app export`")
        # parts are pooled from the embedder's feature map: the graph must take that width
        map_shape = getattr(self.embedder, "map_shape", None)
        if map_shape is not None and entry.meta.get("in_dim") != map_shape[0]:
            raise ValueError(f"{entry.path}: exported for {entry.meta.get('in_dim')}-d parts but the embedder's "
                             f"feature map has {map_shape[0]} channels; re-run `edge-app export`")
        return OnnxScorer(sess)

    # ------------------------------------------------------------------ main loop side
    def select(self, track_id: Optional[int]) -> None:
        """Follow ``track_id`` (None: nobody). Raises TargetSelectionError for an unknown id."""
        with self._lock:
            self.machine.select(track_id, self._last_tracks)
            self.filter.reset()
            self._measured_t = None

    @property
    def idle_gate(self) -> Optional[IdleGate]:
        """The gate a paced scheduler closes during its step (None: threads off or gate off)."""
        return self.gate if self._started and self.cfg.runtime.idle_gate else None

    def model_ready(self) -> bool:
        w = self._weights
        st = self._train_status
        t = self.s.target
        return (w is not None and w.generation == self.machine.generation and st["generation"] == w.generation
                and w.steps >= t.min_train_steps and st["positives_seen"] >= t.min_positives
                and (self.scorer_worker.alive or not self._started))

    def birth_hint(self, t: float, image_shape):
        """Where the missing target could be, for the tracker's births in the frame at ``t``
        (edge_app.reid.birth_hint; None: nowhere). Called before the frame's tracker update."""
        with self._lock:
            return birth_hint(self.machine, t, image_shape)

    def update(self, frame: Frame, tracks: list, feature_maps: Optional[np.ndarray] = None,
               robot_pose=None, pose_stale: bool = False,
               descriptors: Optional[np.ndarray] = None, boxes: Optional[np.ndarray] = None) -> TargetState:
        """One frame: state machine, jobs for the workers, the target's map position.

        ``feature_maps`` [N, C, h, w] are the embedder's maps of this frame's detections
        (``Track.det_index`` rows); without them the workers embed crops themselves.
        ``descriptors`` [N, D]: the embedder's descriptors of the same rows (the
        calibration check; without them it cannot vouch for a candidate); ``boxes`` [N, 4]
        their boxes (a handover needs the new track to be alone among them).
        ``robot_pose``: T_map_robot (4x4 or a pose message), None = identity (the robot
        frame is the map); ``pose_stale``: the pose is too old or missing, so there is no
        map position this frame (null, never the robot frame) and the map filter only predicts."""
        if self._started:
            self.trainer_worker.supervise(self._on_trainer_restart)
            self.scorer_worker.supervise()
        with self._lock:
            self._last_tracks = list(tracks)
            res = self.results.take()
            m = self.machine
            pose = None if robot_pose is None or pose_stale else pose_from_message(robot_pose)
            in_map = self._in_map(tracks, pose, pose_stale)
            if res is not None:
                gen, t_submit, scores, job_frame = res
                self.reid_lag_ms.append((time.monotonic() - t_submit) * 1000.0)
                self.reid_age_frames.append(frame.index - job_frame)
                m.apply_scores(gen, scores, in_map, descriptors, t=frame.t)
            plan = m.step(in_map, frame.bgr.shape, self.model_ready(), t=frame.t, descriptors=descriptors,
                          workers_ok=not self._degraded(), boxes=boxes, camera_tracks=tracks)
            by_id = {t.id: t for t in tracks}
            self._submit(plan, frame, by_id, feature_maps)
            target = by_id.get(m.target_id) if m.target_id is not None else None
            # a suspect own track (reid.own_track: matched onto someone else) is no measurement
            measured = target is not None and target.det_index is not None and target.id != m.guard.suspect
            xyz_map = None
            if measured and target.xyz is not None and not pose_stale:
                xyz_map = self.geometry.to_map(target.xyz, pose)
            if measured:
                self._measured_t = frame.t
            pos = vel = None
            if m.target_id is not None:
                pos, vel = self.filter.step(frame.t, xyz_map)
            f = self.filter
            coast = None if f.t_measured is None else max(frame.t - f.t_measured, 0.0)
            return TargetState(id=m.target_id if m.state != LOST else None,
                               state=m.state, score=m.score,
                               xyz_map=None if pos is None or pose_stale else pos.tolist(),
                               velocity_map=None if vel is None or pose_stale else vel.tolist(),
                               degraded=self._degraded(), generation=m.generation,
                               measured=bool(measured), last_measured_t=self._measured_t if m.target_id else None,
                               covariance_map=None if pos is None or pose_stale else f.p[:3, :3].tolist(),
                               predicted_s=None if pos is None or coast is None else coast,
                               max_coast_s=self.s.transform.max_coast_s)

    def _in_map(self, tracks: list, pose, pose_stale: bool) -> list:
        """The tracks as the state machine sees them: positions in the map frame, so that the
        gate, the plausibility reach and the tracklet link measure where people are, not where
        they are from a robot that moved or turned while the target was hidden. Without a
        pose (``pose_stale``) a frame has no metric positions (the machine uses foot points)."""
        out = []
        for t in tracks:
            xyz = None if pose_stale or t.xyz is None else self.geometry.to_map(t.xyz, pose)
            out.append(t if xyz is None and t.xyz is None else dataclasses.replace(t, xyz=xyz))
        return out

    def _submit(self, plan, frame: Frame, by_id: dict, feature_maps) -> None:
        """This frame's training sample and scoring job, to the workers."""
        shape = tuple(frame.bgr.shape)
        need_pixels = feature_maps is None
        if plan.sample is not None:
            tid, positive = plan.sample
            view = self._view(by_id[tid], feature_maps)
            if view is not None:
                self.samples.put(Job(plan.generation, frame.index, time.monotonic(), shape, (view,),
                                     positive, frame.bgr.copy() if need_pixels else None))
        if plan.candidates:
            views = tuple(v for v in (self._view(by_id[i], feature_maps) for i in plan.candidates)
                          if v is not None)
            if views:
                self.score_jobs.put(Job(plan.generation, frame.index, time.monotonic(), shape, views,
                                        False, frame.bgr.copy() if need_pixels else None))

    def _degraded(self) -> bool:
        """A worker is down (replay mode has no threads: never degraded)."""
        return self._started and not (self.trainer_worker.alive and self.scorer_worker.alive)

    def _view(self, track, feature_maps) -> Optional[PersonView]:
        fmap = None
        if feature_maps is not None:
            if track.det_index is None or track.det_index >= len(feature_maps):
                self.counters["no_feature_map"] += 1
                return None
            fmap = np.array(feature_maps[track.det_index], np.float32)  # private copy
        elif self.embedder is None:
            self.counters["no_features"] += 1
            return None
        kp = None if track.keypoints is None else np.array(track.keypoints, np.float32)
        return PersonView(track.id, np.array(track.box, np.float64), kp, fmap)

    # ------------------------------------------------------------------ workers
    def _parts(self, job: Job) -> list:
        """(track id, feats [6, C], vis [6]) for each person of ``job``; bad ones dropped + counted."""
        maps = [p.feature_map for p in job.people]
        if any(m is None for m in maps):
            boxes = np.stack([p.box for p in job.people])
            _, emb = self.embedder.embed(job.bgr, boxes, want_maps=True)
            maps = list(emb)
        out = []
        for p, m in zip(job.people, maps):
            feats, vis = part_features(m, p.box, p.keypoints, job.image_shape, self.s.parts)
            if finite_sample(feats, vis):
                out.append((p.track_id, feats, vis))
            else:
                self.counters["samples_dropped_nonfinite"] += 1
        return out

    def _on_trainer_restart(self) -> None:
        self.counters["trainer_restarts"] += 1

    def _train_ingest(self, st: "_TrainState", jobs: list) -> None:
        """New samples into the memory of their generation (a new target starts over)."""
        ws = self.s.workers
        for job in jobs:
            if job.generation != self.machine.generation:
                continue                          # queued before the target changed: forgotten with it
            if job.generation != st.generation or st.memory is None:   # a new target: start over
                st.generation, st.pending, st.seen = job.generation, 0, 0
                st.memory = MemoryManager(self.s.memory, np.random.default_rng(self.s.model.seed))
                st.trainer = None
            for _, feats, vis in self._parts(job):
                st.memory.add(feats, vis, job.positive)
                st.seen += int(job.positive)
                st.pending += ws.train_steps_per_sample
                if st.trainer is None:
                    st.trainer = OnlineTrainer(feats.shape[1], self.s.model, generation=st.generation)
            self._train_status = {"generation": st.generation, "positives": len(st.memory.positives),
                                  "negatives": len(st.memory.negatives), "positives_seen": st.seen,
                                  "steps": st.trainer.steps if st.trainer else 0}

    def _forget(self, st: "_TrainState") -> None:
        """The target was cleared or changed: its samples and weights (biometric: appearance
        features of one person) are dropped now, not when a next target's first sample comes."""
        st.memory, st.trainer, st.pending, st.seen = None, None, 0, 0
        self._weights = None
        self.counters["targets_forgotten"] += 1

    def _train_one(self, st: "_TrainState") -> Optional[float]:
        """One training step on the next pair; its duration (s), or None when there is
        nothing to train on. Publishes a snapshot every ``snapshot_every`` steps and when
        the pending steps are done."""
        if st.pending <= 0 or st.trainer is None:
            return None
        pair = st.memory.next_pair()
        if pair is None:
            st.pending = 0
            return None
        t0 = time.perf_counter()
        loss = st.trainer.step(pair.pos_feats, pair.pos_vis, pair.neg_feats, pair.neg_vis)
        dt = time.perf_counter() - t0
        self.train_ms.append(dt * 1000.0)
        self._step_times.append(time.monotonic())
        st.pending -= 1
        if loss is None:
            self.counters["train_diverged"] += 1
        if st.trainer.steps % self.s.workers.snapshot_every == 0 or st.pending == 0:
            self._weights = st.trainer.snapshot()
            self._train_status = dict(self._train_status, steps=st.trainer.steps)
        return dt

    def _train_loop(self, stop: threading.Event) -> None:
        cap_blas_threads(self.s.workers.blas_threads)
        st = _TrainState()
        min_dt = 1.0 / self.s.workers.max_train_hz
        credit = 1.0 / self.cfg.runtime.rate_hz     # the steps one loop step may hold back
        ticket = self._train_ticket
        due = time.monotonic()
        while not stop.is_set():
            jobs = self.samples.drain(timeout=0.05 if st.pending == 0 else None)
            if st.memory is not None and st.generation != self.machine.generation:
                self._forget(st)
            if not jobs and (st.pending <= 0 or st.trainer is None):
                continue
            admission = ticket.wait(stop)     # one unit: the new samples' parts and one step
            if admission is None:
                return
            t0 = time.perf_counter()
            self._train_ingest(st, jobs)
            dt = self._train_one(st)
            ticket.done(admission, time.perf_counter() - t0)
            if dt is not None and self.gate.scheduled:   # max_train_hz on average: the steps a
                now = time.monotonic()                     # closed gate held back run in the window
                due = next_unit_time(due, now, min_dt, credit)
                if due > now:
                    stop.wait(due - now)
            elif dt is not None and dt < min_dt:
                stop.wait(min_dt - dt)

    def _score_job(self, job: Job) -> None:
        w = self._weights
        if w is None or w.generation != job.generation:
            self.counters["reid_skipped_no_weights"] += 1
            return
        t0 = time.perf_counter()
        parts = self._parts(job)
        if not parts:
            return
        ids = [p[0] for p in parts]
        feats = np.stack([p[1] for p in parts])
        vis = np.stack([p[2] for p in parts])
        probs = self._onnx.score(w, feats, vis) if self._onnx is not None else w.score(feats, vis)
        self.reid_ms.append((time.perf_counter() - t0) * 1000.0)
        # the lag is measured from the job's submission (monotonic clock)
        self.reid_ready_ms.append((time.monotonic() - job.t_submit) * 1000.0)
        self.results.put((job.generation, job.t_submit, {i: float(p) for i, p in zip(ids, probs)}, job.frame))

    def _score_loop(self, stop: threading.Event) -> None:
        cap_blas_threads(self.s.workers.blas_threads)
        ticket = self._score_ticket
        while not stop.is_set():
            job = self.score_jobs.take(timeout=0.05)
            if job is None:
                continue
            admission = ticket.wait(stop)
            if admission is None:
                return
            job = self.score_jobs.take() or job    # a newer frame's job came while it waited
            t0 = time.perf_counter()
            self._score_job(job)
            ticket.done(admission, time.perf_counter() - t0)

    def run_workers_once(self) -> int:
        """Replay (no threads, ``start=False``): what the workers do between two loop frames
        at ``runtime.rate_hz``: take the new samples, run the pending training steps up to
        ``max_train_hz / rate_hz``, score the latest job (its result is applied at the next
        frame's update, as a live result that took less than a frame). Returns the steps run."""
        if self._sync is None:
            self._sync = _TrainState()
        self._train_ingest(self._sync, self.samples.drain())
        budget = max(int(self.s.workers.max_train_hz / self.cfg.runtime.rate_hz), 1)
        steps = 0
        while steps < budget and self._train_one(self._sync) is not None:
            steps += 1
        job = self.score_jobs.take()
        if job is not None:
            self._score_job(job)
        return steps

    # ------------------------------------------------------------------ report / stop
    def stats(self) -> dict:
        def summary(xs):
            a = np.array(list(xs), np.float64)
            if not a.size:
                return {"n": 0}
            # the columns of the loop's stages (and OCBP Table II: mean, min, max, std)
            return {"n": int(a.size), "mean": float(a.mean()), "std": float(a.std()), "min": float(a.min()),
                    "p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)),
                    "p99": float(np.percentile(a, 99)), "max": float(a.max())}

        times = list(self._step_times)
        rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else 0.0
        return {
            "state": self.machine.state, "target_id": self.machine.target_id,
            "generation": self.machine.generation, "excluded": sorted(self.machine.excluded),
            "model_ready": self.model_ready(),
            "degraded": self._degraded(),
            "train_ms": summary(self.train_ms), "reid_ms": summary(self.reid_ms),
            "reid_lag_ms": summary(self.reid_lag_ms), "train_steps_per_s": rate,
            "reid_ready_ms": summary(self.reid_ready_ms), "reid_age_frames": summary(self.reid_age_frames),
            "idle_gate": {"scheduled": self.gate.scheduled, "windows": self.gate.windows,
                          "train": dict(self._train_ticket.counts), "score": dict(self._score_ticket.counts),
                          "train_unit_p95_ms": self._train_ticket.estimate() * 1000.0,
                          "score_unit_p95_ms": self._score_ticket.estimate() * 1000.0},
            "train_status": dict(self._train_status),
            "workers": {w.name: {"alive": w.alive, "restarts": w.restarts, "last_error": w.last_error}
                        for w in (self.trainer_worker, self.scorer_worker)},
            "queues": {"samples_pending": len(self.samples), "samples_dropped": self.samples.dropped,
                       "reid_jobs_overwritten": self.score_jobs.overwritten},
            "counters": dict(self.counters), "reidentifications": self.machine.reidentifications,
        }

    def close(self, timeout: float = 2.0) -> None:
        for w in (self.trainer_worker, self.scorer_worker):
            w.stop.set()
        self.gate.open()   # wakes a worker held at the gate
        end = time.monotonic() + timeout
        for w in (self.trainer_worker, self.scorer_worker):
            if w.thread is not None:
                w.thread.join(max(end - time.monotonic(), 0.0))
