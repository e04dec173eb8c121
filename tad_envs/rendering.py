"""A once-per-process check that MuJoCo can render, done in a subprocess.

Creating an OpenGL context on a headless machine without a usable backend can crash the
interpreter (a segfault inside the GL driver) or fail deep inside dm_control with a message
that does not say what to do. Before an environment renders in-process, :func:`check_rendering`
renders one tiny frame in a child Python with the same environment variables; if the child
fails, dies from a signal or hangs, we raise a ``RuntimeError`` that names the fix
(``MUJOCO_GL=egl`` or ``osmesa``). A success is cached in the process and exported in
``TAD_ENVS_GL_CHECKED`` so that worker processes (SubprocVecEnv) skip the check.
"""

from __future__ import annotations

import ctypes.util
import os
import re
import subprocess
import sys

__all__ = ["GL_CHECKED_ENV", "SKIP_GL_CHECK_ENV", "check_rendering"]

#: set to the MUJOCO_GL value for which the check passed (inherited by child processes)
GL_CHECKED_ENV = "TAD_ENVS_GL_CHECKED"
#: set to "1" to skip the check (you know rendering works)
SKIP_GL_CHECK_ENV = "TAD_ENVS_SKIP_GL_CHECK"

_UNSET = "<unset>"

# dm_control's own renderer (what the environments use), one 8x8 frame of a one-geom model.
_CHILD_SCRIPT = """
from dm_control import mujoco
physics = mujoco.Physics.from_xml_string(
    '<mujoco><worldbody><light pos="0 0 2"/><geom type="sphere" size=".1"/>'
    '<camera name="c" pos="0 -1 0" xyaxes="1 0 0 0 0 1"/></worldbody></mujoco>')
frame = physics.render(height=8, width=8, camera_id=0)
assert frame.shape == (8, 8, 3), frame.shape
physics.free()
from dm_control import _render
print("ok", _render.BACKEND)
"""

_passed: set[str] = set()


_EXCEPTION_LINE = re.compile(r"^[A-Za-z_][\w.]*(Error|Exception|Exit|Interrupt)\b")


def main_error(stderr: str) -> str:
    """The exception that ended a Python process, from its stderr.

    Tracebacks printed under an ``Exception ignored in ...`` header (atexit and ``__del__`` hooks that fail
    while the interpreter shuts down, e.g. PyOpenGL's "cannot schedule new futures after shutdown") come
    after the real error and are skipped.
    """
    lines = stderr.strip().splitlines()
    error, ignored = None, False
    for i, line in enumerate(lines):
        if line.startswith("Exception ignored"):
            ignored = True
        elif line.startswith("Traceback (most recent call last)"):
            ignored = i > 0 and lines[i - 1].startswith("Exception ignored")
        elif not ignored and _EXCEPTION_LINE.match(line):
            error = line
    return error or (lines[-1] if lines else "(no output)")


def missing_library(backend: str, error: str) -> str | None:
    """A sentence naming the GL library that ``MUJOCO_GL=backend`` needs and the system lacks, else None."""
    if backend == "osmesa" and ("OSMesa" in error or ctypes.util.find_library("OSMesa") is None):
        return (
            "MUJOCO_GL=osmesa needs libOSMesa (Mesa's off-screen software renderer), which was not found on this "
            "machine: install it (Debian/Ubuntu: apt-get install libosmesa6; conda: mesalib) or use MUJOCO_GL=egl."
        )
    if backend == "egl" and ("EGL" in error and ctypes.util.find_library("EGL") is None):
        return (
            "MUJOCO_GL=egl needs libEGL, which was not found on this machine: install it "
            "(Debian/Ubuntu: apt-get install libegl1) or use MUJOCO_GL=osmesa."
        )
    return None


def _backend() -> str:
    return os.environ.get("MUJOCO_GL", _UNSET)


def check_rendering(timeout: float = 120.0) -> None:
    """Raise ``RuntimeError`` unless dm_control can render with the current ``MUJOCO_GL``.

    :param timeout: seconds the child process may take (it imports dm_control)
    """
    backend = _backend()
    if backend in _passed or os.environ.get(GL_CHECKED_ENV) == backend or os.environ.get(SKIP_GL_CHECK_ENV) == "1":
        return
    hint = (
        "Pixel observations and render() need an OpenGL backend for MuJoCo: on a headless machine "
        "set MUJOCO_GL=egl (GPU or Mesa libEGL) or MUJOCO_GL=osmesa (CPU, needs libOSMesa) in the "
        "environment before Python starts; state observations (obs_type='state') need neither."
    )
    try:
        result = subprocess.run(
            [sys.executable, "-c", _CHILD_SCRIPT],
            env=dict(os.environ),
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired as exc:
        raise RuntimeError(f"MuJoCo rendering check timed out after {timeout:.0f}s with MUJOCO_GL={backend}. {hint}") from exc
    last_line = (result.stdout.strip().splitlines() or [""])[-1].split()
    if result.returncode != 0 or len(last_line) != 2 or last_line[0] != "ok":
        if result.returncode < 0:
            how = f"the test process was killed by signal {-result.returncode} (a crash in the GL driver)"
        else:
            how = f"the test process exited with status {result.returncode}"
        error = main_error(result.stderr)
        missing = missing_library(backend, error)
        if missing is not None:
            raise RuntimeError(f"MuJoCo cannot render: {missing} (the test process failed with {error!r})")
        raise RuntimeError(f"MuJoCo cannot render with MUJOCO_GL={backend}: {how}, error: {error!r}. {hint}")
    child_backend = last_line[1]
    # dm_control picks its backend once, at import: if this process imported it under another
    # MUJOCO_GL than the one the child just rendered with, rendering here would still fail.
    render_module = sys.modules.get("dm_control._render")
    if render_module is not None and str(render_module.BACKEND) != child_backend:
        raise RuntimeError(
            f"dm_control was imported in this process with the OpenGL backend {render_module.BACKEND!r}, but "
            f"MUJOCO_GL={backend} renders with {child_backend!r}: set MUJOCO_GL before anything imports dm_control. {hint}"
        )
    _passed.add(backend)
    os.environ[GL_CHECKED_ENV] = backend
