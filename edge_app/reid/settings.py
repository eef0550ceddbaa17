"""Settings of OCBP target re-identification."""
from __future__ import annotations

from dataclasses import dataclass

from edge_app.params import ConfigError, param, section

OCBP = "OCBP paper"
OCBP_CODE = "public code"
OURS = "ours"


@dataclass
class PartSettings:
    """Six body parts (foreground, head, arms, torso, legs, feet) from keypoints and the box."""

    keypoint_conf: float = param(0.3, "a keypoint counts as seen above this confidence", min=0.0, max=1.0,
                                 source="ours (on YOLO-pose keypoint confidences)")
    margin: float = param(0.08, "part rectangles grow by this fraction of the box size on each side",
                          min=0.0, max=0.5, source="ours")
    visible_threshold: float = param(0.3, "a part with visibility below this is masked in attention",
                                     min=0.0, max=1.0, source="ours")
    # Vertical bands [top, bottom] as fractions of the box height, used when keypoints are
    # missing (e.g. the ccf crops); rough adult proportions.
    head_band: list[float] = param([0.0, 0.18], "head band without keypoints", source="anthropometry")
    arms_band: list[float] = param([0.15, 0.58], "arms band without keypoints", source="anthropometry")
    torso_band: list[float] = param([0.15, 0.55], "torso band without keypoints", source="anthropometry")
    legs_band: list[float] = param([0.5, 0.9], "legs band without keypoints", source="anthropometry")
    feet_band: list[float] = param([0.86, 1.0], "feet band without keypoints", source="anthropometry")

    def validate(self):
        for name in ("head_band", "arms_band", "torso_band", "legs_band", "feet_band"):
            b = getattr(self, name)
            if len(b) != 2 or not 0.0 <= b[0] < b[1] <= 1.0:
                raise ConfigError(f"{name}: {b!r} must be [top, bottom] with 0 <= top < bottom <= 1")


@dataclass
class MemorySettings:
    size: int = param(100, "samples per store (positives, negatives)", min=2, source=OCBP_CODE)
    delta_sim: float = param(0.75, "a new sample replaces its most similar stored sample above this "
                             "visibility-weighted part cosine similarity", min=-1.0, max=1.0, source=OCBP_CODE)
    beta: float = param(0.1, "probability that a served negative is a pseudo-negative", min=0.0, max=1.0,
                        source="OCBP paper; public code: 0.1")
    pseudo_sigma: float = param(0.01, "std of the zero-mean Gaussian pseudo-negative part features",
                                min=0.0, source="ours (public code: 0.001)")
    pseudo_negatives: bool = param(True, "serve pseudo-negatives (false: ablation; pairs wait for a real "
                                   "negative)", source=OCBP)
    managed: bool = param(True, "memory management (replace similar, evict least replaced); false = FIFO "
                          "(ablation)", source=OCBP)


@dataclass
class ModelSettings:
    """One-class body-part transformer (numpy, trained online)."""

    d_model: int = param(64, "token width after the input projection", min=8,
                         source="ours: step budget (public code: 512)")
    layers: int = param(2, "transformer encoder layers", min=1, max=8, source=OCBP_CODE)
    heads: int = param(2, "attention heads", min=1, max=16, source=OCBP_CODE)
    ffn_mult: int = param(2, "feed-forward width = ffn_mult * d_model", min=1, source="ours")
    head_hidden: int = param(32, "hidden units of the MLP on [CLS]", min=1, source="ours")
    lr: float = param(1e-3, "AdamW learning rate", min=0.0, source="ours (public code: 1e-5)")
    weight_decay: float = param(1e-2, "AdamW weight decay (decoupled)", min=0.0, source="torch AdamW default")
    betas: list[float] = param([0.9, 0.999], "AdamW betas", source="torch AdamW default")
    eps: float = param(1e-8, "AdamW epsilon", min=0.0, source="torch AdamW default")
    pos_weight: float = param(2.0, "BCE weight of the positive term", min=0.0,
                              source="ours (public code: 5.0)")
    grad_clip: float = param(1.0, "clip the global gradient norm to this (0 = off)", min=0.0,
                             source="ours (public code: 0.5)")
    init_gain: float = param(1.0, "initial weights ~ N(0, (init_gain / sqrt(fan_in))^2)", min=0.0,
                             source="LeCun normal init")
    seed: int = param(0, "seed of weight init, sample serving and pseudo-negatives", min=0)

    def validate(self):
        if self.d_model % self.heads:
            raise ConfigError(f"d_model: {self.d_model} is not divisible by heads={self.heads}")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            raise ConfigError(f"betas: {self.betas!r} must be two numbers in [0, 1)")


