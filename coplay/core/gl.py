"""Pick a working OpenGL backend for MuJoCo before mujoco is first imported.

MuJoCo reads MUJOCO_GL once, at import. Without a display, GLFW cannot open a
context, while EGL (Mesa's, on these machines) renders off-screen; with a
display, GLFW also serves the interactive viewer. A value the user set wins.
"""

import os

if "MUJOCO_GL" not in os.environ:
    os.environ["MUJOCO_GL"] = "glfw" if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") else "egl"
