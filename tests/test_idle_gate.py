"""The idle gate (runtime/idle_gate.py): the re-ID workers start a unit of work only in the
main loop's idle window, never one that would run into the next step, and are not starved
when the loop gives them no window; the scheduler (runtime/pipeline.py) closes it for each
step and opens it until the next tick. Decisions run on an injected clock; the worker and
scheduler tests (marked runtime) use the real threads and the virtual clock."""
import time

import numpy as np
import pytest

from edge_app.runtime.idle_gate import Admission, IdleGate


class FakeClock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


def gate_on(clock, max_wait_s=1.0, min_share=0.1, margin=1.5):
    return IdleGate(max_wait_s, min_share, margin, clock=clock)


def test_without_a_scheduler_the_gate_is_open_for_good():
    clk = FakeClock()
    g = gate_on(clk)
    tk = g.ticket()
    for _ in range(10):
        tk.done(Admission.WINDOW, 0.5)        # even a long unit
    assert tk.decide(clk(), clk()) == (Admission.WINDOW, 0.0) and g.remaining() == float("inf")
    g.close()
    g.open()                                   # the loop ended: open for good again
    assert tk.decide(clk(), clk())[0] is Admission.WINDOW


def test_a_closed_gate_holds_a_unit_until_max_wait_then_forces_one():
    clk = FakeClock()
    g = gate_on(clk, max_wait_s=1.0)
    tk = g.ticket()
    g.close()
    since = clk()
    adm, wait_s = tk.decide(clk(), since)
    assert adm is None and wait_s == pytest.approx(1.0)
    clk.t += 0.999
    assert tk.decide(clk(), since)[0] is None
    clk.t += 0.001
    assert tk.decide(clk(), since)[0] is Admission.FORCED


def test_no_unit_starts_when_less_than_its_p95_times_margin_is_left_of_the_window():
    clk = FakeClock()
    g = gate_on(clk, margin=1.5)
    tk = g.ticket()
    for d in [0.002] * 19 + [0.004]:          # p95 of the recent units: 2.1 ms
        tk.done(Admission.WINDOW, d)
    assert tk.estimate() == pytest.approx(0.0021)
    g.close()
    g.open_for(0.100)                          # the step ended 100 ms before the next tick
    since = clk()
    assert tk.decide(clk(), since)[0] is Admission.WINDOW
    clk.t += 0.100 - 0.0032                   # 3.2 ms left >= 1.5 * 2.1 ms
    assert tk.decide(clk(), since)[0] is Admission.WINDOW
    clk.t += 0.0002                           # 3.0 ms left < 3.15 ms: wait for the next window
    adm, wait_s = tk.decide(clk(), since)
    assert adm is None and wait_s > 0.9
    g.open_for(0.0)                           # an overrun: a window of nothing
    assert tk.decide(clk(), since)[0] is None
    g.open_for(0.05)
    assert tk.decide(clk(), since)[0] is Admission.WINDOW


def test_a_starved_worker_gets_min_share_until_a_window_comes_back():
    clk = FakeClock()
    g = gate_on(clk, max_wait_s=1.0, min_share=0.1)
    tk = g.ticket()
    g.close()
    since = clk()
    clk.t += 1.0
    assert tk.decide(clk(), since)[0] is Admission.FORCED
    clk.t += 0.01
    tk.done(Admission.FORCED, 0.01)           # a 10 ms unit: the next one 90 ms after it ends
    since = clk()
    clk.t += 0.089
    assert tk.decide(clk(), since)[0] is None
    clk.t += 0.001
    assert tk.decide(clk(), since)[0] is Admission.FORCED
    clk.t += 0.01
    tk.done(Admission.FORCED, 0.01)
    g.open_for(0.1)                           # windows again: the share ends
    assert tk.decide(clk(), clk())[0] is Admission.WINDOW
    tk.done(Admission.WINDOW, 0.01)
    g.close()
    since = clk()
    clk.t += 0.5                              # past the share's pause, short of max_wait
    assert tk.decide(clk(), since)[0] is None


def test_no_share_means_one_forced_unit_per_max_wait():
    clk = FakeClock()
    g = gate_on(clk, max_wait_s=0.5, min_share=0.0)
    tk = g.ticket()
    g.close()
    tk.done(Admission.FORCED, 0.01)
    since = clk()
    clk.t += 0.49
    assert tk.decide(clk(), since)[0] is None
    clk.t += 0.01
    assert tk.decide(clk(), since)[0] is Admission.FORCED


