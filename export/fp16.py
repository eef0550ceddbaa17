"""FP32 ONNX -> FP16 ONNX with float32 inputs/outputs (for the CUDA provider)."""
from __future__ import annotations

from pathlib import Path


def to_fp16(src: Path, dst: Path) -> None:
    """Convert with onnxconverter-common, keeping float32 I/O.

    ``graph.value_info`` is cleared first: the stale float32 shape annotations it holds
    otherwise contradict the converted tensors and onnxruntime refuses to load the model.
    """
    import onnx
    from onnxconverter_common import float16

    model = onnx.load(str(src))
    del model.graph.value_info[:]
    half = float16.convert_float_to_float16(model, keep_io_types=True)
    tmp = Path(str(dst) + ".tmp")
    onnx.save(half, str(tmp))
    tmp.replace(dst)
