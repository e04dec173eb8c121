import math

import numpy as np
import pytest
import torch as th
from torch import nn

from sb3_tad.task_losses import (
    SC_POSITIVES,
    TASK_LOSS_KINDS,
    TaskHead,
    cross_entropy_task_loss,
    nearest_centroid_accuracy,
    supervised_contrastive_loss,
    task_term,
    task_parameter_loss,
)

EMB = np.array([[1.0, 0.0], [0.8, 0.6], [0.0, 2.0], [-1.0, 1.0]])
LABELS = np.array([0, 0, 1, 1])


def supcon_by_hand(emb, labels, tau):
    """Eq. 8 written out with loops."""
    z = [np.array(e) / math.sqrt(sum(x * x for x in e)) for e in emb]
    n = len(z)
    per_anchor = []
    for i in range(n):
        positives = [p for p in range(n) if p != i and labels[p] == labels[i]]
        if not positives:
            continue
        denominator = sum(math.exp(float(z[i] @ z[a]) / tau) for a in range(n) if a != i)
        total = sum(math.log(math.exp(float(z[i] @ z[p]) / tau) / denominator) for p in positives)
        per_anchor.append(-total / len(positives))
    return sum(per_anchor) / len(per_anchor)


def tensor(x, grad=False):
    return th.tensor(np.asarray(x), dtype=th.float32, requires_grad=grad)


def test_kinds():
    assert TASK_LOSS_KINDS == ("ce", "sc", "param", None)


def test_cross_entropy_matches_hand_value():
    logits = np.array([[2.0, 0.0], [0.5, 1.5], [1.0, 1.0], [-1.0, 3.0]])
    ids = np.array([0, 1, 0, 0])
    expected = np.mean([-(logits[i, ids[i]] - math.log(sum(math.exp(v) for v in logits[i]))) for i in range(4)])
    logits_t = tensor(logits, grad=True)
    loss, accuracy = cross_entropy_task_loss(logits_t, th.tensor(ids))
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    # argmax: 0, 1, 0 (tie goes to the first), 1 -> 3 of 4 right.
    assert accuracy.item() == pytest.approx(0.75)
    loss.backward()
    assert th.isfinite(logits_t.grad).all()


def test_cross_entropy_mask_and_leading_dims():
    logits = th.randn(2, 3, 4)
    ids = th.randint(0, 4, (2, 3))
    mask = th.tensor([[True, False, True], [False, False, True]])
    loss, _ = cross_entropy_task_loss(logits, ids, mask)
    selected = th.nn.functional.cross_entropy(logits[mask], ids[mask])
    assert loss.item() == pytest.approx(selected.item(), rel=1e-6)
    # Changing a masked-out step's logits changes nothing.
    changed = logits.clone()
    changed[0, 1] += 100.0
    assert cross_entropy_task_loss(changed, ids, mask)[0].item() == pytest.approx(loss.item(), rel=1e-6)
    # Float masks (e.g. 1 - is_first) work too.
    assert cross_entropy_task_loss(logits, ids, mask.float())[0].item() == pytest.approx(loss.item(), rel=1e-6)
    # Nothing included: zero loss that still backpropagates, accuracy undefined.
    logits_g = logits.clone().requires_grad_(True)
    empty_loss, empty_acc = cross_entropy_task_loss(logits_g, ids, th.zeros(2, 3, dtype=th.bool))
    empty_loss.backward()
    assert empty_loss.item() == 0.0 and th.isnan(empty_acc) and th.all(logits_g.grad == 0)


def test_cross_entropy_errors():
    with pytest.raises(ValueError, match="leading dims"):
        cross_entropy_task_loss(th.randn(4, 3), th.zeros(5, dtype=th.long))
    with pytest.raises(ValueError, match=r"\[0, 3\)"):
        cross_entropy_task_loss(th.randn(4, 3), th.tensor([0, 1, 2, 3]))
    with pytest.raises(TypeError, match="integer"):
        cross_entropy_task_loss(th.randn(4, 3), th.zeros(4))
    with pytest.raises(ValueError, match="mask"):
        cross_entropy_task_loss(th.randn(4, 3), th.zeros(4, dtype=th.long), th.ones(3, dtype=th.bool))


