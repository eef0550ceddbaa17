"""FP32 ONNX -> FP16 ONNX with float32 inputs/outputs (for the CUDA provider)."""
from __future__ import annotations

from pathlib import Path


def separate_outputs(model) -> None:
    """Give every graph output that other nodes also read its own Identity node.

    onnxconverter-common's keep_io_types casts a graph output back to float32 under its
    own name; a node that also reads that tensor then gets float32 where it was typed
    float16 and the FP16 model fails to load."""
    import onnx

    g = model.graph
    read = {i for n in g.node for i in n.input}
    for out in g.output:
        if out.name in read:
            inner = out.name + "_inner"
            for n in g.node:
                n.output[:] = [inner if o == out.name else o for o in n.output]
                n.input[:] = [inner if i == out.name else i for i in n.input]
            g.node.append(onnx.helper.make_node("Identity", [inner], [out.name], name=out.name + "_out"))


def to_fp16_model(model_fp32):
    """FP16 copy with float32 inputs/outputs (value_info cleared: stale FP32 shapes break loading)."""
    import onnx
    from onnxconverter_common import float16

    m = onnx.ModelProto()
    m.CopyFrom(model_fp32)
    del m.graph.value_info[:]
    separate_outputs(m)
    return float16.convert_float_to_float16(m, keep_io_types=True)


def to_fp16(src: Path, dst: Path) -> None:
    """File to file: :func:`to_fp16_model`, written atomically."""
    import onnx

    half = to_fp16_model(onnx.load(str(src)))
    tmp = Path(str(dst) + ".tmp")
    onnx.save(half, str(tmp))
    tmp.replace(dst)
