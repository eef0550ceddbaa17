"""Settings of REGROUP group detection, crowd indication and group tracking."""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from edge_app.params import ConfigError, param, section
from edge_app.config_renames import renamed, replaced

REGROUP_CODE = "REGROUP authors' code (UCSD-RHC-Lab/regroup-hri)"
REGROUP_PAPER = "REGROUP paper (Taylor & Riek, HRI 2022)"


@dataclass
class ImageGroupingSettings:
    """REGROUP Algorithm 1 on person boxes (image space)."""

    alpha: float = param(0.8, "edge if min(h)/max(h) of the two boxes is at least this (D_h)",
                         min=0.0, max=1.0, source=REGROUP_CODE)
    kappa_px: float = param(20.0, "edge if the box bottoms differ by at most this many px (D_gp), "
                            "at the reference image height below; scaled to the real image height",
                            min=0.0, source=REGROUP_CODE)
    reference_height: int = param(360, "image height the pixel thresholds were set for", min=1,
                                  source=REGROUP_CODE)
    beta_rule: str = param("mean", "D_w gap threshold beta from the pair's widths: their mean, "
                           "the smaller or the larger one", choices=["mean", "min", "max"],
                           source=REGROUP_PAPER + " (mean of the pair's widths)")
    beta_scale: float = param(1.0, "multiplier on beta", min=0.0, source=REGROUP_PAPER)


@dataclass
class MetricGroupingSettings:
    """The same idea on camera-frame positions in metres (RGB-D)."""

    max_distance_m: float = param(1.2, "edge if two people stand at most this far apart on the "
                                  "ground plane (camera x, z)", min=0.0,
                                  source="ours: every leave-one-scene-out fold on eth/hotel/zara01 chose it "
                                         "(bench/groups.md); inside Hall's personal-social boundary (1.2 m)")
    max_speed_difference_mps: float = param(1.0, "edge only if the two ground-plane velocities "
                                            "differ by at most this much (skipped when unknown)",
                                            min=0.0, source="ours: leave-one-scene-out on eth/hotel/zara01 "
                                            "(bench/groups.md)")
    standing_speed_mps: float = param(0.3, "both slower than this: treated as standing, the "
                                      "velocity test is skipped", min=0.0, source="ours")
    fallback_to_image: bool = param(True, "pairs where either position is unknown (NaN) use the "
                                    "image-space test instead", source="ours")


@dataclass
class SpectralSettings:
    """Spectral clustering baselines of the REGROUP paper on proximity affinity."""

    proximity_sigma: float = param(0.5, "NCuts affinity scale: exp(-d^2 / 2 sigma^2), d = foot-point "
                                   "distance in mean box heights", min=1e-3,
                                   source="ours (the paper gives none; about a shoulder-to-shoulder gap)")
    ncuts_k: int = param(2, "number of clusters NCuts splits each frame into", min=2,
                         source=REGROUP_PAPER + " (NCuts+K baseline, K = 2)")
    stsc_max_clusters: int = param(8, "largest number of clusters self-tuning SC tries", min=2,
                                   source="ours (frames hold <= 27 people)")
    stsc_neighbour: int = param(7, "local scale sigma_i = distance to this neighbour",
                                min=1, source="Zelnik-Manor & Perona 2004")
    stsc_cost_tolerance: float = param(0.01, "take the smallest cluster count whose mean excess "
                                       "alignment cost J/n - 1 is at most this", min=0.0,
                                       source="ours (ZP's lowest-cost rule splits small frames)")
    discretisation_iterations: int = param(20, "Yu-Shi rotation iterations per cluster count",
                                           min=1, source="ours")


PAPER_FPS = 20.0  # the REGROUP paper's frame rate: its frame counts are frames at 20 fps
PAPER_FRAMES = REGROUP_PAPER + " ({} frames at its 20 fps)"


@dataclass
class CrowdSettings:
    eta: int = param(4, "crowded when the largest D_w-connected cluster has at least this many people",
                     min=2, source=REGROUP_CODE)
    history_s: float = param(0.5, "T: seconds of each person's group-track ids (t = -1 .. -T, this frame "
                             "excluded) the crowded mode votes over, in the fewest whole frames lasting "
                             "that long at the current rate (10 at 20 fps, 3 at 5 Hz, 2 at 2.5 Hz)",
                             min=0.0, source=PAPER_FRAMES.format("T = 10"))
    newcomers: str = param("apart", "image-space detectors, crowded frame, a person with no group-track id "
                           "in the window: 'apart' groups it only with this frame's mates that have none "
                           "(or with a kept group that is one person here), 'join' puts it in the kept "
                           "group most of its mates hold", choices=["apart", "join"], source="ours")
    newcomers_metric: str = param("join", "the same for regroup-metric (its links come from positions, "
                                  "not from the overlapping boxes that make a frame crowded)",
                                  choices=["apart", "join"], source="ours")


