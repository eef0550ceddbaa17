# bytetrack with the setting that leave-one-sequence-out chose on the nine MOT15 training
# sequences with their shipped Faster R-CNN det.txt (bench/tune_trackers.py --grid 5: every
# fold chose these keys but report_coasting_s, 0.1 in 6 folds of 9; held-out HOTA 0.411
# against boxmot's best 0.393, bench/results/tune_trackers-grid5.md). The quantile
# thresholds were chosen on that detector's scores: with YOLO11n-pose on TUD-Campus this
# setting loses 0.02-0.04 HOTA to the library defaults (README, tracking), so it is a profile
# for det.txt-like detectors, not the library default.
#   .venv/bin/edge-app eval mot --seq ../shared/data/mot15/ETH-Bahnhof --config config/profiles/bytetrack-mot15.yaml --json out.json
tracking:
  tracker: bytetrack
  bytetrack:
    threshold_scale: quantile    # high 0.05 / new-track 0.3 quantiles of the scores seen (grid 3)
    report_coasting_s: 0.1
    iou_kind: height_modulated   # Hybrid-SORT's HMIoU
    reupdate_after_miss: true    # OC-SORT's ORU
    first_iou_threshold: 0.15
    max_lost_s: 2.0
