"""Hungarian matcher: a hand-solved case, batched == per-sample, empty ground truth, masks."""
import torch

torch.set_num_threads(1)  # shared 2-core machine: one thread is faster than two spinning

from vip3d.matcher import HungarianMatcher

W = (1.0,) * 10


def _gt_codes(xs):
    codes = torch.zeros(len(xs), 10)
    codes[:, 0] = torch.tensor(xs)
    return codes


def test_hand_solved_assignment_by_box_cost():
    m = HungarianMatcher(cost_class=0.0, cost_box=1.0, box_weights=W)
    codes = _gt_codes([0.0, 10.0, 5.0])[None]  # queries at x = 0, 10, 5
    gt = _gt_codes([9.0, 1.0])[None]  # agents at x = 9, 1
    [(q, g)] = m(torch.zeros(1, 3, 2), codes, torch.zeros(1, 2, dtype=torch.long), gt,
                 torch.ones(1, 2, dtype=torch.bool), torch.ones(1, 3, dtype=torch.bool))
    assert q.tolist() == [0, 1] and g.tolist() == [1, 0]  # total cost 1 + 1, query at 5 unused
    # the class cost is the focal one: p = sigmoid(0) = 0.5 -> 0.25 * 0.25 * ln 2 - 0.75 * 0.25 * ln 2
    cost = HungarianMatcher(1.0, 0.0, W).cost_matrix(torch.zeros(1, 1, 2), codes[:, :1], torch.zeros(1, 1, dtype=torch.long), gt[:, :1])
    assert abs(cost.item() - (0.0625 - 0.1875) * 0.6931472) < 1e-5


def test_batched_equals_per_sample_and_masks():
    gen = torch.Generator().manual_seed(0)
    b, q, n = 4, 7, 5
    logits, codes = torch.randn(b, q, 2, generator=gen), torch.randn(b, q, 10, generator=gen)
    labels, gt = torch.randint(0, 2, (b, n), generator=gen), torch.randn(b, n, 10, generator=gen)
    gt_mask = torch.rand(b, n, generator=gen) > 0.3
    q_mask = torch.rand(b, q, generator=gen) > 0.2
    gt_mask[2] = False  # one sample with no ground truth
    m = HungarianMatcher(2.0, 0.25, W)
    batched = m(logits, codes, labels, gt, gt_mask, q_mask)
    for i in range(b):
        [(qi, gi)] = m(logits[i:i + 1], codes[i:i + 1], labels[i:i + 1], gt[i:i + 1], gt_mask[i:i + 1], q_mask[i:i + 1])
        assert torch.equal(batched[i][0], qi) and torch.equal(batched[i][1], gi)
        assert len(qi) == min(int(gt_mask[i].sum()), int(q_mask[i].sum()))
        assert q_mask[i, qi].all() and gt_mask[i, gi].all()
    assert batched[2][0].numel() == 0 and batched[2][1].numel() == 0


def test_empty_ground_truth_tensor():
    m = HungarianMatcher(2.0, 0.25, W)
    [(q, g)] = m(torch.zeros(1, 3, 2), torch.zeros(1, 3, 10), torch.zeros(1, 0, dtype=torch.long),
                 torch.zeros(1, 0, 10), torch.zeros(1, 0, dtype=torch.bool), torch.ones(1, 3, dtype=torch.bool))
    assert q.numel() == 0 and g.numel() == 0