@pytest.mark.runtime
def test_a_window_that_opens_while_the_worker_decides_is_not_missed(monkeypatch):
    """The scheduler's open_for() lands just after the worker read the closed gate and before
    it sleeps: the worker must wake for it, not sleep on (here: 30 s, the sleep's bound)."""
    import threading

    from edge_app.runtime import idle_gate

    monkeypatch.setattr(idle_gate, "MAX_SLEEP_S", 30.0)

    class RacyGate(IdleGate):
        raced = False

        def remaining(self, now=None):
            left = super().remaining(now)
            if not self.raced and threading.current_thread() is worker:
                self.raced = True
                opener = threading.Thread(target=self.open_for, args=(10.0,))
                opener.start()
                opener.join(0.5)               # it opens now, or as soon as the worker sleeps
            return left

    g = RacyGate(60.0, 0.2, 1.5)
    g.close()
    tk, stop, got = g.ticket(), threading.Event(), []
    worker = threading.Thread(target=lambda: got.append(tk.wait(stop)), daemon=True)
    worker.start()
    worker.join(10.0)
    stop.set()
    g.open()
    assert got == [Admission.WINDOW] and g.raced


# ---------------------------------------------------------------- the workers (threads)

C, GH, GW = 32, 8, 4
IMG = (480, 640, 3)


def gated_reid(max_wait_s=60.0):
    from edge_app.config import config_from_dict
    from edge_app.runtime.reid_workers import TargetReID

    cfg = config_from_dict({"reid": {"target": {"min_train_steps": 5, "min_positives": 1},
                                     "workers": {"max_train_hz": 2000.0, "train_steps_per_sample": 4},
                                     "model": {"d_model": 32}},
                            "runtime": {"idle_gate_max_wait_s": max_wait_s}})
    reid = TargetReID(cfg, embedder=None, models_dir=None)
    reid.gate.close()                          # as the scheduler does when its step starts
    return reid


def feed(reid, frames):
    from edge_app.types import Frame, Track

    rng = np.random.default_rng(0)
    tracks = [Track(id=1, box=np.array([50.0, 100, 110, 340]), score=0.9, det_index=0),
              Track(id=2, box=np.array([300.0, 100, 360, 340]), score=0.9, det_index=1)]
    maps = lambda: rng.normal(0, 1, (2, C, GH, GW)).astype(np.float32)   # noqa: E731
    reid.update(Frame(0, 0.0, np.zeros(IMG, np.uint8)), tracks, maps())
    reid.select(1)
    for k in range(frames):
        reid.update(Frame(k + 1, 0.2 * (k + 1), np.zeros(IMG, np.uint8)), tracks, maps())


def wait_for(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)
    return cond()


@pytest.mark.runtime
def test_workers_start_no_unit_while_the_gate_is_closed_and_work_once_it_opens():
    from edge_app.runtime.reid_workers import Job, PersonView

    reid = gated_reid()
    try:
        feed(reid, 4)
        view = PersonView(7, np.array([0.0, 0, 60, 240]), None, np.ones((C, GH, GW), np.float32))
        reid.score_jobs.put(Job(reid.machine.generation, 4, time.monotonic(), IMG, (view,)))
        time.sleep(0.3)                        # the workers have the samples and the job in hand
        s = reid.stats()
        assert s["train_status"]["positives_seen"] == 0 and s["train_status"]["steps"] == 0
        assert s["train_ms"]["n"] == 0 and "reid_skipped_no_weights" not in s["counters"]
        reid.gate.open_for(30.0)               # the step ended: the idle window
        assert wait_for(lambda: reid.stats()["train_status"]["steps"] >= 5)
        # the scorer ran the job: skipped for want of weights, or scored if the trainer published first
        assert wait_for(lambda: reid.counters["reid_skipped_no_weights"] + len(reid.reid_ms) == 1)
        s = reid.stats()
        assert s["idle_gate"]["train"].get("forced", 0) == 0 and s["idle_gate"]["train"]["window"] >= 5
        assert s["idle_gate"]["score"] == {"window": 1}
    finally:
        reid.close()


@pytest.mark.runtime
def test_a_worker_the_loop_gives_no_window_is_not_starved():
    reid = gated_reid(max_wait_s=0.05)        # the gate stays closed: an overrunning loop
    try:
        feed(reid, 4)
        assert wait_for(lambda: reid.stats()["train_status"]["steps"] >= 5)
        s = reid.stats()["idle_gate"]["train"]
        assert s["forced"] >= 5 and s.get("window", 0) == 0
    finally:
        reid.close()
    assert not reid.trainer_worker.alive and not reid.scorer_worker.alive


