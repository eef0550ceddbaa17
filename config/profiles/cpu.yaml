# A laptop or x86 robot computer without a GPU: CPU onnxruntime, FP32 graphs.
inference:
  providers: [cpu]
  intra_op_threads: 2
