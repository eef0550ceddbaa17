"""Settings of the person trackers (one section per tracker, plus shared keys)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from edge_app.params import ConfigError, param, section
from edge_app.config_renames import renamed, replaced


@dataclass
class SortSettings:
    max_age: int = param(1, "frames a track coasts unmatched before deletion", min=0, source="SORT paper")
    min_hits: int = param(3, "consecutive hits before a track is reported (the first min_hits frames "
                          "of a run report every matched track)", min=0, source="SORT paper")
    iou_threshold: float = param(0.3, "minimum IoU to match", min=0.0, max=1.0, source="SORT paper")


@dataclass
class ByteTrackSettings:
    RENAMED: ClassVar[tuple] = (
        renamed("max_lost", "max_lost_s", old_unit="frames", new_unit="s", times="frame_period_s"),
    )
    high_threshold: float = param(0.6, "detections at or above this score enter the first association",
                                  min=0.0, max=1.0, source="ByteTrack paper (tau_high)")
    low_threshold: float = param(0.1, "detections between this and high_threshold enter the second "
                                 "association only; below it they are discarded",
                                 min=0.0, max=1.0, source="ByteTrack paper/code (0.1)")
    new_track_threshold: float = param(0.7, "an unmatched detection starts a track only at or above this "
                                       "score", min=0.0, max=1.0,
                                       source="ByteTrack code (track_thresh + 0.1)")
    first_iou_threshold: float = param(0.2, "minimum (score-fused) IoU in the first association",
                                       min=0.0, max=1.0, source="ByteTrack code (match_thresh 0.8 on 1-IoU)")
    second_iou_threshold: float = param(0.5, "minimum IoU in the second (low-score) association",
                                        min=0.0, max=1.0, source="ByteTrack code (0.5 on 1-IoU)")
    unconfirmed_iou_threshold: float = param(0.3, "minimum IoU matching a one-frame-old track",
                                             min=0.0, max=1.0, source="ByteTrack code (0.7 on 1-IoU)")
    threshold_scale: str = param("absolute", "absolute: high/new-track thresholds are scores; quantile: they "
                                 "are quantiles of the scores seen since reset (high_quantile, "
                                 "new_track_quantile), so one setting holds for detectors whose scores lie "
                                 "on different scales", choices=["absolute", "quantile"], source="ours")
    high_quantile: float = param(0.05, "quantile mode: detections at or above this quantile of the scores "
                                 "seen enter the first association", min=0.0, max=1.0,
                                 source="ours (leave-one-sequence-out, nine MOT15 det.txt)")
    new_track_quantile: float = param(0.3, "quantile mode: an unmatched detection starts a track at or above "
                                      "this quantile of the scores seen", min=0.0, max=1.0,
                                      source="ours (leave-one-sequence-out, nine MOT15 det.txt)")
    quantile_min_count: int = param(50, "quantile mode: scores to see before quantiles replace the absolute "
                                    "thresholds", min=1, source="ours")
    report_coasting_s: float = param(0.0, "a confirmed track unmatched for at most this long is still reported, "
                                     "on its predicted box (det_index None; whole frames: round(report_coasting_s / "
                                     "frame period)); 0: only matched tracks are reported", min=0.0,
                                     source="ByteTrack code (tracked tracks only)")
    fuse_score: bool = param(True, "first association uses IoU x detection score",
                             source="ByteTrack code (MOT17 setting)")
    iou_kind: str = param("iou", "box overlap in the associations: iou, or height_modulated (IoU x the overlap "
                          "of the boxes' vertical extents over their union; people at other depths differ "
                          "in height and foot row)", choices=["iou", "height_modulated"],
                          source="ByteTrack code (IoU); Hybrid-SORT (Yang et al. 2024) for HMIoU")
    nsa_measurement_noise: bool = param(False, "scale each detection's measurement noise by (1 - score): a "
                                        "confident box corrects the filter more (NSA Kalman)",
                                        source="ByteTrack code (off); StrongSORT (Du et al. 2023) for NSA")
    reupdate_after_miss: bool = param(False, "a lost track matched again is re-filtered from its last "
                                      "observation over a straight virtual path to the new box (ORU), so "
                                      "the velocity drifted while lost is replaced",
                                      source="ByteTrack code (off); OC-SORT (Cao et al. 2023) for ORU")
    direction_weight: float = param(0.0, "weight of direction consistency (OCM) in the first association: "
                                    "score x (pi/2 - angle between the track's observed direction and the "
                                    "direction to the detection) / pi is added to the IoU; 0: off", min=0.0,
                                    source="ByteTrack code (off); OC-SORT (Cao et al. 2023) inertia 0.2")
    direction_delta_s: float = param(0.1, "OCM: a track's direction is taken from its observation about this "
                                     "long before its last one (whole frames, at least 1)", min=0.0,
                                     source="OC-SORT delta_t 3 frames at 30 fps")
    max_lost_s: float = param(1.0, "seconds a lost track is kept for re-association (whole frames: "
                              "round(max_lost_s / frame period); 5 frames at 5 Hz)", min=0.0,
                              source="ByteTrack track_buffer 30 frames at 30 fps, scaled by frame_rate / 30")
    frame_period_s: float = param(0.2, "seconds per frame when frames carry no time stamps", min=1e-4,
                                  source="main loop rate (5 Hz)")
    std_weight_position: float = param(1.0 / 20, "process/measurement noise, fraction of box height",
                                       min=0.0, source="DeepSORT/ByteTrack Kalman filter")
    std_weight_velocity: float = param(1.0 / 160, "velocity process noise, fraction of box height",
                                       min=0.0, source="DeepSORT/ByteTrack Kalman filter")

    def validate(self):
        if self.low_threshold > self.high_threshold:
            raise ConfigError(f"low_threshold {self.low_threshold} is above high_threshold "
                              f"{self.high_threshold}")


@dataclass
class DepthSortSettings:
    RENAMED: ClassVar[tuple] = (
        renamed("max_age", "max_age_s", old_unit="frames", new_unit="s", times="frame_period_s"),
        renamed("min_hits", "min_hits_s", old_unit="frames", new_unit="s", times="frame_period_s"),
        renamed("velocity_init_std_m", "velocity_init_std_mps", old_unit="m/frame", new_unit="m/s",
                divide_by="frame_period_s"),
        replaced("process_std_m", "process_accel_mps2", "a per-frame velocity random walk became a "
                 "white-noise acceleration model; the values do not convert", new_unit="m/s^2"),
    )
    max_age_s: float = param(1.0, "seconds a track coasts unmatched before deletion (whole frames: "
                             "round(max_age_s / frame period); 5 frames at 5 Hz). SORT's max_age of 1 frame "
                             "was set for 30 fps (33 ms); the (x, z) gate keeps a coasting track from "
                             "taking a person at another depth, so it may bridge an occlusion as long as "
                             "DeepSORT/ByteTrack do (A_max / track_buffer 30 frames at 30 fps = 1 s)",
                             min=0.0, source="DeepSORT A_max and ByteTrack track_buffer, in seconds")
    min_hits_s: float = param(0.12, "seconds of consecutive hits after a track's first frame before it is "
                              "reported, in the fewest whole frames lasting that long: 3 at 25 fps, 1 at 5 Hz "
                              "(reported on its second detection, as in ByteTrack). SORT's min_hits of 3 frames "
                              "was set at 25-30 fps; counted in frames it hides a new person for 0.6 s at 5 Hz, "
                              "and on TUD taken at 5 Hz 1 frame tracks better than 3 (bench/tracking.md)",
                              min=0.0, source="SORT paper (min_hits = 3 at TUD's 25 fps), in seconds")
    keep_confirmed: bool = param(True, "a track that was confirmed stays confirmed while it lives and is "
                                 "reported as soon as it is matched again after coasting (DeepSORT's "
                                 "Confirmed state); false: SORT's rule, a re-found track is hidden for "
                                 "min_hits_s again", source="DeepSORT (track states)")
    iou_threshold: float = param(0.3, "minimum IoU to match", min=0.0, max=1.0, source="SORT paper")
    gate_probability: float = param(0.95, "chi-square quantile gating the (x, z) Mahalanobis distance "
                                    "(2 dof; 0.95 -> 5.99)", min=0.5, max=0.9999, source="OCBP paper")
    position_std_m: float = param(0.15, "measurement noise of a person's camera-frame x and z (m)",
                                  min=1e-4, source="chosen here (depth-camera noise at 2-4 m)")
    position_init_std_m: float = param(0.3, "initial std of a new track's x and z (m)", min=1e-4,
                                       source="chosen here")
    velocity_init_std_mps: float = param(1.4, "initial std of a new track's x and z velocity (m/s)",
                                         min=1e-4, source="pedestrian walking speed, about 1.3-1.4 m/s "
                                         "(Weidmann 1993)")
    process_accel_mps2: float = param(1.0, "white-noise acceleration of a person's x and z (m/s^2); "
                                      "per-frame noise follows the frame period",
                                      min=0.0, source="same person-motion model as reid.target.process_accel")
    frame_period_s: float = param(0.2, "seconds per frame used for velocities in m/s when frames carry "
                                  "no time stamps", min=1e-4, source="main loop rate (5 Hz)")


@dataclass
class AppearanceSettings:
    RENAMED: ClassVar[tuple] = (
        renamed("max_age", "max_age_s", old_unit="frames", new_unit="s", times="frame_period_s"),
    )
    max_age_s: float = param(1.5, "A_max: seconds a confirmed track coasts unmatched before deletion, in "
                             "the fewest whole frames lasting that long (30 at 20 fps, 8 at 5 Hz)", min=0.0,
                             source="REGROUP paper's person tracker (A_max = 30 frames at its 20 fps)")
    frame_period_s: float = param(0.2, "seconds per frame when frames carry no time stamps", min=1e-4,
                                  source="main loop rate (5 Hz)")
    n_init: int = param(3, "consecutive hits before a tentative track is confirmed", min=1,
                        source="DeepSORT paper / REGROUP")
    max_cosine_distance: float = param(0.2, "appearance gate: max cosine distance to a track's gallery",
                                       min=0.0, max=2.0, source="DeepSORT code (deep_sort_app)")
    gate_probability: float = param(0.95, "chi-square quantile gating the box Mahalanobis distance "
                                    "(4 dof; 0.95 -> 9.4877)", min=0.5, max=0.9999, source="DeepSORT paper")
    max_iou_distance: float = param(0.7, "IoU stage: max 1 - IoU to match", min=0.0, max=1.0,
                                    source="DeepSORT code")
    gallery_budget: int = param(100, "descriptors kept per track (oldest dropped)", min=1,
                                source="DeepSORT code (nn_budget)")
    report_coasting_s: float = param(0.0, "a confirmed track unmatched for at most this long is still reported, "
                                     "on its predicted box (det_index None), bridging single missed "
                                     "detections (whole frames: round(report_coasting_s / frame period)); "
                                     "0: only matched tracks are reported", min=0.0,
                                     source="DeepSORT code (matched tracks only)")
    birth_quantile: float = param(0.0, "an unmatched detection starts a track only at or above this quantile "
                                  "of the scores seen since reset (0: every detection, DeepSORT's rule); a "
                                  "quantile, not a score, so it means the same with any detector's scale",
                                  min=0.0, max=1.0, source="DeepSORT code (every detection)")
    birth_min_count: int = param(50, "scores to see before birth_quantile applies (until then every "
                                 "detection may start a track)", min=1, source="ours")
    std_weight_position: float = param(1.0 / 20, "process/measurement noise, fraction of box height",
                                       min=0.0, source="DeepSORT Kalman filter")
    std_weight_velocity: float = param(1.0 / 160, "velocity process noise, fraction of box height",
                                       min=0.0, source="DeepSORT Kalman filter")
    colour_weight: float = param(0.0, "share of the clothing-colour distance (HSV histograms per body band, "
                                 "inference/colour.py, from the frame's image) in the appearance cost: "
                                 "(1 - w) x CNN cosine distance + w x colour distance, against the same "
                                 "max_cosine_distance; 0: the CNN descriptor only", min=0.0, max=0.9,
                                 source="DeepSORT code (CNN descriptor only)")


@dataclass
class PositionSettings:
    keypoint_conf_threshold: float = param(0.5, "torso keypoints (shoulders, hips) above this confidence "
                                           "give depth samples", min=0.0, max=1.0, source="chosen here")
    keypoint_window_px: int = param(2, "half-size of the depth window sampled around each keypoint", min=0,
                                    source="chosen here")
    box_center_fraction: float = param(0.3, "fallback: central fraction of the box (width and height) "
                                       "whose depths are pooled", min=0.01, max=1.0, source="chosen here")
    min_valid_pixels: int = param(5, "fallback: fewer valid depth pixels than this means unknown", min=1,
                                  source="chosen here")
    min_depth_m: float = param(0.2, "depth readings nearer than this are ignored", min=0.0,
                               source="OAK-D / RealSense minimum range")
    max_depth_m: float = param(15.0, "depth readings farther than this are ignored", min=0.0,
                               source="chosen here (indoor service robot)")

    def validate(self):
        if self.max_depth_m <= self.min_depth_m:
            raise ConfigError(f"max_depth_m {self.max_depth_m} must exceed min_depth_m {self.min_depth_m}")


@dataclass
class TrackingSettings:
    tracker: str = param("appearance", "which tracker runs",
                         choices=["sort", "bytetrack", "depth_sort", "appearance"])
    min_box_px: float = param(1e-3, "a box narrower or shorter than this is invalid (rejected or dropped)",
                              min=0.0, source="chosen here (zero/negative size)")
    box_centre: str = param("box", "horizontal centre of the boxes the tracker tracks and reports: box (the "
                            "detector's), or keypoints (the mean x of the person's keypoints scoring at least "
                            "box_keypoint_conf; the width is kept). An annotation-convention correction for "
                            "scoring against MOT15 gt, whose boxes sit about the body where the detector's "
                            "follow the limbs; descriptors are still cut from the detector's boxes (README "
                            "'Person tracking')", choices=["box", "keypoints"], source="ours")
    box_keypoint_conf: float = param(0.5, "box_centre keypoints: keypoints at or above this confidence count",
                                     min=0.0, max=1.0,
                                     source="ours (as tracking.positions.keypoint_conf_threshold)")
    box_width_scale: float = param(1.0, "width of the tracked and reported boxes x this, about their centre: an "
                                   "annotation-convention correction (YOLO11n-pose's person boxes are wider than "
                                   "MOT15's); 1: the detector's width", min=0.1, max=2.0, source="ours")
    sort: SortSettings = section(SortSettings, "SORT (Bewley et al. 2016)")
    bytetrack: ByteTrackSettings = section(ByteTrackSettings, "ByteTrack (Zhang et al. 2022)")
    depth_sort: DepthSortSettings = section(DepthSortSettings, "depth-aware SORT (OCBP ReID)")
    appearance: AppearanceSettings = section(AppearanceSettings,
                                             "DeepSORT-style appearance tracker (REGROUP step 2)")
    positions: PositionSettings = section(PositionSettings,
                                          "camera-frame person positions from depth + keypoints")
