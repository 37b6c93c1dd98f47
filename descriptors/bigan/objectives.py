"""The two BiGAN training objectives, one update of one BiGAN on one batch each.

`ali` (default) follows the authors' public ALI code (Topological-SLAM/ALI-Seq, ali.py):
least-squares adversarial losses (targets 1 for data pairs, 0 for generated pairs); the joint
discriminator D(x, z) plus the marginal discriminators D_X(x) and D_Z(z); an L1 cycle loss
lambda * (|x - De(En(x))| + |z - En(De(z))|) (here two weights: `cycle_weight` on the map term,
`latent_cycle_weight` on the code term; the authors use 0.5 for both). Per batch: one update of all discriminators
(their parameter sets are disjoint, so one summed loss under one Adam equals separate Adams),
then `gen_updates` updates of En + De on the sum of the adversarial terms (targets swapped)
and the cycle term. The authors run the joint term 4 times and the marginal and cycle terms
once, as separate updates; summing them into one update, repeated `gen_updates` times, is our
choice for a CPU budget (stated in the weights README).

`bce` is the first objective of this project (the paper's BiGAN: D on binary cross entropy,
En + De on the non-saturating form, joint D only), kept for comparison.

`weights` (optional, (n,) mean 1) are Algorithm 1's per-sample weights: they scale every term
that belongs to a data sample x (the pair (x, En(x)), D_X(x), D_Z(En(x)), |x - De(En(x))|).

`grad_clip` (> 0) clips the global gradient norm of each update (0 = off); the norm before
clipping is returned (`d_grad_norm`, `eg_grad_norm`) so the loss curves show spikes.
"""

from __future__ import annotations

from typing import Callable

import torch
import torch.nn.functional as F

from .nets import BiGAN

OBJECTIVES = ("ali", "bce")


def _mean(per: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    return per.mean() if weights is None else (per * weights).mean()


def _ls(score: torch.Tensor, target: float, weights: torch.Tensor | None = None) -> torch.Tensor:
    return _mean((score - target) ** 2, weights)


def _bce(logits: torch.Tensor, target: float, weights: torch.Tensor | None = None) -> torch.Tensor:
    per = F.binary_cross_entropy_with_logits(logits, torch.full_like(logits, target), reduction="none")
    return _mean(per, weights)


def _l1(a: torch.Tensor, b: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    return _mean((a - b).abs().flatten(1).mean(1), weights)


def _update(opt, loss: torch.Tensor, grad_clip: float = 0.0) -> float:
    """zero_grad, backward, clip the global norm (if grad_clip > 0), step; the norm before clipping."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    params = [p for g in opt.param_groups for p in g["params"] if p.grad is not None]
    norm = torch.nn.utils.clip_grad_norm_(params, grad_clip if grad_clip > 0 else float("inf"))
    opt.step()
    return float(norm)


def familiarity(objective: str, score: torch.Tensor) -> torch.Tensor:
    """D(x, En(x)) as Algorithm 1 reads it, in [0, 1]: sigmoid of the logit (bce), or the
    least-squares score clamped to [0, 1] (ali; 1 = looks like data)."""
    return torch.sigmoid(score) if objective == "bce" else score.clamp(0.0, 1.0)


def step_bce(m: BiGAN, opt_d, opt_eg, x, z, weights=None, grad_clip: float = 0.0, **_: object) -> dict[str, float]:
    """One D ascent, then one joint En + De (non-saturating) step."""
    ez, gx = m.encoder(x), m.decoder(z)
    loss_d = _bce(m.disc(x, ez.detach()), 1.0, weights) + _bce(m.disc(gx.detach(), z), 0.0)
    d_norm = _update(opt_d, loss_d, grad_clip)
    real, fake = m.disc(x, ez), m.disc(gx, z)
    loss_eg = _bce(real, 0.0, weights) + _bce(fake, 1.0)
    eg_norm = _update(opt_eg, loss_eg, grad_clip)
    return {
        "d_grad_norm": d_norm,
        "eg_grad_norm": eg_norm,
        "d_loss": float(loss_d.detach()),
        "eg_loss": float(loss_eg.detach()),
        "d_real": float(torch.sigmoid(real.detach()).mean()),
        "d_fake": float(torch.sigmoid(fake.detach()).mean()),
    }


def step_ali(
    m: BiGAN, opt_d, opt_eg, x, z, weights=None, cycle_weight: float = 0.5, side_weight: float = 1.0,
    gen_updates: int = 1, latent_cycle_weight: float = 0.5, grad_clip: float = 0.0,
) -> dict[str, float]:
    """One update of D, D_X, D_Z, then `gen_updates` En + De updates (module docstring)."""
    ez, gx = m.encoder(x), m.decoder(z)
    ezd, gxd = ez.detach(), gx.detach()
    loss_d = 0.5 * (_ls(m.disc(x, ezd), 1.0, weights) + _ls(m.disc(gxd, z), 0.0))
    loss_d = loss_d + side_weight * 0.5 * (
        _ls(m.disc_x(x), 1.0, weights) + _ls(m.disc_x(gxd), 0.0) + _ls(m.disc_z(z), 1.0) + _ls(m.disc_z(ezd), 0.0, weights)
    )
    out: dict[str, float] = {"d_grad_norm": _update(opt_d, loss_d, grad_clip), "d_loss": float(loss_d.detach())}
    discs = m.discriminators()
    for d in discs:
        d.requires_grad_(False)
    try:
        loss, adv, cyc, real, fake, eg_norm = _eg_updates(
            m, opt_eg, x, z, ez, gx, weights, cycle_weight, latent_cycle_weight, side_weight, gen_updates, grad_clip
        )
    finally:
        for d in discs:
            d.requires_grad_(True)
    out.update({
        "eg_loss": float(loss.detach()),
        "eg_grad_norm": eg_norm,
        "adv_loss": float(adv.detach()),
        "cycle_loss": float(cyc.detach()),
        "d_real": float(real.detach().mean()),
        "d_fake": float(fake.detach().mean()),
    })
    return out


def _eg_updates(m, opt_eg, x, z, ez, gx, weights, cycle_weight, latent_cycle_weight, side_weight, gen_updates, grad_clip):
    for i in range(gen_updates):
        if i > 0:
            ez, gx = m.encoder(x), m.decoder(z)
        real, fake = m.disc(x, ez), m.disc(gx, z)
        adv = 0.5 * (_ls(real, 0.0, weights) + _ls(fake, 1.0))
        side = side_weight * (_ls(m.disc_z(ez), 1.0, weights) + _ls(m.disc_x(gx), 1.0))
        rx = m.decoder(ez)
        cyc_x, cyc_z = _l1(rx, x, weights), _l1(m.encoder(gx), z)
        cyc = cyc_x + cyc_z
        loss = adv + side + cycle_weight * cyc_x + latent_cycle_weight * cyc_z
        norm = _update(opt_eg, loss, grad_clip)
    return loss, adv, cyc, real, fake, norm


STEPS: dict[str, Callable[..., dict[str, float]]] = {"ali": step_ali, "bce": step_bce}
