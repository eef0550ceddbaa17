# `make demo` on vtest.avi: people there are 60-80 px tall, which YOLO11n-pose at 640
# mostly misses (about 1.3 persons per frame at 640, 3.7 at 960: bench/results/detector.md),
# so the demo runs the detector at 960 from its own models folder.
detector:
  imgsz: 960
export:
  models_dir: models/960
tracking:
  tracker: appearance
