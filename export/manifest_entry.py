"""Manifest entries for exported ONNX files (names, shapes, dtypes read from the file)."""
from __future__ import annotations

from pathlib import Path

from edge_app.inference.manifest import sha256_file

_DTYPES = {1: "float32", 10: "float16", 7: "int64", 6: "int32", 9: "bool"}


def io_spec(path: Path) -> tuple:
    """``(inputs, outputs)`` as lists of {name, shape, dtype}; symbolic dims keep their names."""
    import onnx

    model = onnx.load(str(path), load_external_data=False)

    def spec(values):
        out = []
        for v in values:
            t = v.type.tensor_type
            shape = [d.dim_param if d.dim_param else d.dim_value for d in t.shape.dim]
            out.append({"name": v.name, "shape": shape, "dtype": _DTYPES.get(t.elem_type, str(t.elem_type))})
        return out

    init = {i.name for i in model.graph.initializer}
    return spec([i for i in model.graph.input if i.name not in init]), spec(model.graph.output)


def entry_for(path: Path, models_dir: Path, precision: str, common: dict) -> dict:
    inputs, outputs = io_spec(path)
    entry = {"name": common["name"], "precision": precision, "file": str(Path(path).relative_to(models_dir)),
             "sha256": sha256_file(path), "bytes": Path(path).stat().st_size,
             "inputs": inputs, "outputs": outputs}
    entry.update({k: v for k, v in common.items() if k != "name"})
    return entry