@pytest.mark.parametrize("tau", [0.1, 0.5, 1.0])
def test_supcon_matches_hand_value(tau):
    expected = supcon_by_hand(EMB, LABELS, tau)
    emb = tensor(EMB, grad=True)
    loss = supervised_contrastive_loss(emb, th.tensor(LABELS), temperature=tau)
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    loss.backward()
    assert th.isfinite(emb.grad).all() and emb.grad.abs().sum() > 0


def test_supcon_temperature_matters():
    losses = [supervised_contrastive_loss(tensor(EMB), th.tensor(LABELS), temperature=tau).item() for tau in (0.1, 1.0)]
    assert losses[0] != pytest.approx(losses[1], rel=1e-3)


def test_supcon_excludes_anchors_without_positives():
    # Sample 4 is the only one of task 2: it is not an anchor but stays in the others' denominators.
    emb = np.vstack([EMB, [[0.3, -0.7]]])
    labels = np.append(LABELS, 2)
    expected = supcon_by_hand(emb, labels, 0.2)
    assert supervised_contrastive_loss(tensor(emb), th.tensor(labels), 0.2).item() == pytest.approx(expected, rel=1e-5)
    assert expected != pytest.approx(supcon_by_hand(EMB, LABELS, 0.2), rel=1e-3)


def test_supcon_mask_removes_steps_entirely():
    emb = np.vstack([EMB, [[0.3, -0.7], [5.0, 5.0]]])
    labels = np.append(LABELS, [1, 0])
    mask = th.tensor([True, True, True, True, False, False])
    loss = supervised_contrastive_loss(tensor(emb), th.tensor(labels), 0.3, mask=mask)
    assert loss.item() == pytest.approx(supcon_by_hand(EMB, LABELS, 0.3), rel=1e-5)


def test_supcon_scale_invariant_and_stable():
    labels = th.tensor(LABELS)
    base = supervised_contrastive_loss(tensor(EMB), labels, 0.1).item()
    for scale in (1e-3, 7.0, 1e4):
        assert supervised_contrastive_loss(tensor(EMB * scale), labels, 0.1).item() == pytest.approx(base, rel=1e-4)
    # A tiny temperature would overflow a naive exp; logsumexp keeps it finite.
    emb = tensor(EMB, grad=True)
    loss = supervised_contrastive_loss(emb, labels, temperature=1e-3)
    loss.backward()
    assert th.isfinite(loss) and th.isfinite(emb.grad).all()


def test_supcon_lower_when_clustered_by_task():
    gen = th.Generator().manual_seed(0)
    n_tasks, per_task, dim = 4, 16, 8
    centers = th.randn(n_tasks, dim, generator=gen) * 3
    labels = th.arange(n_tasks).repeat_interleave(per_task)
    clustered = centers[labels] + 0.3 * th.randn(n_tasks * per_task, dim, generator=gen)
    shuffled_labels = labels[th.randperm(len(labels), generator=gen)]
    clustered_loss = supervised_contrastive_loss(clustered, labels, 0.1)
    shuffled_loss = supervised_contrastive_loss(clustered, shuffled_labels, 0.1)
    assert clustered_loss < shuffled_loss
    assert nearest_centroid_accuracy(clustered, labels).item() == 1.0
    assert nearest_centroid_accuracy(clustered, shuffled_labels).item() < 0.7


def test_supcon_no_positive_is_zero_with_grad():
    emb = th.randn(3, 5, requires_grad=True)
    loss = supervised_contrastive_loss(emb, th.tensor([0, 1, 2]))
    loss.backward()
    assert loss.item() == 0.0 and th.all(emb.grad == 0)
    single = th.randn(1, 5, requires_grad=True)
    supervised_contrastive_loss(single, th.tensor([0])).backward()
    assert th.all(single.grad == 0)