@dataclass
class GroupTrackSettings:
    n_init_s: float = param(0.15, "seconds of consecutive hits that confirm a group track, in the fewest "
                            "whole frames lasting that long and never fewer than 2 (a first detection "
                            "shows no persistence): 3 at 20 fps, 2 at 5 Hz and 2.5 Hz; 1 only at <= 0.05 s",
                            min=0.0,
                            source=PAPER_FRAMES.format("n_init = 3"))
    max_age_s: float = param(5.0, "A_max: seconds a confirmed group track lives unmatched, in the fewest "
                             "whole frames lasting that long (100 at 20 fps, 25 at 5 Hz)", min=0.0,
                             source=PAPER_FRAMES.format("A_max = 100"))
    max_cosine_distance: float = param(0.16, "tau2: appearance gate on the smallest cosine distance of a "
                                       "group descriptor to a track's gallery, for the descriptor in use "
                                       "(embedder.model reid-mobilenetv2): the 95th percentile of the same "
                                       "group's distance after 1 s; it rejects 71 % of other groups, the "
                                       "authors' 0.9 none (non-negative features)",
                                       min=0.0, max=2.0, source="ours: bench/group_gate.py on PETS09-S2L1 "
                                       "(bench/results/group_gate.json); rerun it for another descriptor")
    gate_probability: float = param(0.95, "Mahalanobis gate = chi2.ppf(p, dof)", min=0.5, max=0.9999,
                                    source=REGROUP_PAPER + " (chi2 0.95, 4 dof = 9.4877)")
    gate_dof: int = param(4, "degrees of freedom of the gate (x, y, aspect, h)", min=1, max=8,
                          source=REGROUP_PAPER)
    gallery_budget: int = param(100, "group appearance descriptors kept per track", min=1,
                                source=REGROUP_CODE + " (nn_budget)")
    member_matching: bool = param(True, "match groups that share members first (keeps ids when a "
                                  "member joins or leaves); bench/groups.md has the ablation",
                                  source="ours (not in the paper)")
    min_member_overlap: float = param(0.5, "member Jaccard index needed for that first stage",
                                      min=0.0, max=1.0, source="ours")
    motion_needs_member: bool = param(False, "a confirmed group track is continued by the motion "
                                      "stage only with a group that shares a member with it (no take-over "
                                      "of a new group by a coasting track: IDF1 up, MOTA down, since MOTA "
                                      "does not count such a transfer); bench/groups.md has the ablation",
                                      source="ours (not in the paper)")
    std_weight_position: float = param(1.0 / 20, "Kalman position noise, fraction of box height, per "
                                       "frame of noise_period_s (scaled to the frame period)",
                                       min=0.0, source="DeepSORT kalman_filter")
    std_weight_velocity: float = param(1.0 / 160, "Kalman velocity noise, fraction of box height per "
                                       "frame, per frame of noise_period_s (scaled to the frame period)",
                                       min=0.0, source="DeepSORT kalman_filter")
    noise_period_s: float = param(1.0 / PAPER_FPS, "the frame period the two noise weights are set for",
                                  min=1e-4, source=REGROUP_PAPER + " (20 fps)")


@dataclass
class GroupSettings:
    # Frame counts were counted at whatever rate ran: converted at frame_period_s they keep
    # what an old config did at that rate.
    RENAMED: ClassVar[tuple] = (
        renamed("crowd.history", "crowd.history_s", old_unit="frames", new_unit="s", times="frame_period_s"),
        renamed("track.n_init", "track.n_init_s", old_unit="frames", new_unit="s", times="frame_period_s"),
        renamed("track.max_age", "track.max_age_s", old_unit="frames", new_unit="s", times="frame_period_s"),
        replaced("track.appearance_weight", "track.max_cosine_distance", "appearance is matched first and "
                 "motion takes the rest (REGROUP Eq. 2 in DeepSORT's order); no weight mixes them"),
    )
    enabled: bool = param(True, "detect and track groups")
    method: str = param("regroup", "per-frame group detector",
                        choices=["regroup", "regroup-metric", "ncuts", "stsc"],
                        source=REGROUP_PAPER + " (+ metric variant and spectral baselines)")
    image: ImageGroupingSettings = section(ImageGroupingSettings, "REGROUP Algorithm 1 on boxes")
    metric: MetricGroupingSettings = section(MetricGroupingSettings, "metric (RGB-D) variant")
    spectral: SpectralSettings = section(SpectralSettings, "NCuts / self-tuning SC baselines")
    crowd: CrowdSettings = section(CrowdSettings, "crowd indication feature (CIF)")
    track: GroupTrackSettings = section(GroupTrackSettings, "group tracker")
    frame_period_s: float = param(0.2, "seconds per frame when frames carry no time stamps (limits "
                                  "in seconds become whole frames of the frame clock)", min=1e-4,
                                  source="main loop rate (5 Hz)")

    def validate(self):
        if self.track.min_member_overlap <= 0.0 and self.track.member_matching:
            raise ConfigError("track.min_member_overlap: must be > 0 when member_matching is on")