@dataclass
class SelectionSettings:
    mode: str = param("none", "how the target is chosen at start: by the API/CLI only, a fixed track id, "
                      "or the person nearest the image centre", choices=["none", "id", "nearest_center"])
    track_id: int = param(0, "mode 'id': the track id to follow", min=0)
    radius_m: float = param(3.0, "mode 'nearest_center': only people within this distance (m); people with "
                            "unknown depth qualify when require_depth is false", min=0.0, source="ours")
    require_depth: bool = param(False, "mode 'nearest_center': skip people whose distance is unknown")


@dataclass
class TargetSettings:
    delta_reid: float = param(0.8, "a candidate scoring above this is the target", min=0.0, max=1.0, source=OCBP)
    confirm_frames: int = param(3, "consecutive scored frames above delta_reid (and past the evidence checks) "
                                "before re-identification", min=1,
                                source="ours (OCBP paper: 1; public code: 4)")
    min_train_steps: int = param(50, "training steps before the model may re-identify", min=0,
                                 source="ours")
    min_positives: int = param(3, "positive samples received (stored or merged) before the model may "
                               "re-identify", min=1,
                               source="ours")
    exclusion: bool = param(True, "ids seen as non-target while the target was visible are never "
                            "candidates", source=OCBP)
    max_excluded: int = param(512, "exclusion list bound; the least recently seen ids go first (tracker ids "
                              "are never reused)", min=1, source=OURS)
    lost_after_s: float = param(1.0, "the target's own track may miss detections this long before the state "
                                "is 'lost' (meanwhile 'tracking', not measured; no re-ID)", min=0.0,
                                source="ours (set on PETS09-S2L1: at 5 Hz on a 7 fps video most of the target's "
                                "own-track gaps last 2-4 loop frames; a shorter grace flickers tracking/lost)")
    handover_s: float = param(5.0, "this long after the target's track ended, a new track that is the only "
                              "one not excluded inside the predicted gate (excluded tracks there clearly "
                              "farther, no untracked detection there) is the target, without the model "
                              "(0 = off)", min=0.0, source=OURS)
    exit_margin: float = param(0.02, "handover: no handover when the target was last seen within this fraction "
                               "of the image size from a border (it may have walked out; a newcomer walks in "
                               "there)", min=0.0, max=0.5, source=OURS)
    exit_tall_fraction: float = param(0.5, "exit rule (exit_margin; also births and losses at the border for the "
                                      "tracklet link and clear_candidate): the image's top and bottom count only for "
                                      "a box no taller than this fraction of the image height, the sides always (a "
                                      "taller box cut by the top or bottom is a close person the frame cuts, not one "
                                      "walking out; 1: every edge counts)", min=0.0, max=1.0, source=OURS)
    handover_max_gate_m: float = param(1.5, "handover: the predicted gate's radius grows no larger than this (m)",
                                       min=0.0, source="ours (set on PETS09-S2L1 with the demo tracker: 2.5 m "
                                       "handed the target to people crossing its path 1.6-1.9 m off)")
    occluder_ratio: float = param(1.5, "gate handover, tracklet link and model re-identification: a track born "
                                  "within occluder_s of the loss with a box taller (wider, where both are cut by the "
                                  "image's top or bottom) than this times the target's recent boxes is someone "
                                  "nearer the camera (the person who "
                                  "stepped in front of the target and hid it: at 1 m such a person stands inside any "
                                  "gate around the target), not the target (0: off)", min=0.0, source=OURS)
    occluder_s: float = param(5.0, "occluder_ratio: tracks born up to this long after the loss are judged, on the "
                              "box they were born with (= handover_s)", min=0.0, source=OURS)
    handover_frames: int = param(2, "handover: frames in a row the same new track passes the gate checks",
                                 min=1, source=OURS)
    handover_clearance_m: float = param(1.0, "handover: an excluded track inside the gate must stand at least "
                                        "this much farther from the prediction than the new track (m)",
                                        min=0.0, source=OURS)
    handover_speed_error_mps: float = param(1.0, "predicted gate: radius gate_margin_m + this * time lost "
                                            "around the target's constant-velocity prediction (m/s)", min=0.0,
                                            source="ours (walkers change speed/heading ~1 m/s within 1-3 s)")
    velocity_window_s: float = param(1.0, "predicted gate: the target's velocity from its positions over the "
                                     "last this many seconds it was seen", min=0.0, source=OURS)
    plausibility: bool = param(True, "re-identify only a candidate standing where the target can be after "
                               "being lost t s", source=OURS)
    max_speed_mps: float = param(2.0, "plausibility: fastest walking speed (m/s)", min=0.0,
                                 source="ours (brisk walking 1.4-2 m/s)")
    gate_margin_m: float = param(0.5, "plausibility: reach at t = 0 (m)", min=0.0, source=OURS)
    person_height_m: float = param(1.7, "plausibility without depth: box height (m) that converts pixels",
                                   min=0.1, source="anthropometry")
    calibration: bool = param(True, "re-identify only a candidate whose descriptor is nearer the target's "
                              "gallery than anyone else's by calib_margin", source=OURS)
    calib_margin: float = param(0.0, "calibration: cosine margin over the nearest other person (0: nearer the "
                                "target's gallery than anyone else's; the track-level evidence decides)", min=-2.0,
                                max=2.0, source=OURS)
    handover_heading_error_mps: float = param(1.0, "handover: the new track's own velocity (the tracker's) may differ "
                                              "from the target's last velocity by at most this (m/s)", min=0.0,
                                              source="ours (walkers change speed/heading ~1 m/s within 1-3 s)")
    handover_close_margin: float = param(0.1, "handover and link: an excluded track nearer than "
                                         "handover_clearance_m, another hidden person who could be the new track, "
                                         "or the target's own track still kept by the tracker are tolerated when the "
                                         "new track's descriptor is at least this much nearer the target's gallery "
                                         "than anyone else's (needs calibration)",
                                         min=-2.0, max=2.0, source=OURS)
    handover_margin: float = param(0.0, "calibration of a handover: the new track's descriptor must be at least "
                                   "this much nearer the target's gallery than anyone else's (a guard against a "
                                   "tracker's id swap; the gate decides)", min=-2.0, max=2.0,
                                   source="ours (set on PETS09-S2L1: -0.1 let a wrong handover through)")
    link_s: float = param(5.0, "tracklet link: up to this long after the tracker dropped the target's track (its "
                          "max age after the last sighting), the one new track born within reach of the last "
                          "sighting (gate_margin_m + max_speed_mps * gap), with no other birth there and no other "
                          "hidden person who could be there, is the target (0 = off)", min=0.0,
                          source="ours (as handover_s, counted from the track's end)")
    appearance_overrule: bool = param(True, "with calibration, a new track whose descriptor is nearer the target's "
                                      "gallery than anyone else's by handover_close_margin overrules the tracker "
                                      "(a track born while the tracker kept the target's own: gate handover and "
                                      "link) and a hidden competitor (gate handover); false: those always block",
                                      source=OURS)
    motion_in_grace: bool = param(True, "gate handover and tracklet link also during the grace (lost_after_s), where "
                                  "the tracker still keeps the target's track: only a new track that clearly looks like "
                                  "the target can pass then (appearance_overrule, needs calibration)", source=OURS)
    motion_min_sightings: int = param(2, "gate handover and tracklet link: only for a target seen in at least this "
                                      "many frames (one sighting has no velocity: the gate predicts it standing, "
                                      "and a track that flashed once at a border may be anyone)", min=1,
                                      source=OURS)
    track_min_frames: int = param(10, "track-level evidence: a model re-identification needs the candidate's track "
                                  "scored at least this many frames since the target was selected (2 s at 5 Hz)",
                                  min=1, source=OURS)
    track_high_share: float = param(0.9, "track-level evidence: and at least this share of its scored frames above "
                                    "delta_reid (one run of high scores after low ones is not enough)", min=0.0,
                                    max=1.0, source=OURS)
    track_calibration: bool = param(True, "track-level evidence: the calibration margin is the mean over the "
                                    "candidate track's scored frames (at least calib_margin), not each frame's "
                                    "(false: every frame of the confirm_frames streak must reach calib_margin)",
                                    source=OURS)
    confirm_during_evidence: bool = param(True, "track-level evidence: the confirm_frames streak runs while the track's "
                                          "evidence accumulates, both asked on the deciding frame (false: the streak "
                                          "starts once the track-level evidence holds)", source=OURS)
    clear_candidate: bool = param(True, "track-level evidence: a track born inside the image (not at a border) after "
                                  "the target's last sighting, above delta_reid in every scored frame while no other "
                                  "candidate was, needs only the confirm_frames streak, not track_min_frames (nobody "
                                  "competes)", source=OURS)
    clear_gate: bool = param(True, "clear_candidate only for a track born inside the target's gate at its birth "
                             "(gate_margin_m + handover_speed_error_mps * time lost, at most handover_max_gate_m) "
                             "around its last sighting or its constant-velocity walk (false: anywhere inside "
                             "the image)", source=OURS)
    model_after_exit: bool = param(False, "a model re-identification also after the target was last seen at the "
                                   "image border (exit_margin): people walking in there are strangers the model "
                                   "was never trained against", source=OURS)
    centred: bool = param(True, "calibration: remove the mean descriptor of everyone seen before the cosine",
                          source=OURS)
    gallery_size: int = param(100, "calibration: descriptors kept of the target and of the others",
                              min=1, source=OURS)
    link_margin: float = param(0.1, "calibration of a tracklet link (a track born after the tracker dropped the "
                               "target's): its descriptor must be at least this much nearer the target's gallery "
                               "than anyone else's (a birth seconds later anywhere within walking reach needs "
                               "clear appearance; 0.1 = handover_close_margin)", min=-2.0, max=2.0, source=OURS)
    birth_hint: bool = param(True, "while the target is lost (after the grace), the tracker may start a track "
                             "from a detection its birth rule refuses (the appearance tracker's birth_quantile) "
                             "where the target could be: near its last sighting (the plausibility reach "
                             "gate_margin_m + max_speed_mps x time missing, at most birth_hint_max_m); not after "
                             "it was last seen at the image border unless model_after_exit (nothing could "
                             "re-identify it there)", source=OURS)
    birth_hint_max_m: float = param(1.5, "birth hint: the reach around the last sighting grows no larger than this "
                                    "(m): a person hidden for long is behind something near where it vanished, and "
                                    "a wider region lets strangers' low-scored detections start tracks (1.5 = "
                                    "handover_max_gate_m)", min=0.0, source=OURS)
    own_jump_ratio: float = param(0.5, "the target's own track matched again after a missed frame is suspect "
                                  "(shown unmatched until it stands in the target's gate again) when another "
                                  "hidden track's predicted position is nearer the detection than this times "
                                  "the target's (the tracker's ID switch after a coast; 0: off)", min=0.0,
                                  source=OURS)
    own_suspect_candidate: bool = param(True, "a suspect own track (own_jump_ratio) is also scored as an ordinary "
                                        "model candidate under the full track-level evidence (born before the loss: "
                                        "never a clear_candidate) and is the target's again when re-identified "
                                        "(false: only the gate takes it back, within handover_s; a false alarm with "
                                        "someone hidden nearby for longer is a loss for good)", source=OURS)


