"""The GL check: a broken backend gives a clear RuntimeError (never a segfault in-process)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tad_envs import rendering

_MAKE_PIXELS = "import gymnasium, tad_envs; gymnasium.make('TadCheetahSpeed-v0', obs_type='pixels')"
_MAKE_STATE = "import gymnasium, tad_envs; e = gymnasium.make('TadCheetahSpeed-v0'); e.reset(seed=0); print('state ok')"


def _python(code: str, **env_vars: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", rendering.GL_CHECKED_ENV, rendering.SKIP_GL_CHECK_ENV)}
    env.update(env_vars)
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture
def fresh_check(monkeypatch):
    """Forget earlier successful checks of this process."""
    monkeypatch.setattr(rendering, "_passed", set())
    monkeypatch.delenv(rendering.GL_CHECKED_ENV, raising=False)
    monkeypatch.delenv(rendering.SKIP_GL_CHECK_ENV, raising=False)
    return monkeypatch


def test_pixels_without_gl_backend_raise_clear_error():
    # MUJOCO_GL=disable is dm_control's "no renderer": rendering can never work with it.
    result = _python(_MAKE_PIXELS, MUJOCO_GL="disable")
    assert result.returncode == 1, (result.returncode, result.stderr[-2000:])  # an exception, not a signal
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("RuntimeError") and "MUJOCO_GL=disable" in last and "MUJOCO_GL=egl" in last


def test_state_obs_need_no_gl_backend():
    result = _python(_MAKE_STATE, MUJOCO_GL="disable")
    assert result.returncode == 0 and "state ok" in result.stdout, result.stderr[-2000:]


def test_render_mode_alone_needs_gl_only_when_rendering():
    # SB3's make_vec_env passes render_mode="rgb_array" to every env: state training must still work.
    code = (
        "import gymnasium, tad_envs; e = gymnasium.make('TadCheetahSpeed-v0', render_mode='rgb_array'); "
        "e.reset(seed=0); e.step(e.action_space.sample()); print('stepped'); e.render()"
    )
    result = _python(code, MUJOCO_GL="disable")
    assert "stepped" in result.stdout and result.returncode == 1, result.stderr[-2000:]
    assert "MUJOCO_GL=egl" in result.stderr.strip().splitlines()[-1]


def test_invalid_mujoco_gl_value_is_named():
    result = _python(_MAKE_STATE, MUJOCO_GL="no-such-backend")
    assert result.returncode == 1
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("RuntimeError") and "no-such-backend" in last and "MUJOCO_GL=egl" in last


def test_crashing_gl_driver_becomes_runtime_error(fresh_check):
    # Stand-in for a GL driver that segfaults: the child dies from SIGSEGV, we raise.
    fresh_check.setattr(rendering, "_CHILD_SCRIPT", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)")
    with pytest.raises(RuntimeError, match=r"signal 11.*MUJOCO_GL=egl"):
        rendering.check_rendering()


def test_hanging_gl_check_times_out(fresh_check):
    fresh_check.setattr(rendering, "_CHILD_SCRIPT", "import time; time.sleep(30)")
    with pytest.raises(RuntimeError, match="timed out"):
        rendering.check_rendering(timeout=0.5)


def test_successful_check_is_cached(fresh_check):
    fresh_check.setattr(rendering, "_CHILD_SCRIPT", "print('ok', 'egl')")
    fresh_check.setitem(sys.modules, "dm_control._render", type("R", (), {"BACKEND": "egl"}))
    rendering.check_rendering()
    assert os.environ[rendering.GL_CHECKED_ENV] == os.environ.get("MUJOCO_GL", "<unset>")

    def no_subprocess(*args, **kwargs):
        raise AssertionError("the check ran twice")

    fresh_check.setattr(rendering.subprocess, "run", no_subprocess)
    rendering.check_rendering()  # cached: no second subprocess


def test_backend_imported_differently_in_process_is_reported(fresh_check):
    fresh_check.setattr(rendering, "_CHILD_SCRIPT", "print('ok', 'egl')")
    fresh_check.setitem(sys.modules, "dm_control._render", type("R", (), {"BACKEND": "glfw"}))
    with pytest.raises(RuntimeError, match="imported in this process with the OpenGL backend 'glfw'"):
        rendering.check_rendering()


def test_pixels_render_with_egl():
    code = (
        "import gymnasium, tad_envs; e = gymnasium.make('TadCheetahSpeed-v0', obs_type='pixels'); "
        "o, _ = e.reset(seed=0); print('frame', o.shape, o.dtype, int(o.std() > 5)); e.close()"
    )
    result = _python(code, MUJOCO_GL="egl")
    if result.returncode == 1 and "RuntimeError: MuJoCo cannot render" in result.stderr:
        pytest.skip("EGL rendering is not available on this machine")
    assert result.returncode == 0, result.stderr[-2000:]
    assert "frame (64, 64, 3) uint8 1" in result.stdout


# What PyOpenGL prints under MUJOCO_GL=osmesa without libOSMesa: the real error, then shutdown noise
# from dm_control's context hooks, whose last line used to be the one reported.
_NO_OSMESA_CHILD = """
import atexit, sys
def _free_at_exit():
    raise RuntimeError("cannot schedule new futures after shutdown")
atexit.register(_free_at_exit)
class NullFunctionError(Exception):
    pass
NullFunctionError.__module__ = "OpenGL.error"
raise NullFunctionError("Attempt to call an undefined function OSMesaCreateContextExt: the library it belongs to "
                        "was not found on this machine. Check bool(OSMesaCreateContextExt) before calling.")
"""


def test_missing_osmesa_library_is_named(fresh_check):
    fresh_check.setenv("MUJOCO_GL", "osmesa")
    fresh_check.setattr(rendering, "_CHILD_SCRIPT", _NO_OSMESA_CHILD)
    with pytest.raises(RuntimeError) as info:
        rendering.check_rendering()
    message = str(info.value)
    assert "needs libOSMesa" in message and "apt-get install libosmesa6" in message and "MUJOCO_GL=egl" in message
    assert "OSMesaCreateContextExt" in message and "cannot schedule new futures" not in message


def test_main_error_skips_shutdown_tracebacks():
    stderr = (
        "Traceback (most recent call last):\n  File \"<string>\", line 3, in <module>\n"
        "ValueError: the real one\n"
        "Exception ignored in atexit callback: <function f at 0x1>\nTraceback (most recent call last):\n"
        "  File \"x.py\", line 1, in f\nRuntimeError: cannot schedule new futures after shutdown\n"
    )
    assert rendering.main_error(stderr) == "ValueError: the real one"


def test_making_envs_logs_no_deprecation_or_display_noise():
    # No MUJOCO_GL and no DISPLAY: dm_control's GLFW display warning is silenced, and no model compiles with
    # the deprecated settotalmass (dm_control's cheetah, Gymnasium's half cheetah).
    code = (
        "import gymnasium, tad_envs\n"
        "for env_id in ('TadCheetahSpeed-v0', 'TadCheetahMix-v0', 'TadHalfCheetahVel-v0'):\n"
        "    e = gymnasium.make(env_id); e.reset(seed=0); e.step(e.action_space.sample())\n"
        "print('made')\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    result = subprocess.run([sys.executable, "-W", "default", "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and "made" in result.stdout, result.stderr[-2000:]
    output = result.stdout + result.stderr
    assert "settotalmass" not in output and "DISPLAY" not in output, output[-2000:]
