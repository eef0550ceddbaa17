# Jetson Orin (JetPack 6, onnxruntime-gpu with TensorRT): the robot profile.
# Copy to /etc/edge-app/config.yaml (make install-service does when absent) and set the source.
source:
  uri: oak                    # or camera:0
inference:
  providers: [tensorrt, cuda, cpu]
  cache_dir: /var/cache/edge-app/trt   # TensorRT engines survive restarts (CacheDirectory=)
  trt_fp16: true
export:
  models_dir: /var/lib/edge-app/models
outputs:
  jsonl_max_mb: 256           # rotate frames.jsonl on a long-running service
tracking:
  tracker: depth_sort         # RGB-D: OCBP's depth-aware SORT
groups:
  method: regroup-metric      # RGB-D: groups from camera-frame positions
reid:
  selection:
    mode: nearest_center
