"""Settings of REGROUP group detection, crowd indication and group tracking."""
from __future__ import annotations

from dataclasses import dataclass

from edge_app.config import ConfigError, param, section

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

    max_distance_m: float = param(1.6, "edge if two people stand at most this far apart on the "
                                  "ground plane (camera x, z)", min=0.0,
                                  source="ours, inside Hall's social distance (1.2-3.6 m); "
                                         "ETH/UCY group members walk 0.5-1.5 m apart")
    max_speed_difference_mps: float = param(0.5, "edge only if the two ground-plane velocities "
                                            "differ by at most this much (skipped when unknown)",
                                            min=0.0, source="ours (walking pace ~1.3 m/s)")
    standing_speed_mps: float = param(0.3, "both slower than this: treated as standing, the "
                                      "velocity test is skipped", min=0.0, source="ours")
    fallback_to_image: bool = param(True, "pairs where either position is unknown (NaN) use the "
                                    "image-space test instead", source="ours")


@dataclass
class SpectralSettings:
    """Spectral clustering baselines on the REGROUP pairwise features."""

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


@dataclass
class CrowdSettings:
    eta: int = param(4, "crowded when the largest D_w-connected cluster has at least this many people",
                     min=2, source=REGROUP_CODE)
    history: int = param(10, "T: frames of per-person group labels kept for the crowded mode",
                         min=1, source=REGROUP_PAPER)


@dataclass
class GroupTrackSettings:
    n_init: int = param(3, "consecutive hits before a group track is confirmed", min=1,
                        source=REGROUP_PAPER)
    max_age: int = param(100, "A_max: unmatched frames before a confirmed group track is deleted",
                         min=1, source=REGROUP_PAPER)
    appearance_weight: float = param(0.5, "lambda in c = (1 - lambda) m + lambda a", min=0.0, max=1.0,
                                     source="ours (the paper gives no value)")
    max_cosine_distance: float = param(0.9, "tau2: appearance gate on the min cosine distance",
                                       min=0.0, max=2.0, source=REGROUP_CODE)
    gate_probability: float = param(0.95, "Mahalanobis gate = chi2.ppf(p, dof)", min=0.5, max=0.9999,
                                    source=REGROUP_PAPER + " (chi2 0.95, 4 dof = 9.4877)")
    gate_dof: int = param(4, "degrees of freedom of the gate (x, y, aspect, h)", min=1, max=8,
                          source=REGROUP_PAPER)
    gallery_budget: int = param(100, "group appearance descriptors kept per track", min=1,
                                source=REGROUP_CODE + " (nn_budget)")
    member_matching: bool = param(True, "match groups that share members first (keeps ids when a "
                                  "member joins or leaves)", source="ours (not in the paper)")
    min_member_overlap: float = param(0.5, "member Jaccard index needed for that first stage",
                                      min=0.0, max=1.0, source="ours")
    std_weight_position: float = param(1.0 / 20, "Kalman position noise, fraction of box height",
                                       min=0.0, source="DeepSORT kalman_filter")
    std_weight_velocity: float = param(1.0 / 160, "Kalman velocity noise, fraction of box height",
                                       min=0.0, source="DeepSORT kalman_filter")


@dataclass
class GroupSettings:
    enabled: bool = param(True, "detect and track groups")
    method: str = param("regroup", "per-frame group detector",
                        choices=["regroup", "regroup-metric", "ncuts", "stsc"],
                        source=REGROUP_PAPER + " (+ metric variant and spectral baselines)")
    image: ImageGroupingSettings = section(ImageGroupingSettings, "REGROUP Algorithm 1 on boxes")
    metric: MetricGroupingSettings = section(MetricGroupingSettings, "metric (RGB-D) variant")
    spectral: SpectralSettings = section(SpectralSettings, "NCuts / self-tuning SC baselines")
    crowd: CrowdSettings = section(CrowdSettings, "crowd indication feature (CIF)")
    track: GroupTrackSettings = section(GroupTrackSettings, "group tracker")

    def validate(self):
        if self.track.min_member_overlap <= 0.0 and self.track.member_matching:
            raise ConfigError("track.min_member_overlap: must be > 0 when member_matching is on")
