"""Network building blocks shared by the world model, the RSSM and the behaviour learner.

Symlog squashing, MLPs run through the functional ops (:func:`run_mlp`: the sequential loops of filtering,
imagination and acting call them once per step, where ``nn.Module.__call__`` rivals the arithmetic), the diagonal
Gaussian KL, and the ``torch.compile`` switch with its eager fallback.
"""

from __future__ import annotations

import os
import warnings
import weakref
from typing import Any, Callable

import torch as th
from torch import nn
from torch.nn import functional as F

COMPILE_ENV = "SB3_TAD_COMPILE"


def compile_setting(requested: bool = False) -> bool:
    """Whether the training rollouts run through ``torch.compile``: the environment variable ``SB3_TAD_COMPILE``
    (``1``/``0``, ``true``/``false``, ``on``/``off``) when set, else ``requested`` (the policy kwarg ``compile``)."""
    value = os.environ.get(COMPILE_ENV, "").strip().lower()
    if value in ("1", "true", "yes", "on"):
        return True
    if value in ("0", "false", "no", "off"):
        return False
    if value:
        raise ValueError(f"{COMPILE_ENV} must be 1/0 (true/false, on/off), got {os.environ[COMPILE_ENV]!r}")
    return bool(requested)


# Compiled rollouts per world model (outside the module: state dicts, pickling and deep copies never see them).
_COMPILED: "weakref.WeakKeyDictionary[nn.Module, dict[tuple[str, int], tuple[Any, Any, Any]]]" = weakref.WeakKeyDictionary()
# Regions whose compile failed, per holder: they run eagerly for good.
_FAILED: "weakref.WeakKeyDictionary[nn.Module, set[str]]" = weakref.WeakKeyDictionary()


# Optimisers whose ``fused=True`` step (one multi-tensor kernel per step instead of ~10 kernels per parameter) is
# used by default; a user's ``foreach`` / ``fused`` argument wins.
_FUSABLE_OPTIMIZERS = (th.optim.Adam, th.optim.AdamW)


def make_optimizer(optimizer_class: type[th.optim.Optimizer], params: Any, lr: float, kwargs: dict[str, Any]) -> th.optim.Optimizer:
    """``optimizer_class(params, lr=lr, **kwargs)``; Adam / AdamW get ``fused=True`` unless ``kwargs`` names ``fused``
    or ``foreach``. On CPU the fused step of the world model's 45 tensors takes 0.8 ms instead of 2.5 ms (2% of an
    update at the defaults, benchmarks/README.md); the values differ from the per-tensor loop by float rounding."""
    kwargs = dict(kwargs)
    if optimizer_class in _FUSABLE_OPTIMIZERS and "fused" not in kwargs and "foreach" not in kwargs:
        kwargs["fused"] = True
    return optimizer_class(params, lr=lr, **kwargs)


# copysign(v, x) is sign(x) * v for v >= 0 (up to the sign of a zero), in one kernel instead of two.
def symlog(x: th.Tensor) -> th.Tensor:
    """DreamerV3's ``sign(x) log(1 + |x|)``: compresses large magnitudes, identity-like near 0."""
    return th.copysign(th.log1p(th.abs(x)), x)


def symexp(x: th.Tensor) -> th.Tensor:
    """Inverse of :func:`symlog`."""
    return th.copysign(th.expm1(th.abs(x)), x)


def mlp(in_dim: int, out_dim: int, hidden: int, n_layers: int, act: type[nn.Module] = nn.ELU) -> nn.Sequential:
    """``n_layers`` hidden layers of width ``hidden`` then a linear output."""
    layers: list[nn.Module] = []
    dim = in_dim
    for _ in range(n_layers):
        layers += [nn.Linear(dim, hidden), act()]
        dim = hidden
    layers.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*layers)


class _ExpELU(th.autograd.Function):
    """ELU (alpha 1) as ``max(exp(min(x, 0)) - 1, x)``, with gradient ``grad * exp(min(x, 0))``.

    On CPU ``exp`` is several times cheaper than the ``expm1`` inside ``F.elu`` and its backward, and the saved
    ``exp(min(x, 0))`` *is* the derivative (1 where ``x > 0``), so backward is one multiplication. Where
    ``x > 0``, ``e - 1`` is exactly 0 so the max is exactly ``x``; where ``x <= 0``, ``expm1(x) >= x``, so the max
    only replaces a rounded ``exp(x) - 1`` that fell below ``x`` by ``x``, which is closer to ``expm1(x)``. Values
    differ from ``F.elu`` by at most an ulp of 1 (6e-8). Four kernels (clamp, exp, sub, max) and two buffers.
    """

    @staticmethod
    def forward(ctx: Any, x: th.Tensor) -> th.Tensor:  # type: ignore[override]
        e = th.clamp(x, max=0.0).exp_()
        ctx.save_for_backward(e)
        out = e - 1.0
        return th.maximum(out, x, out=out)

    @staticmethod
    def backward(ctx: Any, grad: th.Tensor) -> th.Tensor:  # type: ignore[override]
        (e,) = ctx.saved_tensors
        return grad * e