def test_supcon_leading_dims_and_subsample():
    emb = th.randn(16, 32, 10)
    labels = th.randint(0, 4, (16, 32))
    flat = supervised_contrastive_loss(emb.reshape(-1, 10), labels.reshape(-1), 0.1)
    assert supervised_contrastive_loss(emb, labels, 0.1).item() == pytest.approx(flat.item(), rel=1e-5)
    th.manual_seed(0)
    sub = supervised_contrastive_loss(emb, labels, 0.1, max_samples=64)
    assert th.isfinite(sub) and sub.item() != pytest.approx(flat.item(), rel=1e-6)
    # Subsampling above the count is a no-op.
    assert supervised_contrastive_loss(emb, labels, 0.1, max_samples=10_000).item() == pytest.approx(flat.item(), rel=1e-6)


def test_supcon_errors():
    with pytest.raises(ValueError, match="temperature"):
        supervised_contrastive_loss(th.randn(4, 2), th.tensor(LABELS), temperature=0.0)
    with pytest.raises(ValueError, match="leading dims"):
        supervised_contrastive_loss(th.randn(4, 2), th.tensor([0, 1, 0]))
    with pytest.raises(ValueError, match=r"\(\.\.\., D\)"):
        supervised_contrastive_loss(th.randn(4), th.tensor(LABELS))


def test_supcon_training_separates_tasks():
    # Gradient steps on the loss make the head's embeddings cluster by task.
    th.manual_seed(0)
    labels = th.arange(3).repeat_interleave(20)
    features = th.randn(3, 6)[labels] + 0.5 * th.randn(60, 6)
    head = TaskHead(6, 4, hidden=32)
    optimizer = th.optim.Adam(head.parameters(), lr=1e-2)
    losses = []
    for _ in range(60):
        loss = supervised_contrastive_loss(head(features), labels, 0.1)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0]



def per_step_by_hand(emb, labels, tau, mask=None):
    """The authors' per-time-step form with loops: emb (B, T, D), labels (B, T); one positive per anchor."""
    emb, labels = np.asarray(emb, dtype=float), np.asarray(labels)
    n, steps = labels.shape
    mask = np.ones((n, steps), bool) if mask is None else np.asarray(mask, bool)
    step_losses = []
    for t in range(steps):
        z = [e / np.linalg.norm(e) for e in emb[:, t]]
        included = [b for b in range(n) if mask[b, t]]
        per_anchor = []
        for i in included:
            same = [p for p in included if p != i and labels[p, t] == labels[i, t]]
            if not same:
                continue
            denominator = sum(math.exp(float(z[i] @ z[a]) / tau) for a in included if a != i)
            per_anchor.append(-math.log(math.exp(float(z[i] @ z[same[0]]) / tau) / denominator))
        if per_anchor:
            step_losses.append(sum(per_anchor) / len(per_anchor))
    return sum(step_losses) / len(step_losses)


