"""MJCF models without MuJoCo's deprecated compile-time ``settotalmass``.

dm_control's ``cheetah.xml`` and Gymnasium's ``half_cheetah.xml`` set ``<compiler settotalmass="14"/>``,
which MuJoCo now reports as deprecated on every compile (once per environment). MuJoCo's own advice is
to call ``mj_setTotalmass`` and ``mj_setConst`` on the compiled model instead; :func:`split_total_mass`
takes the attribute out of the XML and :func:`set_total_mass` applies it afterwards, which gives the same
model field for field (``tests/test_envs_dmc.py`` and ``tests/test_envs_mujoco.py`` compare them).
"""

from __future__ import annotations

import re

import mujoco

_SETTOTALMASS = re.compile(r"""\s+settotalmass\s*=\s*["']([^"']+)["']""")


def split_total_mass(xml: str | bytes) -> tuple[str, float | None]:
    """``(xml without settotalmass, its value)``; the value is None when the XML does not set it."""
    text = xml.decode() if isinstance(xml, bytes) else xml
    match = _SETTOTALMASS.search(text)
    if match is None:
        return text, None
    return text[: match.start()] + text[match.end() :], float(match.group(1))


def set_total_mass(model: mujoco.MjModel, data: mujoco.MjData, total_mass: float | None) -> None:
    """Scale the body masses and inertias to ``total_mass`` and recompute derived constants (no-op for None)."""
    if total_mass is None:
        return
    mujoco.mj_setTotalmass(model, total_mass)
    mujoco.mj_setConst(model, data)
