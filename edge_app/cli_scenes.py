"""The files of benchmark scenes, written here and not in the eval library (which only plans,
renders and reads): a made scene (``write_scene``, ``make_scene_files``), the sprite bank cache
(``save_bank``, ``load_or_build_bank``) and the cached vtest.avi plate. Used by
``edge-app scenes``, bench/scenes.py and the tests.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Callable, Optional

import cv2
import numpy as np

from edge_app.eval.compositor import vtest_plate, vtest_plate_name
from edge_app.eval.io import GT_GROUPS, GT_PERSONS, GT_TARGET, RECORDING, SCENE_FILE, VIDEO
from edge_app.eval.scenes import CAMERAS, SceneRender, make_scene, scenes_settings
from edge_app.eval.scenes_settings import ScenesSettings
from edge_app.eval.sprites import BANK_VERSION, BankAssets, SpriteBank, bank_folder, bank_version, build_bank

log = logging.getLogger("edge_app.eval.sprites")   # the bank's log lines keep their name


def write_scene(out: str | Path, render: SceneRender) -> dict:
    """Render ``render`` into ``out``: scene.mcap (FrameRecorder), the optional mp4, gt/persons.txt,
    gt/groups.json, gt/target.txt and scene.json (eval/scenes.py's module doc); returns scene.json's dict."""
    from edge_app.progress import progress
    from edge_app.sources.recording import FrameRecorder

    out_dir, s = Path(out), render.settings
    (out_dir / "gt").mkdir(parents=True, exist_ok=True)
    video = None
    if s.write_video:
        video = cv2.VideoWriter(str(out_dir / VIDEO), cv2.VideoWriter_fourcc(*"mp4v"), s.render_hz,
                                (s.image_width, s.image_height))
    with FrameRecorder(out_dir / RECORDING, jpeg_quality=s.jpeg_quality) as rec:
        for frame in progress(render.frames(), total=len(render), desc=f"scene {out_dir.name}", unit="frame"):
            rec.write(frame)
            if video is not None:
                video.write(frame.bgr)
    if video is not None:
        video.release()
    rows = render.persons_rows
    (out_dir / GT_PERSONS).write_text("\n".join(rows) + ("\n" if rows else ""))
    (out_dir / GT_GROUPS).write_text(json.dumps({"frames": render.group_frames}, sort_keys=True))
    (out_dir / GT_TARGET).write_text("\n".join(render.target_rows) + "\n")
    (out_dir / SCENE_FILE).write_text(json.dumps(render.info, indent=1, sort_keys=True))
    return render.info


def make_scene_files(from_dir: str, camera: str, seed: int, out: str | Path, cfg, bank: SpriteBank,
                     settings: Optional[ScenesSettings] = None, vtest_video: Optional[str] = None) -> dict:
    """Plan, render and write one scene into ``out``; returns scene.json's dict. ``vtest_video``:
    the vtest.avi path, needed when the camera's background is ``vtest`` (its plate is cached
    in the bank folder)."""
    if camera not in CAMERAS:
        raise ValueError(f"camera: {camera!r} is not one of {list(CAMERAS)}")
    s = settings or scenes_settings(cfg)
    kind = s.background_still if camera == "still" else s.background_following
    plate = None
    if kind == "vtest":
        if vtest_video is None:
            raise ValueError(f"make_scene: the {camera} background is vtest: pass vtest_video (vtest.avi)")
        plate = cached_vtest_plate(vtest_video, s, bank_folder(cfg, s))
    return write_scene(out, make_scene(from_dir, camera, seed, cfg, bank, settings=s, plate=plate))


def cached_vtest_plate(vtest_video: str, s: ScenesSettings, folder: Path) -> np.ndarray:
    """vtest.avi's empty plate at the scene size, computed once and kept as a PNG in ``folder``."""
    path = Path(folder) / vtest_plate_name(s)
    if path.exists():
        img = cv2.imread(str(path))
        if img is not None:
            return img
    plate = vtest_plate(vtest_video, s)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), plate)
    return plate


def save_bank(bank: SpriteBank, folder: str | Path) -> None:
    """``index.json`` plus one BGRA PNG per sprite (alpha = mask), as ``SpriteBank.load`` reads it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    index = {"version": BANK_VERSION, "sources": bank.sources, "identities": []}
    for name in sorted(bank.identities):
        files = []
        for k, sp in enumerate(bank.identities[name]):
            fname = f"{name}_{k:02d}.png"
            cv2.imwrite(str(folder / fname), np.dstack([sp.bgr, sp.mask]))
            files.append({"file": fname, "source": sp.source})
        index["identities"].append({"name": name, "kind": bank.kinds[name], "sprites": files})
    (folder / "index.json").write_text(json.dumps(index, indent=1, sort_keys=True))


def load_or_build_bank(cfg, s: ScenesSettings, assets: Callable[[], BankAssets], include_vtest: bool = True,
                       folder: Optional[str | Path] = None, rebuild: bool = False,
                       build: Callable = build_bank) -> SpriteBank:
    """The cached bank (built by ``build(cfg, s, assets())`` and saved on first use, or when
    ``rebuild``, or when the cached one is of another version)."""
    folder = Path(folder) if folder else bank_folder(cfg, s, include_vtest)
    if not rebuild and bank_version(folder) == BANK_VERSION:
        return SpriteBank.load(folder)
    if bank_version(folder) is not None and not rebuild:
        log.info("%s: sprite bank version %s, not %d: rebuilt", folder, bank_version(folder), BANK_VERSION)
    bank = build(cfg, s, assets())
    save_bank(bank, folder)
    log.info("sprite bank: %d identities in %s", len(bank.identities), folder)
    return SpriteBank.load(folder)  # what a later run loads (PNG round trip)
