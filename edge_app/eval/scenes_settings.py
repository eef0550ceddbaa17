"""Settings of the benchmark scenes (edge_app.eval.scenes) and their sprite bank (eval.sprites)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from edge_app.params import ConfigError, param
from edge_app.config_renames import replaced

OURS = "ours"


@dataclass
class ScenesSettings:
    RENAMED: ClassVar[tuple] = (
        replaced("heading_smoothing", "follow_response_s", "the 'following' camera became a robot "
                 "with speed, acceleration and response limits (follow_*)", new_unit="s"),
    )
    # --- camera
    image_width: int = param(640, "rendered image width (px)", min=64, source="ours (a VGA robot camera, 640x480)")
    image_height: int = param(480, "rendered image height (px)", min=64, source="ours (a VGA robot camera, 640x480)")
    focal_px: float = param(376.7, "focal length fx = fy (px): 65 deg vertical FOV over 480 rows "
                            "(80.7 deg horizontal over 640), 240 / tan(32.5 deg). A 1.7 m person 1.4 m "
                            "ahead spans 60.3 deg vertically (1.2 m camera): the 55 deg of a 69 deg-HFOV "
                            "4:3 camera (f = 460) cuts the legs off at any pitch", min=1.0,
                            source="RealSense D455 colour FOV 90 x 65 deg, 640x480 from 1280x800")
    camera_height_m: float = param(1.2, "camera height above the ground", min=0.1,
                                   source="ours (a service robot's camera 1.2 m high)")
    pitch_deg: float = param(10.47, "camera pitch, positive looks down: centres a person_height_m person "
                             "follow_distance_m ahead vertically, (atan(camera_height / d) - "
                             "atan((person_height - camera_height) / d)) / 2 "
                             "(eval.scenes.framing_pitch_deg)", min=-45.0, max=45.0,
                             source="geometry of the defaults (whole person in view at 1.4 m)")
    follow_distance_m: float = param(1.4, "'following' robot: the distance it keeps to the target", min=0.3,
                                     source="OCBP paper (robot follows at 1.4 m)")
    follow_max_speed_mps: float = param(1.5, "'following' robot: top speed (above walking speed, or it "
                                        "falls behind)", min=0.1, source="walking speed 1.3-1.4 m/s")
    follow_max_accel_mps2: float = param(2.5, "'following' robot: linear acceleration limit", min=0.1,
                                         source="ROS base_local_planner acc_lim_x default")
    follow_max_yaw_rate_dps: float = param(57.3, "'following' robot: turn-rate limit (deg/s)", min=1.0,
                                           source="ROS base_local_planner max_vel_theta default 1.0 rad/s")
    follow_max_yaw_accel_dps2: float = param(183.3, "'following' robot: turn acceleration limit (deg/s^2)",
                                             min=1.0, source="ROS base_local_planner acc_lim_theta "
                                             "default 3.2 rad/s^2")
    follow_response_s: float = param(1.0, "'following' robot: time constant in which it closes a "
                                     "distance or bearing error", min=0.05, source=OURS)
    still_start_distance_m: float = param(2.5, "'still' camera: distance to the target at the first "
                                          "frame (it is then the person nearest the image centre, "
                                          "which is how the pipeline selects it)", min=0.5, source=OURS)
    still_angle_deg: float = param(42.0, "'still' camera: angle between its view and the target's "
                                   "walking direction (0 = the target walks straight away; ~42 keeps "
                                   "it in view longest at 69 deg HFOV)", min=0.0, max=90.0, source=OURS)
    # --- time
    render_hz: float = param(5.0, "rendered frames per second (trajectories interpolated linearly "
                             "between the 0.4 s annotations)", min=0.5, max=50.0,
                             source="main loop rate (5 Hz)")
    window_frames: int = param(80, "rendered frames per scene", min=2, source=OURS)
    min_target_s: float = param(8.0, "the target must be annotated for at least this long in the window",
                                min=0.0, source=OURS)
    # --- people
    person_height_m: float = param(1.7, "height of a person (the sprite's foreground is scaled to it)",
                                   min=0.1, source="ours (an upright adult, 1.7 m x 0.5 m)")
    person_width_m: float = param(0.5, "nominal person width (selection of who is in view)", min=0.05,
                                  source="ours (an upright adult, 1.7 m x 0.5 m)")
    near_clip_m: float = param(0.3, "people closer than this (depth) are not drawn", min=0.01, source=OURS)
    min_visible: float = param(0.5, "a person is in the ground truth when at least this share of its "
                               "foreground is unoccluded and inside the image", min=0.0, max=1.0,
                               source="MOT17 (visibility < 0.5 counts as hard)")
    min_box_height_px: float = param(40.0, "people whose rendered box is lower are left out of the "
                                     "ground truth", min=0.0, source="REGROUP code (min_detection_height 40)")
    target_crossings: int = param(2, "distractors walking between camera and target (walkers are "
                                  "added when the trajectories hold fewer natural crossings)", min=0,
                                  source="ours (the target is hidden at least twice per scene)")
    first_crossing_s: float = param(6.0, "no crossing before this time (the target model trains first)",
                                    min=0.0, source=OURS)
    crossing_depth_fraction: float = param(0.55, "a crossing distractor passes at this fraction of the "
                                           "camera-target distance", min=0.1, max=0.9, source=OURS)
    crossing_speed_mps: float = param(1.3, "walking speed of a crossing distractor", min=0.1,
                                      source="typical walking speed")
    crossing_length_m: float = param(8.0, "length of a crossing distractor's straight walk", min=1.0,
                                     source=OURS)
    crossing_hold_s: float = param(0.0, "a crossing distractor walks in the line of sight between camera and "
                                   "target for this long before walking on (the target hidden in the middle of "
                                   "the image; 0: it walks straight through)", min=0.0, source=OURS)
    look_away_s: float = param(0.0, "'following' robot: this long after the window's start it turns away from the "
                               "target by look_away_deg for look_away_hold_s, then follows again (the target "
                               "leaves the image at a side and comes back; 0: never)", min=0.0, source=OURS)
    look_away_deg: float = param(80.0, "'following' robot: how far it turns away (look_away_s)", min=0.0,
                                 max=180.0, source=OURS)
    look_away_hold_s: float = param(2.0, "'following' robot: how long it keeps looking away (look_away_s)",
                                    min=0.0, source=OURS)
    look_alike_distractors: int = param(2, "other people (nearest the target) dressed as the ccf "
                                        "negatives, besides the crossing walkers", min=0, source=OURS)
    group_shared_style: float = param(0.5, "probability that all members of a group wear one clothing "
                                      "style (one sprite identity)", min=0.0, max=1.0, source=OURS)
    sprite_change_frames: int = param(5, "frames between switches to the next crop of a sprite identity",
                                      min=1, source=OURS)
    # --- background and depth
    background_still: str = param("vtest", "background of 'still' scenes: vtest.avi's empty plate "
                                  "(median of frames) or a rendered floor", choices=["vtest", "floor"],
                                  source="ours")
    background_following: str = param("floor", "background of 'following' scenes (a floor moves with "
                                      "the camera; a flat plate would not)", choices=["vtest", "floor"],
                                      source="ours")
    floor_tile_m: float = param(0.6, "floor tile size", min=0.05, source=OURS)
    max_depth_m: float = param(10.0, "synthetic depth beyond this (and above the horizon) reads as no "
                               "reading (0)", min=0.5,
                               source="RealSense D435 usable range ~10 m")
    jpeg_quality: int = param(90, "JPEG quality of the colour stream in scene.mcap", min=10, max=100,
                              source="edge_app.sources.recording default")
    write_video: bool = param(False, "also write video.mp4 (colour only)", source=OURS)
    # --- sprite bank
    bank_dir: str = param("sprites", "sprite bank folder, relative to export.cache_dir", source=OURS)
    bank_imgsz: int = param(1280, "detector input size used to cut people out of vtest.avi", min=320,
                            source="ours (people cut out at high resolution)")
    bank_models_dir: str = param("models-1280", "where the high-resolution detector is exported "
                                 "(relative to export.cache_dir)", source=OURS)
    bank_frame_step: int = param(5, "vtest.avi frames between detections for the bank", min=1, source=OURS)
    bank_min_score: float = param(0.75, "a crop is kept only above this detector score", min=0.0, max=1.0,
                                  source=OURS)
    bank_min_height_px: float = param(90.0, "a crop is kept only when at least this tall", min=8.0,
                                      source=OURS)
    bank_border_px: float = param(6.0, "a crop closer than this to the image border is truncated: dropped",
                                  min=0.0, source=OURS)
    bank_clearance: float = param(0.15, "a crop is dropped when another box, grown by this fraction of "
                                  "its size, overlaps it", min=0.0, source=OURS)
    bank_image_max_overlap: float = param(0.4, "bus.jpg / zidane.jpg: share of a (grown) box another box "
                                          "may cover (people there stand close; vtest crops allow none)",
                                          min=0.0, max=1.0, source=OURS)
    bank_keypoint_conf: float = param(0.5, "keypoint confidence that counts as seen", min=0.0, max=1.0,
                                      source=OURS)
    bank_min_keypoints: int = param(11, "a crop needs at least this many seen keypoints", min=0, max=17,
                                    source=OURS)
    bank_crops_per_person: int = param(6, "crops kept per tracked vtest person (spread over its track)",
                                       min=1, source=OURS)
    bank_min_track_crops: int = param(3, "vtest tracks with fewer clean crops are dropped", min=1,
                                      source=OURS)
    bank_max_people: int = param(40, "vtest people kept in the bank", min=1, source=OURS)
    grabcut_iterations: int = param(5, "OpenCV GrabCut iterations per crop", min=1,
                                    source="OpenCV grabCut sample")
    grabcut_pad: float = param(0.12, "background margin around a box given to GrabCut (fraction of size)",
                               min=0.0, source=OURS)
    min_mask_fill: float = param(0.25, "a mask covering less than this share of its box is a failed cut "
                                 "(the crop is dropped)", min=0.0, max=1.0, source=OURS)
    plate_frames: int = param(60, "vtest.avi frames whose median is the empty background plate", min=3,
                              source=OURS)

    def validate(self):
        if self.image_width % 2 or self.image_height % 2:
            raise ConfigError(f"image size {self.image_width}x{self.image_height} must be even "
                              "(video encoders need it)")
