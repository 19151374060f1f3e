"""Pictures of the maze: a top-down RGB view, a GIF or PNG strip of a trial."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np


class TopDownRenderer:
    """Renders the tray seen from above (x to the right, y up) as HxWx3 uint8."""

    def __init__(self, model: mujoco.MjModel, size: int = 480) -> None:
        self._renderer = mujoco.Renderer(model, height=size, width=size)
        self._camera = model.camera("top").id

    def render(self, data: mujoco.MjData) -> np.ndarray:
        self._renderer.update_scene(data, camera=self._camera)
        return self._renderer.render()

    def close(self) -> None:
        self._renderer.close()


class Viewer:
    """MuJoCo's interactive viewer, for render_mode="human"."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise RuntimeError('render_mode="human" needs a display (DISPLAY is unset); use "rgb_array"')
        import mujoco.viewer

        self._handle = mujoco.viewer.launch_passive(model, data)

    def render(self) -> None:
        self._handle.sync()

    def close(self) -> None:
        self._handle.close()


def save_frames(frames: Sequence[np.ndarray], path: str | Path, *, fps: float = 5.0) -> Path:
    """Write frames as an animated GIF (``.gif``) or a horizontal PNG strip (``.png``)."""
    from PIL import Image

    path = Path(path)
    if not frames:
        raise ValueError("no frames to save")
    images = [Image.fromarray(np.asarray(f)) for f in frames]
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    elif path.suffix.lower() == ".png":
        width, height = images[0].size
        strip = Image.new("RGB", (width * len(images), height))
        for i, image in enumerate(images):
            strip.paste(image, (i * width, 0))
        strip.save(path)
    else:
        raise ValueError(f"save frames as .gif or .png, not {path.suffix!r}")
    return path