# B=3 sequences, T=2 steps, D=2; at tau=1 the similarities are 0 or 1. Labels: all task 0 at t=0;
# sequence 2 is the only one of task 1 at t=1.
PER_STEP_EMB = np.array([[[1.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [1.0, 0.0]], [[0.0, 1.0], [0.0, 1.0]]])
PER_STEP_LABELS = np.array([[0, 0], [0, 0], [0, 1]])


def test_supcon_per_step_matches_hand_value():
    e = math.e
    # t=0: anchors 0, 1 (positive: the other of the two, similarity 1; the denominator has
    # 1 and 0) give log(1 + 1/e); anchor 2's positive is sequence 0 (similarity 0, denominator two
    # zeros): log 2. t=1: anchors 0, 1 as at t=0; sequence 2 has no positive and is not an anchor.
    # The loss is the mean over t of the mean over that t's anchors.
    expected = ((2 * math.log(1 + 1 / e) + math.log(2)) / 3 + math.log(1 + 1 / e)) / 2
    labels = PER_STEP_LABELS
    emb = tensor(PER_STEP_EMB, grad=True)
    loss = supervised_contrastive_loss(emb, th.tensor(labels), temperature=1.0, positives="per_step")
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    assert expected == pytest.approx(per_step_by_hand(PER_STEP_EMB, labels, 1.0), rel=1e-12)
    loss.backward()
    assert th.isfinite(emb.grad).all() and emb.grad.abs().sum() > 0
    # Pooling all six steps with every same-task step as a positive is a different loss.
    pooled = supervised_contrastive_loss(tensor(PER_STEP_EMB), th.tensor(labels), temperature=1.0)
    assert pooled.item() != pytest.approx(expected, rel=1e-3)


@pytest.mark.parametrize("tau", [0.1, 0.5])
def test_supcon_per_step_matches_loops_with_mask(tau):
    # Several positives per anchor (only the first counts), an anchor without a positive, masked steps.
    gen = th.Generator().manual_seed(3)
    emb = th.randn(6, 4, 3, generator=gen)
    labels = th.tensor([0, 0, 1, 0, 1, 2]).repeat(4, 1).T.contiguous()
    mask = th.rand(6, 4, generator=gen) > 0.25
    mask[:, 0] = True
    mask[:, 2] = False  # a time step with nothing included is left out of the mean
    loss = supervised_contrastive_loss(emb, labels, tau, mask=mask, positives="per_step")
    assert loss.item() == pytest.approx(per_step_by_hand(emb.numpy(), labels.numpy(), tau, mask.numpy()), rel=1e-5)
    # Steps at other times do not enter a time step's contrast.
    only_t0 = supervised_contrastive_loss(emb[:, :1], labels[:, :1], tau, mask=mask[:, :1], positives="per_step")
    assert only_t0.item() == pytest.approx(per_step_by_hand(emb[:, :1].numpy(), labels[:, :1].numpy(), tau, mask[:, :1].numpy()), rel=1e-5)


def test_supcon_forms_agree_at_one_step_with_one_positive_each():
    gen = th.Generator().manual_seed(1)
    emb = th.randn(6, 1, 5, generator=gen)
    labels = th.tensor([[0], [0], [1], [1], [2], [2]])
    for tau in (0.1, 1.0):
        pooled = supervised_contrastive_loss(emb, labels, tau)
        per_step = supervised_contrastive_loss(emb, labels, tau, positives="per_step")
        assert per_step.item() == pytest.approx(pooled.item(), rel=1e-6)
        # (B, D) is one time step.
        flat = supervised_contrastive_loss(emb[:, 0], labels[:, 0], tau, positives="per_step")
        assert flat.item() == pytest.approx(per_step.item(), rel=1e-6)
    assert SC_POSITIVES == ("pooled", "per_step")


def test_supcon_per_step_stable_and_empty():
    emb = tensor(PER_STEP_EMB * 1e3, grad=True)
    loss = supervised_contrastive_loss(emb, th.zeros(3, 2, dtype=th.long), temperature=1e-3, positives="per_step")
    loss.backward()
    assert th.isfinite(loss) and th.isfinite(emb.grad).all()
    lonely = th.randn(3, 2, 4, requires_grad=True)
    loss = supervised_contrastive_loss(lonely, th.tensor([[0, 0], [1, 1], [2, 2]]), positives="per_step")
    loss.backward()
    assert loss.item() == 0.0 and th.all(lonely.grad == 0)


def test_supcon_positives_errors():
    with pytest.raises(ValueError, match="unknown positives 'all'"):
        supervised_contrastive_loss(th.randn(4, 2), th.tensor(LABELS), positives="all")
    with pytest.raises(ValueError, match=r"\(B, T, D\) or \(B, D\)"):
        supervised_contrastive_loss(th.randn(2, 2, 2, 2), th.zeros(2, 2, 2, dtype=th.long), positives="per_step")
    with pytest.raises(ValueError, match="max_samples"):
        supervised_contrastive_loss(th.randn(4, 2), th.tensor(LABELS), max_samples=8, positives="per_step")
    with pytest.raises(ValueError, match="leading dims"):
        supervised_contrastive_loss(th.randn(4, 3, 2), th.zeros(4, dtype=th.long), positives="per_step")
    with pytest.raises(ValueError, match="SupCon positives"):
        task_term("sc", th.randn(4, 2), th.tensor(LABELS), positives="per-step")


def test_task_parameter_loss_matches_hand_value():
    pred = np.array([[1.0, 2.0], [0.0, -1.0], [3.0, 3.0]])
    target = np.array([[0.5, 2.0], [1.0, 1.0], [3.0, 0.0]])
    expected = sum((pred[i, j] - target[i, j]) ** 2 for i in range(3) for j in range(2)) / 6
    pred_t = tensor(pred, grad=True)
    loss = task_parameter_loss(pred_t, tensor(target))
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    loss.backward()
    assert th.isfinite(pred_t.grad).all()
    masked = task_parameter_loss(tensor(pred), tensor(target), th.tensor([True, False, True]))
    expected_masked = sum((pred[i, j] - target[i, j]) ** 2 for i in (0, 2) for j in range(2)) / 4
    assert masked.item() == pytest.approx(expected_masked, rel=1e-6)
    with pytest.raises(ValueError, match="shape"):
        task_parameter_loss(th.zeros(3, 2), th.zeros(3, 3))


def test_task_head_shapes_and_errors():
    head = TaskHead(10, 4, hidden=16)
    linears = [m for m in head.modules() if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(10, 16), (16, 16), (16, 4)]
    assert sum(isinstance(m, nn.ELU) for m in head.modules()) == 2
    assert head(th.randn(5, 7, 10)).shape == (5, 7, 4)
    assert sum(isinstance(m, nn.Tanh) for m in TaskHead(3, 2, act=nn.Tanh).modules()) == 2
    with pytest.raises(ValueError, match="size 10"):
        head(th.randn(5, 9))
    with pytest.raises(ValueError, match="out_dim"):
        TaskHead(10, 0)


def test_task_loss_dispatch():
    th.manual_seed(0)
    ids = th.randint(0, 3, (4, 5))
    params = th.randn(4, 5, 2)
    mask = th.rand(4, 5) > 0.2
    logits = th.randn(4, 5, 3)
    loss, metrics = task_term("ce", logits, ids, mask=mask)
    ref_loss, ref_acc = cross_entropy_task_loss(logits, ids, mask)
    assert loss.item() == pytest.approx(ref_loss.item()) and metrics == pytest.approx(
        {"task_loss": ref_loss.item(), "task_accuracy": ref_acc.item()}
    )
    emb = th.randn(4, 5, 8)
    loss, metrics = task_term("sc", emb, ids, mask=mask, temperature=0.2)
    assert loss.item() == pytest.approx(supervised_contrastive_loss(emb, ids, 0.2, mask).item())
    assert set(metrics) == {"task_loss", "task_accuracy"}
    loss, _ = task_term("sc", emb, ids, mask=mask, temperature=0.2, positives="per_step")
    assert loss.item() == pytest.approx(supervised_contrastive_loss(emb, ids, 0.2, mask, positives="per_step").item())
    assert loss.item() != pytest.approx(supervised_contrastive_loss(emb, ids, 0.2, mask).item(), rel=1e-4)
    pred = th.randn(4, 5, 2)
    loss, metrics = task_term("param", pred, ids, params, mask)
    assert loss.item() == pytest.approx(task_parameter_loss(pred, params, mask).item())
    assert set(metrics) == {"task_loss"}
    loss, metrics = task_term(None, None)
    assert loss.item() == 0.0 and metrics == {}
    with pytest.raises(ValueError, match="unknown task loss kind 'mse'"):
        task_term("mse", pred, ids)
    with pytest.raises(ValueError, match="task_params"):
        task_term("param", pred, ids)
    with pytest.raises(ValueError, match="task_param_dim"):
        task_term("param", th.randn(4, 5, 0), ids, th.randn(4, 5, 0))
    with pytest.raises(ValueError, match="task_id"):
        task_term("ce", logits, None)
