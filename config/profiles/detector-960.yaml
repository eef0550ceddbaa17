# YOLO11n-pose at 960 (the frame is upscaled): people 60-80 px tall are found, which 640
# mostly misses (bench/results/detector.md: 1.3 persons/frame on vtest.avi at 640, 3.7 at
# 960). Costs about 1.8x the detector time of 640 on CPU (detect-stage FPS 11.5 vs 6.4);
# meant for a GPU/TensorRT robot or for offline evaluation (bench/scenes.py). Export its
# models first:
#   .venv/bin/edge-app export --config config/profiles/detector-960.yaml
detector:
  imgsz: 960
export:
  models_dir: models/960