# Below this many elements the autograd.Function's fixed cost outweighs the cheaper exp (benchmarks/README.md).
_EXP_ELU_MIN_NUMEL = 16384


def elu(x: th.Tensor) -> th.Tensor:
    """``F.elu(x)`` (alpha 1); large CPU tensors take the cheaper exp-based form of :class:`_ExpELU`."""
    if x.numel() >= _EXP_ELU_MIN_NUMEL and x.device.type == "cpu" and x.dtype == th.float32:
        return _ExpELU.apply(x)
    return F.elu(x)


def run_mlp(net: nn.Sequential, x: th.Tensor) -> th.Tensor:
    """``net(x)`` for an :func:`mlp`, calling ``F.linear``/``F.elu`` directly.

    Same arithmetic as ``net(x)``; it skips ``nn.Module.__call__`` per layer, which costs as much as a small
    layer itself in the sequential imagination/filtering loops and in per-step acting. Plain ``nn.Linear`` layers
    are read from ``_parameters`` (``layer.weight`` goes through ``nn.Module.__getattr__``, a Python call);
    anything else, parametrized layers included (their type is a subclass), goes through ``layer(x)``.
    """
    for layer in net._modules.values():
        kind = type(layer)
        if kind is nn.Linear:
            params = layer._parameters
            x = F.linear(x, params["weight"], params["bias"])
        elif kind is nn.ELU and layer.alpha == 1.0 and not layer.inplace:
            x = elu(x)
        else:
            x = layer(x)
    return x


def gaussian_kl(mean_q: th.Tensor, std_q: th.Tensor, mean_p: th.Tensor, std_p: th.Tensor) -> th.Tensor:
    """``KL(q || p)`` of diagonal Gaussians, summed over the last dim (closed form; no distribution objects)."""
    var_ratio = (std_q / std_p) ** 2
    t1 = ((mean_q - mean_p) / std_p) ** 2
    return 0.5 * (var_ratio + t1 - 1.0 - th.log(var_ratio)).sum(-1)


def _compiled_call(holder: nn.Module, name: str, owner: nn.Module | None, make: Callable[[], Callable[..., Any]], args: tuple) -> Any:
    """``make()(*args)`` through ``torch.compile``, built once per ``(holder, name, owner)``. When compiling fails: a
    warning that names the reason, and the eager function for that region from then on (the holder's other regions
    keep compiling; :func:`failed_regions` lists the ones that fell back)."""
    cache = _COMPILED.setdefault(holder, {})
    if name in _FAILED.get(holder, ()):
        return make()(*args)
    key = (name, id(owner))
    entry = cache.get(key)
    if entry is None or (owner is not None and entry[0]() is not owner):
        fn = make()
        entry = (weakref.ref(owner) if owner is not None else None, th.compile(fn, dynamic=False), fn)
        cache[key] = entry
    try:
        return entry[1](*args)
    except Exception as error:  # noqa: BLE001 - any compiler failure: fall back, loudly
        warnings.warn(
            f"sb3_tad: torch.compile of the {name} loop failed ({type(error).__name__}: {str(error)[:500]}); running "
            f"it eagerly from now on (turn compiling off with {COMPILE_ENV}=0 or policy_kwargs compile=False)",
            RuntimeWarning,
            stacklevel=3,
        )
        _FAILED.setdefault(holder, set()).add(name)
        for k in [k for k in cache if k[0] == name]:
            del cache[k]
        return entry[2](*args)


def compiling(holder: nn.Module, name: str) -> bool:
    """Whether ``holder``'s region ``name`` runs through ``torch.compile``: ``holder.use_compile`` on and the
    region has not fallen back to eager."""
    return bool(getattr(holder, "use_compile", False)) and name not in _FAILED.get(holder, ())


def failed_regions(holder: nn.Module) -> set[str]:
    """The compiled regions of ``holder`` that failed to compile and run eagerly (see :func:`_compiled_call`)."""
    return set(_FAILED.get(holder, ()))
