"""Training losses of the landmark network (normalised frame; pure functions).

* :func:`landmark_l1` — mean absolute coordinate error, the main term.
* :func:`anchor_heatmap_loss` — cross-entropy between the anchored head's attention over the
  token centres and a Gaussian heat map of each ground-truth landmark over those centres:
  a dense, local target that tells every query *which* tokens hold its landmark from the first
  step, instead of leaving it to the gradient of a mean position.
* :func:`spread_nll` — Laplace negative log-likelihood of the predicted spread, on the detached
  distance error, so that the confidence head learns to predict the error without pulling on
  the positions.
"""

from __future__ import annotations

import torch

__all__ = ["landmark_l1", "anchor_heatmap_loss", "vote_loss", "spread_nll", "heat_target"]


def landmark_l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean |pred - target| over B x M x 3 (normalised units)."""
    return (pred - target).abs().mean()


def heat_target(centres: torch.Tensor, target: torch.Tensor, sigma: float) -> torch.Tensor:
    """[B,M,G] Gaussian heat map of each landmark ``target`` [B,M,3] over the token ``centres`` [B,G,3], normalised over G."""
    d2 = torch.cdist(target, centres).square()
    return torch.softmax(-d2 / (2.0 * sigma * sigma), dim=-1)


def vote_loss(votes: torch.Tensor, target: torch.Tensor, heat: torch.Tensor) -> torch.Tensor:
    """Heat-weighted L1 of each token's vote: ``sum_t heat_mt |v_tm - y_m|_1``, mean over B x M x 3.

    ``votes`` [B,G,M,3], ``target`` [B,M,3], ``heat`` [B,M,G] (:func:`heat_target`): the tokens near a
    landmark learn to point at it.
    """
    err = (votes - target[:, None]).abs().sum(-1)  # [B,G,M]
    return (err * heat.transpose(1, 2)).sum(1).mean() / 3.0


def anchor_heatmap_loss(logits: torch.Tensor, centres: torch.Tensor, target: torch.Tensor, sigma: float) -> torch.Tensor:
    """Cross-entropy of softmax(``logits`` [B,M,G]) against ``softmax(-|c_t - y_m|^2 / (2 sigma^2))``.

    ``centres`` [B,G,3], ``target`` [B,M,3], ``sigma`` in normalised units. Returns the mean over B x M.
    """
    p = heat_target(centres, target, sigma)
    return -(p * torch.log_softmax(logits, dim=-1)).sum(-1).mean()


def spread_nll(log_spread: torch.Tensor, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Laplace NLL ``d / b + log b`` with ``b = exp(log_spread)`` [B,M] and the detached distance ``d`` [B,M]."""
    d = (pred.detach() - target).norm(dim=-1)
    return (d * torch.exp(-log_spread) + log_spread).mean()
