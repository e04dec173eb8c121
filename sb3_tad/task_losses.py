"""
TAD's task-context term: a head ``p(M | h_t, s_t)`` on the world model's latent state, trained to
recognise the task from the history the latent summarises.

Three kinds (the paper's variants):

* ``"ce"`` (TAD-CE): cross-entropy on the training-task index.
* ``"sc"`` (TAD-SC): supervised contrastive loss (paper Eq. 8, Khosla et al. 2020 SupCon): embeddings
  of steps from the same task attract, others repel. Two forms (``positives=``):

  - ``"pooled"`` (default, ours): all ``B x T`` steps of the batch are pooled; every step is an anchor
    whose positives are *all* other steps of its task, contrasted against all other steps
    (SupCon's ``L_out``, averaged over the positives).
  - ``"per_step"`` (the authors' code, ``main.py``): a separate contrast at each time step ``t``
    across the ``B`` sequences of the batch; each anchor has *one* positive, the first other
    sequence (in batch order) of its task at that ``t``, contrasted against the other ``B - 1``
    sequences at ``t``; the loss is the mean over anchors at each ``t``, then the mean over ``t``.
    Anchors without a same-task sequence at their ``t`` are left out (the authors' code would
    take the first other sequence as the positive whatever its task).

  The two agree when ``T = 1`` and every anchor has exactly one positive.
* ``"param"`` (TAD-Continuous): regression of the task parameter vector (MSE).

Every loss accepts tensors with any leading dims (e.g. ``(B, T, D)``) and flattens them, and an
optional mask over those leading dims (nonzero = the step counts).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch as th
import torch.nn.functional as F
from torch import nn

from sb3_tad.config import build_config, check_choice, check_number, check_positive_int

TASK_LOSS_KINDS = ("ce", "sc", "param", None)
SC_POSITIVES = ("pooled", "per_step")


@dataclass(frozen=True)
class TaskLossConfig:
    """The task term's settings (``task_loss_kwargs`` of :class:`sb3_tad.TAD`; the kind is ``task_loss`` itself).

    :param weight: weight of the task term in the world-model loss
    :param sc_temperature: temperature of the supervised contrastive loss (0.1 in the paper)
    :param sc_positives: supervised contrastive form: ``"pooled"`` (all B x T steps, every same-task step a
        positive) or ``"per_step"`` (the authors': per time step across the batch, one positive per anchor)
    :param n_tasks: number of training tasks (the labels of ``info["task_id"]``); inferred from the env's
        ``task_distribution`` when None
    :param task_param_dim: task vector size (``info["task_vector"]``); inferred from the task distribution when None
    """

    weight: float = 1.0
    sc_temperature: float = 0.1
    sc_positives: str = "pooled"
    n_tasks: int | None = None
    task_param_dim: int | None = None

    def __post_init__(self) -> None:
        check_number("weight", self.weight, low=0.0)
        check_number("sc_temperature", self.sc_temperature, low=0.0, open_low=True)
        check_choice("sc_positives", self.sc_positives, SC_POSITIVES)
        if self.n_tasks is not None:
            check_positive_int("n_tasks", self.n_tasks)
        if self.task_param_dim is not None and self.task_param_dim != 0:
            check_positive_int("task_param_dim", self.task_param_dim)

    @classmethod
    def build(cls, value: TaskLossConfig | Mapping[str, Any] | None) -> TaskLossConfig:
        """From ``task_loss_kwargs`` (a dict, an instance or None); unknown keys raise ``ValueError``."""
        return build_config(cls, value, "task_loss_kwargs")


def _flatten(values: th.Tensor, name: str, min_dim: int = 2) -> th.Tensor:
    if not isinstance(values, th.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(values).__name__}")
    if values.dim() < min_dim:
        raise ValueError(f"{name} must have shape (..., D), got {tuple(values.shape)}")
    return values.reshape(-1, values.shape[-1])


def _flatten_labels(labels: th.Tensor, leading: tuple[int, ...], name: str) -> th.Tensor:
    if not isinstance(labels, th.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(labels).__name__}")
    if tuple(labels.shape) != leading:
        raise ValueError(f"{name} has shape {tuple(labels.shape)}, expected the leading dims {leading} of the features")
    return labels.reshape(-1)


def _flatten_mask(mask: th.Tensor | None, leading: tuple[int, ...], device: th.device) -> th.Tensor | None:
    if mask is None:
        return None
    mask = _flatten_labels(mask, leading, "mask")
    return (mask != 0).to(device)


def _zero_with_grad(values: th.Tensor) -> th.Tensor:
    # A zero that is still connected to the graph, so backward() works and adds nothing.
    return values.sum() * 0.0


def cross_entropy_task_loss(
    logits: th.Tensor,
    task_id: th.Tensor,
    mask: th.Tensor | None = None,
) -> tuple[th.Tensor, th.Tensor]:
    """
    TAD-CE: cross-entropy of task logits against the training-task index.

    :param logits: ``(..., n_tasks)`` unnormalised task scores
    :param task_id: ``(...)`` integer task indices in ``[0, n_tasks)``
    :param mask: ``(...)`` steps to include (nonzero); None includes all
    :return: mean loss over included steps (0 with grad when none) and their accuracy (detached, NaN when none)
    """
    leading = tuple(logits.shape[:-1]) if isinstance(logits, th.Tensor) else ()
    flat_logits = _flatten(logits, "logits")
    flat_ids = _flatten_labels(task_id, leading, "task_id")
    if flat_ids.dtype.is_floating_point or flat_ids.dtype == th.bool:
        raise TypeError(f"task_id must be an integer tensor, got {flat_ids.dtype}")
    n_tasks = flat_logits.shape[-1]
    flat_ids = flat_ids.to(flat_logits.device).long()
    flat_mask = _flatten_mask(mask, leading, flat_logits.device)
    if flat_mask is not None:
        flat_logits, flat_ids = flat_logits[flat_mask], flat_ids[flat_mask]
    if flat_ids.numel() == 0:
        return _zero_with_grad(logits), th.tensor(float("nan"), device=logits.device)
    if int(flat_ids.min()) < 0 or int(flat_ids.max()) >= n_tasks:
        raise ValueError(
            f"task_id values must lie in [0, {n_tasks}) for {n_tasks} logits, got range "
            f"[{int(flat_ids.min())}, {int(flat_ids.max())}]"
        )
    loss = F.cross_entropy(flat_logits, flat_ids)
    accuracy = (flat_logits.detach().argmax(dim=-1) == flat_ids).float().mean()
    return loss, accuracy


def supervised_contrastive_loss(
    embeddings: th.Tensor,
    task_id: th.Tensor,
    temperature: float = 0.1,
    mask: th.Tensor | None = None,
    max_samples: int | None = None,
    positives: str = "pooled",
) -> th.Tensor:
    """
    TAD-SC: supervised contrastive loss (paper Eq. 8; Khosla et al., 2020, the ``L_out`` form).

    With ``z`` the L2-normalised embeddings, for each anchor ``i`` with positives ``P(i)``:
    ``-1/|P(i)| sum_{p in P(i)} log( exp(z_i.z_p / tau) / sum_{a in A(i)} exp(z_i.z_a / tau) )``.

    * ``positives="pooled"``: the steps of all leading dims are pooled; ``A(i)`` is every other step,
      ``P(i)`` every other step of ``i``'s task; the mean over anchors with at least one positive.
    * ``positives="per_step"`` (the authors' form): ``embeddings`` is ``(B, T, D)`` (or ``(B, D)``, one
      time step); at each ``t``, ``A(i)`` is every other sequence ``b != i`` at ``t`` and ``P(i)`` is one
      sequence, the lowest-index ``b != i`` of ``i``'s task at ``t``; the mean over the anchors of each
      ``t`` that have a positive, then the mean over the ``t`` that have such an anchor.

    Masked-out steps are neither anchors nor contrasted against.

    :param embeddings: ``(..., D)`` task embeddings (scale is irrelevant: they are normalised);
        ``(B, T, D)`` or ``(B, D)`` for ``positives="per_step"``
    :param task_id: ``(...)`` task labels (the leading dims of ``embeddings``)
    :param temperature: ``tau`` > 0; lower sharpens the similarity distribution
    :param mask: ``(...)`` steps to include (nonzero); None includes all
    :param max_samples: ``"pooled"`` only: if set and more steps are included, a uniformly random subset of
        this many steps is used (the cost is quadratic in the number of steps)
    :param positives: ``"pooled"`` or ``"per_step"``, see above
    :return: scalar loss; 0 with grad when no anchor has a positive
    """
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    if positives not in SC_POSITIVES:
        raise ValueError(f"unknown positives {positives!r}: expected one of {SC_POSITIVES}")
    if positives == "per_step":
        if max_samples is not None:
            raise ValueError(f"max_samples applies to positives='pooled' only, got max_samples={max_samples} with 'per_step'")
        return _per_step_supervised_contrastive_loss(embeddings, task_id, temperature, mask)
    if max_samples is not None and max_samples < 2:
        raise ValueError(f"max_samples must be >= 2 (a pair is needed for a positive), got {max_samples}")
    leading = tuple(embeddings.shape[:-1]) if isinstance(embeddings, th.Tensor) else ()
    z = _flatten(embeddings, "embeddings")
    labels = _flatten_labels(task_id, leading, "task_id").to(z.device)
    flat_mask = _flatten_mask(mask, leading, z.device)
    if flat_mask is not None:
        z, labels = z[flat_mask], labels[flat_mask]
    if max_samples is not None and z.shape[0] > max_samples:
        keep = th.randperm(z.shape[0], device=z.device)[:max_samples]
        z, labels = z[keep], labels[keep]
    n = z.shape[0]
    if n < 2:
        return _zero_with_grad(embeddings)

    z = F.normalize(z, dim=-1)
    logits = z @ z.T / temperature
    self_mask = th.eye(n, dtype=th.bool, device=z.device)
    # Exclude a == i from the denominator; logsumexp subtracts the row max, so this is stable for small tau.
    log_denominator = th.logsumexp(logits.masked_fill(self_mask, -math.inf), dim=1, keepdim=True)
    log_prob = logits - log_denominator
    positives = (labels[:, None] == labels[None, :]) & ~self_mask
    n_positives = positives.sum(dim=1)
    has_positive = n_positives > 0
    if not bool(has_positive.any()):
        return _zero_with_grad(embeddings)
    # masked_fill (not multiplication) so the -inf-free diagonal never meets a 0 * inf.
    mean_log_prob_pos = log_prob.masked_fill(~positives, 0.0).sum(dim=1)[has_positive] / n_positives[has_positive]
    return -mean_log_prob_pos.mean()


def _per_step_supervised_contrastive_loss(
    embeddings: th.Tensor,
    task_id: th.Tensor,
    temperature: float,
    mask: th.Tensor | None,
) -> th.Tensor:
    """The ``positives="per_step"`` form of :func:`supervised_contrastive_loss`."""
    if not isinstance(embeddings, th.Tensor):
        raise TypeError(f"embeddings must be a torch.Tensor, got {type(embeddings).__name__}")
    if embeddings.dim() not in (2, 3):
        raise ValueError(f"positives='per_step' needs embeddings of shape (B, T, D) or (B, D), got {tuple(embeddings.shape)}")
    leading = tuple(embeddings.shape[:-1])
    labels = _flatten_labels(task_id, leading, "task_id").reshape(leading).to(embeddings.device)
    valid = th.ones(leading, dtype=th.bool, device=embeddings.device)
    if mask is not None:
        valid = _flatten_mask(mask, leading, embeddings.device).reshape(leading)  # type: ignore[union-attr]
    if embeddings.dim() == 2:
        embeddings, labels, valid = embeddings[:, None], labels[:, None], valid[:, None]
    n = embeddings.shape[0]
    # Time-major: one (B, B) contrast per time step.
    z = F.normalize(embeddings, dim=-1).transpose(0, 1)  # (T, B, D)
    labels, valid = labels.T, valid.T  # (T, B)
    logits = z @ z.transpose(1, 2) / temperature  # (T, B, B)
    others = ~th.eye(n, dtype=th.bool, device=z.device)
    candidates = valid[:, None, :] & others  # a included and a != i
    # Rows without a candidate are never anchors; fill them with 0 so their logsumexp stays finite.
    filled = logits.masked_fill(~candidates, -math.inf).masked_fill(~candidates.any(-1, keepdim=True), 0.0)
    log_prob = logits - th.logsumexp(filled, dim=-1, keepdim=True)
    same_task = candidates & (labels[:, :, None] == labels[:, None, :])
    first_positive = same_task & (same_task.long().cumsum(dim=-1) == 1)
    anchors = valid & same_task.any(dim=-1)  # (T, B)
    if not bool(anchors.any()):
        return _zero_with_grad(embeddings)
    anchor_log_prob = log_prob.masked_fill(~first_positive, 0.0).sum(dim=-1)  # (T, B)
    n_anchors = anchors.sum(dim=1)  # (T,)
    steps = n_anchors > 0
    per_step = -(anchor_log_prob.masked_fill(~anchors, 0.0).sum(dim=1)[steps] / n_anchors[steps])
    return per_step.mean()


def nearest_centroid_accuracy(
    embeddings: th.Tensor,
    task_id: th.Tensor,
    mask: th.Tensor | None = None,
) -> th.Tensor:
    """
    How well SC embeddings separate tasks: the fraction of steps whose normalised embedding is closest
    (cosine) to the centroid of its own task, centroids computed on the same steps. Detached.

    :param embeddings: ``(..., D)`` embeddings
    :param task_id: ``(...)`` task labels
    :param mask: ``(...)`` steps to include (nonzero)
    :return: scalar accuracy (NaN when no step is included)
    """
    leading = tuple(embeddings.shape[:-1])
    with th.no_grad():
        z = F.normalize(_flatten(embeddings, "embeddings"), dim=-1)
        labels = _flatten_labels(task_id, leading, "task_id").to(z.device).long()
        flat_mask = _flatten_mask(mask, leading, z.device)
        if flat_mask is not None:
            z, labels = z[flat_mask], labels[flat_mask]
        if labels.numel() == 0:
            return th.tensor(float("nan"), device=embeddings.device)
        present, inverse = th.unique(labels, return_inverse=True)
        centroids = th.zeros(len(present), z.shape[1], device=z.device, dtype=z.dtype).index_add_(0, inverse, z)
        centroids = F.normalize(centroids, dim=-1)
        return ((z @ centroids.T).argmax(dim=1) == inverse).float().mean()


def task_parameter_loss(
    pred: th.Tensor,
    target: th.Tensor,
    mask: th.Tensor | None = None,
) -> th.Tensor:
    """
    TAD-Continuous: mean squared error on the task parameter vector.

    :param pred: ``(..., P)`` predicted task parameters
    :param target: ``(..., P)`` true task parameters (``info["task_vector"]``)
    :param mask: ``(...)`` steps to include (nonzero); None includes all
    :return: MSE averaged over included steps and parameters (0 with grad when none)
    """
    if not isinstance(target, th.Tensor):
        raise TypeError(f"target must be a torch.Tensor, got {type(target).__name__}")
    if isinstance(pred, th.Tensor) and pred.shape != target.shape:
        raise ValueError(f"pred has shape {tuple(pred.shape)} but target has shape {tuple(target.shape)}")
    leading = tuple(pred.shape[:-1]) if isinstance(pred, th.Tensor) else ()
    flat_pred = _flatten(pred, "pred")
    flat_target = _flatten(target, "target").to(device=flat_pred.device, dtype=flat_pred.dtype)
    flat_mask = _flatten_mask(mask, leading, flat_pred.device)
    if flat_mask is not None:
        flat_pred, flat_target = flat_pred[flat_mask], flat_target[flat_mask]
    if flat_pred.numel() == 0:
        return _zero_with_grad(pred)
    return F.mse_loss(flat_pred, flat_target)


class TaskHead(nn.Module):
    """
    The paper's task head ``p(M | h_t, s_t)``: a 3-layer MLP (Linear-act-Linear-act-Linear) on the
    world model's features.

    :param in_dim: Feature size (deterministic + stochastic state)
    :param out_dim: ``n_tasks`` logits for "ce", the embedding size for "sc", the parameter size for "param"
    :param hidden: Hidden layer width
    :param act: Activation class
    """

    def __init__(self, in_dim: int, out_dim: int, hidden: int = 256, act: type[nn.Module] = nn.ELU):
        super().__init__()
        for name, value in (("in_dim", in_dim), ("out_dim", out_dim), ("hidden", hidden)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"TaskHead {name} must be a positive int, got {value!r}")
        self.in_dim = in_dim
        self.out_dim = out_dim
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden),
            act(),
            nn.Linear(hidden, hidden),
            act(),
            nn.Linear(hidden, out_dim),
        )

    def forward(self, features: th.Tensor) -> th.Tensor:
        """
        :param features: ``(..., in_dim)``
        :return: ``(..., out_dim)``
        """
        if features.shape[-1] != self.in_dim:
            raise ValueError(f"TaskHead expects features of size {self.in_dim}, got shape {tuple(features.shape)}")
        return self.net(features)


def task_term(
    kind: str | None,
    head_output: th.Tensor | None,
    task_id: th.Tensor | None = None,
    task_params: th.Tensor | None = None,
    mask: th.Tensor | None = None,
    temperature: float = 0.1,
    max_samples: int | None = None,
    positives: str = "pooled",
) -> tuple[th.Tensor, dict[str, float]]:
    """
    The task term of the world-model loss, by kind.

    :param kind: One of ``TASK_LOSS_KINDS``: "ce", "sc", "param", or None (no task term: Dreamer)
    :param head_output: ``(..., out_dim)`` TaskHead output (ignored for None)
    :param task_id: ``(...)`` task indices (needed for "ce" and "sc")
    :param task_params: ``(..., P)`` task parameter vectors (needed for "param")
    :param mask: ``(...)`` steps to include (nonzero)
    :param temperature: SupCon temperature ("sc")
    :param max_samples: SupCon subsample size ("sc", ``positives="pooled"``)
    :param positives: SupCon form ("sc"): ``"pooled"`` or ``"per_step"`` (:func:`supervised_contrastive_loss`)
    :return: scalar loss and metrics ``{"task_loss": ..., "task_accuracy": ...}`` (accuracy for "ce", and
        nearest-centroid accuracy for "sc")
    """
    if kind not in TASK_LOSS_KINDS:
        raise ValueError(f"unknown task loss kind {kind!r}; expected one of {TASK_LOSS_KINDS}")
    if positives not in SC_POSITIVES:
        raise ValueError(f"unknown SupCon positives {positives!r}: expected one of {SC_POSITIVES}")
    if kind is None:
        device = head_output.device if isinstance(head_output, th.Tensor) else None
        return th.zeros((), device=device), {}
    if head_output is None:
        raise ValueError(f"task loss kind {kind!r} needs the task head's output, got None")
    if kind in ("ce", "sc") and task_id is None:
        raise ValueError(f"task loss kind {kind!r} needs task_id")
    if kind == "ce":
        loss, accuracy = cross_entropy_task_loss(head_output, task_id, mask)  # type: ignore[arg-type]
        return loss, {"task_loss": float(loss.detach()), "task_accuracy": float(accuracy)}
    if kind == "sc":
        loss = supervised_contrastive_loss(head_output, task_id, temperature, mask, max_samples, positives)  # type: ignore[arg-type]
        accuracy = nearest_centroid_accuracy(head_output, task_id, mask)  # type: ignore[arg-type]
        return loss, {"task_loss": float(loss.detach()), "task_accuracy": float(accuracy)}
    if task_params is None:
        raise ValueError("task loss kind 'param' needs task_params (info['task_vector'], buffer task_param_dim > 0)")
    if task_params.shape[-1] == 0:
        raise ValueError("task loss kind 'param' needs a non-empty task parameter vector (task_param_dim > 0)")
    loss = task_parameter_loss(head_output, task_params, mask)
    return loss, {"task_loss": float(loss.detach())}
