# `make demo` on vtest.avi (= PETS09-S2L1): a raised, fixed camera with people 50-100 px tall,
# which YOLO11n-pose at 640 mostly misses. The detector runs at 640 over the whole frame plus a
# second pass over the band where the far people stand, at ~1.2x (a 960x352 graph, the rows
# inside a 16 px margin), both INT8 on CPU, merged by NMS. The band is placed by itself
# (placement: auto) from the full pass's own people: a ground-plane fit of box height against
# foot row, no rows given and nothing fitted on PETS09; off where the full pass finds everyone
# large (TUD-Campus). Figures: bench/results/band_placement/detector_recall.md (PETS09-S2L1
# recall / precision at score 0.25 0.89 / 0.94 at 1.08x the detect cost of 640 FP32; the rows
# fitted on PETS09 (15-60 %) gave 0.82 / 0.96 as first run, 0.90 / 0.95 inside the margin).
# On a GPU the same two passes run FP16 (TensorRT/CUDA); cpu_precision only concerns the CPU.
detector:
  imgsz: 640
  cpu_precision: int8
  band:
    enabled: true
    placement: auto       # placed from the full pass's own people (no rows given, nothing fitted on PETS09)
    top: 0.15             # auto ignores top/bottom; the export crops these rows of vtest.avi to calibrate the band's INT8
    bottom: 0.6
    width: 960
    height: 352
export:
  models_dir: models/vtest-demo
tracking:
  tracker: appearance
  # Tracks in MOT15's annotation convention (the demo is scored against PETS09-S2L1's gt; the robot
  # profiles keep the detector's boxes): centred on the mean x of the confident keypoints (no value
  # fitted) and 0.944 of the detector's width, the median width ratio fitted on TUD-Campus gt, so
  # held out for PETS09-S2L1 (README 'Person tracking'). Descriptors still come from the detector's boxes.
  box_centre: keypoints
  box_width_scale: 0.944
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
