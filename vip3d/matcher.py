"""Hungarian matching of queries to ground-truth agents (DETR's bipartite matching, paper Sec. 3.1.2).

Cost between query q and agent m, as DETR3D computes it (focal-style class cost + L1 box cost):

    p      = sigmoid(logit_q[c_m])
    C_cls  = alpha (1 - p)^gamma (-log p) - (1 - alpha) p^gamma (-log(1 - p))
    C_box  = sum_k w_k |code_q,k - code_m,k|          (box codes, model/boxes.py)
    C      = w_cls C_cls + w_box C_box

Only the allowed queries (``query_mask``) and agents (``gt_mask``) take part: the criterion uses
this to match newborn agents to the unmatched detection queries only.
"""
from __future__ import annotations

import torch
from scipy.optimize import linear_sum_assignment

from vip3d.errors import NonFiniteError


class HungarianMatcher:
    """One-to-one assignment minimising the total matching cost, per sample."""

    def __init__(self, cost_class: float, cost_box: float, box_weights: tuple[float, ...],
                 focal_alpha: float = 0.25, focal_gamma: float = 2.0):
        self.cost_class = cost_class
        self.cost_box = cost_box
        self.box_weights = torch.tensor(box_weights)
        self.alpha = focal_alpha
        self.gamma = focal_gamma

    @torch.no_grad()
    def cost_matrix(self, logits: torch.Tensor, codes: torch.Tensor, gt_labels: torch.Tensor, gt_codes: torch.Tensor) -> torch.Tensor:
        """(B, Q, C) logits, (B, Q, 10) codes, (B, M) labels, (B, M, 10) codes -> (B, Q, M) cost."""
        p = logits.sigmoid()
        neg = (1 - self.alpha) * p.pow(self.gamma) * -(1 - p + 1e-8).log()
        pos = self.alpha * (1 - p).pow(self.gamma) * -(p + 1e-8).log()
        idx = gt_labels.unsqueeze(1).expand(-1, logits.shape[1], -1)  # (B, Q, M)
        cost_cls = torch.gather(pos - neg, 2, idx)
        w = self.box_weights.to(codes)
        cost_box = ((codes.unsqueeze(2) - gt_codes.unsqueeze(1)).abs() * w).sum(-1)  # (B, Q, M)
        return self.cost_class * cost_cls + self.cost_box * cost_box

    @torch.no_grad()
    def __call__(self, logits: torch.Tensor, codes: torch.Tensor, gt_labels: torch.Tensor, gt_codes: torch.Tensor,
                 gt_mask: torch.Tensor, query_mask: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Match allowed queries to allowed agents.

        Args:
            logits: (B, Q, C) class logits.  codes: (B, Q, 10) box codes.
            gt_labels: (B, M) int64.  gt_codes: (B, M, 10).
            gt_mask: (B, M) bool, agents to match.  query_mask: (B, Q) bool, queries allowed.
        Returns:
            B pairs (query_index, gt_index), int64 of equal length min(#allowed queries, #agents),
            sorted by query index; empty tensors when either side is empty.
        Raises:
            NonFiniteError: a cost between allowed queries and agents is NaN / inf.
        """
        cost = self.cost_matrix(logits, codes, gt_labels, gt_codes).cpu()
        out = []
        for b in range(logits.shape[0]):
            qs = torch.nonzero(query_mask[b].cpu(), as_tuple=True)[0]
            ms = torch.nonzero(gt_mask[b].cpu(), as_tuple=True)[0]
            if len(qs) == 0 or len(ms) == 0:
                empty = torch.zeros(0, dtype=torch.long)
                out.append((empty, empty.clone()))
                continue
            sub = cost[b][qs][:, ms]  # padded agents' codes may be -inf (log of size 0): only these count
            if not torch.isfinite(sub).all():  # scipy would fail with "matrix contains invalid numeric entries"
                raise NonFiniteError("non-finite matching cost (the model's outputs are NaN / inf)")
            rows, cols = linear_sum_assignment(sub.numpy())
            q_idx, m_idx = qs[torch.as_tensor(rows, dtype=torch.long)], ms[torch.as_tensor(cols, dtype=torch.long)]
            order = torch.argsort(q_idx)
            out.append((q_idx[order], m_idx[order]))
        return out


def build_matcher(cost_class: float, cost_box: float, box_weights: tuple[float, ...],
                  focal_alpha: float, focal_gamma: float) -> HungarianMatcher:
    """The matcher with the criterion's cost weights."""
    return HungarianMatcher(cost_class, cost_box, box_weights, focal_alpha, focal_gamma)
