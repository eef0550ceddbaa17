# `make demo` on vtest.avi (= PETS09-S2L1): a raised, fixed camera with people 50-100 px tall,
# which YOLO11n-pose at 640 mostly misses. The detector runs at 640 over the whole frame plus a
# second pass over the band where the far people stand (rows 15-60 % of the frame, at 1.25x:
# 960x352), both INT8 on CPU, merged by NMS. On PETS09-S2L1 (bench/results/detector_recall.md):
# recall 0.83 at precision 0.98 (score >= 0.25) for 1.1x the detect cost of plain 640 FP32,
# where 960 FP32 gives 0.69 for 2.1x. The band was placed from this camera's geometry (where
# its far people are), i.e. fitted to this view: set top/bottom for your own raised camera, or
# detector.band.placement: auto to place it from the full pass's own people (no rows given;
# on PETS09-S2L1 recall 0.58 at precision 0.95 against this fitted band's 0.82:
# bench/results/band_placement/detector_recall.md).
# On a GPU the same two passes run FP16 (TensorRT/CUDA); cpu_precision only concerns the CPU.
detector:
  imgsz: 640
  cpu_precision: int8
  band:
    enabled: true
    top: 0.15
    bottom: 0.6
    width: 960
    height: 352
    margin_px: 0          # as first measured (the frame's width fills the graph): issue 15's figures rest on it
export:
  models_dir: models/vtest-demo
tracking:
  tracker: appearance
  appearance:
    # max_cosine_distance, max_age_s, report_coasting_s and colour_weight chosen on PETS09-S2L1
    # with this profile's detections (in-sample there), checked on TUD-Campus with the same
    # detector; birth_quantile not chosen on either (bench/results/realvideo.md, "demo" setting):
    max_cosine_distance: 0.2  # DeepSORT's value, against the colour-joined distance below
    colour_weight: 0.15       # clothing colour per body band beside the CNN descriptor: the CNN alone separates the people of this crowd weakly
    max_age_s: 3.0            # people in this crowd stay hidden longer than 1.5 s
    report_coasting_s: 0.3    # bridge 1-2 missed detections (7 fps) on the prediction
    birth_quantile: 0.3       # tracks start from the upper 70 % of the scores seen (0.3 chosen on MOT15 det.txt for bytetrack, not here)
source:
  video_fps: 7            # vtest.avi is PETS09-S2L1, recorded at 7 fps (its seqinfo.ini); the file says 10
runtime:
  pace_ordered: true      # every frame, the loop held to its 5 Hz (deadline misses are reported)
  background_nice: 10     # the video encoder and the re-ID workers yield the 2 cores to the loop
inference:
  allow_spinning: false   # ONNX Runtime's spinning pool threads took ~45 % of the CPU the demo needs
                          # on 2 cores (bench/results/demo_rate.md)
reid:
  selection:
    mode: nearest_center  # the demo picks its target at start: the person nearest the image centre
