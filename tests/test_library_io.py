"""The eval library writes no file: it plans, renders, scores and reads; the CLI, the benches
and edge_app/cli_scenes.py write (assets and paths come in as arguments). Checked with ast
over every module of edge_app/eval: no open() for writing, no write_text/write_bytes, no
mkdir/unlink/rename, no cv2.imwrite/VideoWriter, savefig, np.save, json.dump, no recorder."""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WRITING_METHODS = {"write_text", "write_bytes", "mkdir", "makedirs", "unlink", "rmdir", "rename", "replace",
                   "imwrite", "VideoWriter", "savefig", "save", "savez", "savez_compressed", "dump", "rmtree",
                   "copy", "copyfile", "copytree", "move", "remove", "touch", "FrameRecorder", "McapFile"}
NOT_FILES = {("str", "replace"), ("dataclasses", "replace")}   # x.replace on strings and dataclasses


def _write_mode(call: ast.Call) -> bool:
    mode = call.args[1] if len(call.args) > 1 else next((k.value for k in call.keywords if k.arg == "mode"), None)
    if mode is None:
        return False
    if not isinstance(mode, ast.Constant):
        return True   # a mode not spelt out: cannot be shown to read only
    return any(c in str(mode.value) for c in "wax+")


def writes(source: str, filename: str = "<src>") -> list[str]:
    """``line: call`` for every call in ``source`` that writes, moves or removes a file."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Name) and f.id == "open" and _write_mode(node):
            found.append(f"{node.lineno}: open(..., write)")
        elif isinstance(f, ast.Attribute) and f.attr == "open" and _write_mode(node):
            found.append(f"{node.lineno}: .open(..., write)")
        elif isinstance(f, ast.Name) and f.id in WRITING_METHODS - {"replace", "copy", "save", "dump", "remove"}:
            found.append(f"{node.lineno}: {f.id}()")
        elif isinstance(f, ast.Attribute) and f.attr in WRITING_METHODS:
            owner = f.value.id if isinstance(f.value, ast.Name) else ""
            if f.attr == "replace" and (owner in ("dataclasses", "str") or not owner and node.args
                                        and isinstance(node.args[0], ast.Constant)):
                continue   # dataclasses.replace(...), "text".replace("a", "b")
            if f.attr == "replace" and node.args and isinstance(node.args[0], ast.Constant):
                continue   # s.replace("a", "b"): a string
            if f.attr == "copy" and not node.args:
                continue   # array.copy(), dict.copy()
            if f.attr == "dump" and owner != "json" and owner != "pickle":
                continue
            found.append(f"{node.lineno}: .{f.attr}()")
    return sorted(found, key=lambda w: int(w.split(":")[0]))


def test_the_eval_library_writes_no_file():
    bad = [f"{p.relative_to(ROOT)}:{w}" for p in sorted((ROOT / "edge_app" / "eval").rglob("*.py"))
           for w in writes(p.read_text(), str(p))]
    assert bad == [], "file writing in edge_app/eval (the CLI or the bench writes):\n" + "\n".join(bad)


def test_the_checker_finds_each_kind_of_write():
    src = '''
import json, cv2, numpy as np
from pathlib import Path
def f(p, fig, img, d, s):
    open(p, "w").write("x")
    open(p, mode="ab")
    Path(p).write_text("x")
    Path(p).parent.mkdir(parents=True)
    cv2.imwrite(p, img)
    fig.savefig(p)
    np.save(p, img)
    json.dump(d, fh)
    Path(p).unlink()
    w = cv2.VideoWriter(p, 0, 5.0, (4, 4))
    open(p).read()                    # reading: fine
    json.dumps(d)                     # a string: fine
    s.replace("a", "b")               # a string: fine
    img.copy()                        # an array: fine
'''
    assert [w.split(":")[0] for w in writes(src)] == [str(n) for n in range(5, 15)]