def test_replay_and_an_unpaced_run_leave_the_gate_open():
    from edge_app.config import config_from_dict
    from edge_app.runtime.reid_workers import TargetReID

    cfg = config_from_dict({"reid": {"model": {"d_model": 32}}})
    replay = TargetReID(cfg, embedder=None, models_dir=None, start=False)
    assert replay.idle_gate is None and replay.gate.remaining() == float("inf")
    off = config_from_dict({"reid": {"model": {"d_model": 32}}, "runtime": {"idle_gate": False}})
    live = TargetReID(off, embedder=None, models_dir=None)
    try:
        assert live.idle_gate is None
    finally:
        live.close()


# ---------------------------------------------------------------- the scheduler (virtual clock)

class RecordingGate(IdleGate):
    def __init__(self, vc):
        super().__init__(1.0, 0.1, 1.5, clock=vc.monotonic)
        self.vc, self.log = vc, []

    def close(self):
        self.log.append(("close", round(self.vc.monotonic(), 9)))
        super().close()

    def open_for(self, seconds):
        self.log.append(("open", round(self.vc.monotonic(), 9), round(seconds, 9)))
        super().open_for(seconds)


@pytest.mark.runtime
def test_the_paced_loop_closes_the_gate_for_each_step_and_opens_it_until_the_next_tick():
    from edge_app.runtime.pipeline import ManualTarget, Pipeline, RunRequest
    from runtime_fakes import SyntheticSource, TimedDetector, make_stages, sort_config
    from virtual_clock import VirtualClock

    cfg = sort_config(runtime={"rate_hz": 5.0, "realtime": True})
    vc = VirtualClock()
    costs = [0.05, 0.05, 0.25, 0.05, 0.05]    # the third step overruns the 200 ms period

    class Costly(TimedDetector):
        def detect(self, bgr, frame_index=-1):
            vc.sleep(costs[min(self.calls, len(costs) - 1)])
            return super().detect(bgr, frame_index)

    class GatedTarget(ManualTarget):
        idle_gate = RecordingGate(vc)

    stages = make_stages(cfg)
    stages.detector, stages.target = Costly(), GatedTarget()
    pipe = Pipeline(cfg, stages, SyntheticSource(fps=100.0, live=True, clock=vc), [],
                    RunRequest("synthetic", max_frames=5), clock=vc.clock())
    vc.call(pipe.run)
    log = GatedTarget.idle_gate.log
    kinds = [e[0] for e in log]
    # every step closes it; every step but the overrun opens it, for the rest of its period
    assert kinds == ["close", "open", "close", "open", "close", "close", "open", "close", "open"]
    opens = [e for e in log if e[0] == "open"]
    # the first frame comes 10 ms after the start (the camera), the loop's first tick
    assert [e[2] for e in opens] == pytest.approx([0.14, 0.15, 0.15, 0.15], abs=1e-6)
    for i, e in enumerate(log[:-1]):
        if e[0] == "open":                     # the next step starts at the tick, not before
            assert log[i + 1][0] == "close" and log[i + 1][1] >= e[1] + e[2] - 1e-9


def test_an_unpaced_loop_never_touches_the_gate():
    from edge_app.runtime.pipeline import ManualTarget, Pipeline, RunRequest
    from runtime_fakes import SyntheticSource, make_stages, sort_config

    cfg = sort_config(runtime={"realtime": False, "pace_ordered": False})
    gate = IdleGate(1.0, 0.1, 1.5)

    class GatedTarget(ManualTarget):
        idle_gate = gate

    stages = make_stages(cfg)
    stages.target = GatedTarget()
    pipe = Pipeline(cfg, stages, SyntheticSource(n=3), [], RunRequest("synthetic"))
    assert pipe.idle_gate is None
    pipe.run()
    assert not gate.scheduled and gate.remaining() == float("inf")


def test_the_training_cap_holds_its_rate_on_average_and_lets_held_back_steps_catch_up_once():
    from edge_app.runtime.idle_gate import next_unit_time

    min_dt, credit = 0.02, 0.2                       # 50 steps/s; one 200 ms loop period of credit
    assert next_unit_time(10.0, 10.003, min_dt, credit) == pytest.approx(10.02)   # free run: the cap
    # the gate held the trainer for a 100 ms step: the step due then and the 5 held back run at once,
    # then the cap again
    due, now, starts = 10.0, 10.1, []
    for _ in range(8):
        starts.append(max(due, now))
        now = starts[-1] + 0.003                     # a 3 ms step
        due = next_unit_time(due, now, min_dt, credit)
    assert starts[:6] == pytest.approx([10.1, 10.103, 10.106, 10.109, 10.112, 10.115])
    assert starts[6] == pytest.approx(10.12) and starts[7] - starts[6] == pytest.approx(min_dt)
    # held 1 s (an overrun): at most one period's worth catches up, never a second's
    assert next_unit_time(10.0, 11.0, min_dt, credit) == pytest.approx(10.8)