@dataclass
class TransformSettings:
    """Camera -> robot base (static extrinsics) and the target's Kalman filter."""

    camera_translation: list[float] = param([0.0, 0.0, 1.2], "camera optical centre in the robot base "
                                            "frame (m)", source="ours (a service robot's camera 1.2 m high)")
    camera_rpy_deg: list[float] = param([-90.0, 0.0, -90.0], "camera optical frame orientation in the base "
                                        "frame, roll-pitch-yaw (deg); the default is REP-103 optical -> base",
                                        source="REP 103")
    process_accel: float = param(1.0, "target filter: white-noise acceleration std (m/s^2)", min=0.0,
                                 source="ours (a walking person)")
    measurement_std: float = param(0.15, "target filter: position measurement std (m)", min=0.0,
                                   source="ours (RGB-D depth noise at 1-4 m)")
    max_coast_s: float = param(3.0, "stop publishing the filtered position after this long unmeasured",
                               min=0.0, source="ours")

    def validate(self):
        if len(self.camera_translation) != 3 or len(self.camera_rpy_deg) != 3:
            raise ConfigError("camera_translation and camera_rpy_deg need 3 numbers each")


@dataclass
class WorkerSettings:
    sample_queue: int = param(8, "bounded queue of samples to the trainer (oldest dropped)", min=1)
    train_steps_per_sample: int = param(4, "training steps run per new sample", min=1, source="ours")
    max_train_hz: float = param(50.0, "upper bound of training steps per second (with the loop's idle "
                                "gate, runtime.idle_gate: on average over a loop period, the steps held "
                                "back during the loop's step run in its idle window)", min=0.1,
                                source="ours (leaves CPU to the main loop)")
    snapshot_every: int = param(5, "publish a weight snapshot every N steps", min=1)
    blas_threads: int = param(1, "BLAS / ORT threads in each worker", min=1)
    restart_backoff_s: float = param(0.5, "first restart delay of a dead worker (doubles, max 30 s)", min=0.0)
    scorer: str = param("numpy", "re-ID scoring backend (bench/reid.py measures both)",
                        choices=["numpy", "onnxruntime"])


@dataclass
class ReIDSettings:
    enabled: bool = param(True, "run target re-identification")
    parts: PartSettings = section(PartSettings, "body-part regions and visibility")
    memory: MemorySettings = section(MemorySettings, "memory manager (two stores)")
    model: ModelSettings = section(ModelSettings, "one-class body-part transformer")
    selection: SelectionSettings = section(SelectionSettings, "target selection")
    target: TargetSettings = section(TargetSettings, "target state machine")
    transform: TransformSettings = section(TransformSettings, "3-D target in the map frame")
    workers: WorkerSettings = section(WorkerSettings, "training and re-ID worker threads")
    ccf_train_steps: int = param(300, "`edge-app eval target --ccf`: total training steps on moments 1-10 "
                                 "(samples arrive one by one, train_steps_per_sample after each, then the "
                                 "rest)", min=1, source="ours")
