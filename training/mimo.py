"""The MIMO design module R_{psi,kappa}: which receivers to keep, and how many (DESIGN 4.2).

The module produces a mask ``m`` in [0, 1]^N_R over the physical receivers. Three modes:

- ``heuristic``: a fixed layout of ``n_active`` Rx from a pool of 9 (3 uniform + 6 Sobol);
  nothing is learned.
- ``learned``: a learned subset of fixed size ``n_active``.
- ``budget``: a learned subset *and* a learned size ``kappa = w * N_R`` in
  ``[kappa_min, kappa_max]``, traded against the task by ``lambda * kappa``.

Learned modes draw Gaussian-copula scores: ``g = L z`` with ``z ~ N(0, I)`` so
``g ~ N(0, L L^T)``; ``u = Phi(g / sigma)`` with ``sigma`` the row norms of ``L`` (the marginal
std, not the variance) so each ``u_r`` is exactly uniform; ``l = log alpha + logit(u)``. A
fractional relaxed top-K turns ``l`` into ``m`` with ``sum(m) = kappa`` and ``m_r <= 1``.
At deployment the module is replaced by :meth:`MimoDesign.hard_mask`, the top-round(kappa)
receivers by learned score ``log alpha``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.stats import qmc
from torch import Tensor, nn

from deeperradar.hwconfig.errors import ConfigError

from .choices import MODES

POOL_SIZE = 9
N_UNIFORM = 3
SOBOL_SEED_BASE = 7000  # the Sobol layouts for n_R use seed SOBOL_SEED_BASE + n_R
_FLOAT32_EPS = float(np.finfo(np.float32).eps)

# Which subsets the hardware can run (None: all). The Tx design uses the DDM decodability of
# ``hwconfig.ddm_code``: a Tx set whose slot pattern repeats cannot be decoded.
Admissible = Callable[[tuple[int, ...]], bool]


@dataclass(frozen=True)
class MimoConfig:
    """Configuration of the design module (one per training run).

    ``n_active`` is the fixed n_R of the ``heuristic`` and ``learned`` modes and the initial
    kappa of ``budget`` (None there: the middle of the interval). ``kappa_max`` None means
    the number of physical Rx. ``eps`` clips u to [eps, 1 - eps]; it must exceed float32's
    machine epsilon so that ``1 - eps`` is not rounded to 1 (the reference code's defect).
    """

    mode: str = "budget"
    n_active: float | None = None
    layout: int = 0
    kappa_min: float = 2.0
    kappa_max: float | None = None
    tau: float = 0.5
    straight_through: bool = False
    lam: float = 5e-4
    eps: float = 1e-6
    anneal_noise: bool = False  # the scores' logistic noise shrinks with tau (training.recipe)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"MimoConfig.mode must be one of {MODES}, got {self.mode!r}")
        if self.mode != "budget" and self.n_active is None:
            raise ConfigError(f"MimoConfig.n_active is required in mode {self.mode!r}")
        if self.mode != "budget" and self.n_active != int(self.n_active or 0):
            raise ConfigError(f"MimoConfig.n_active must be an integer, got {self.n_active!r}")
        if not 0 <= self.layout < POOL_SIZE:
            raise ConfigError(f"MimoConfig.layout must be in 0..{POOL_SIZE - 1}, got {self.layout}")
        if not 1.0 <= self.kappa_min:
            raise ConfigError(f"MimoConfig.kappa_min must be >= 1, got {self.kappa_min}")
        if self.kappa_max is not None and self.kappa_max <= self.kappa_min:
            raise ConfigError(
                f"MimoConfig.kappa_max must exceed kappa_min={self.kappa_min}, got {self.kappa_max}"
            )
        if not (self.tau > 0 and math.isfinite(self.tau)):
            raise ConfigError(f"MimoConfig.tau must be a positive number, got {self.tau}")
        if not self.lam >= 0:
            raise ConfigError(f"MimoConfig.lam must be >= 0, got {self.lam}")
        if not _FLOAT32_EPS < self.eps < 0.5:
            raise ConfigError(
                f"MimoConfig.eps must lie in ({_FLOAT32_EPS:.3g}, 0.5) so that 1 - eps != 1 "
                f"in float32, got {self.eps}"
            )


# --------------------------------------------------------------------------- heuristics
# Phases tried for a uniform layout that would repeat one of phases 0, 1/3, 2/3.
_SPARE_PHASES = (1 / 2, 1 / 6, 5 / 6, 1 / 4, 3 / 4, 1 / 12, 5 / 12, 7 / 12, 11 / 12)
_SOBOL_LOG2_POINTS = (6, 8, 10)  # 64 Sobol points first, more only if too few distinct subsets


def uniform_layouts(rx_az: Sequence[float], n_active: int) -> list[tuple[int, ...]]:
    """The 3 uniform layouts: every (N/n)-th Rx along the aperture, 3 distinct where possible.

    Rx are ordered by azimuth position (stable for ties); layout ``p`` keeps the Rx of rank
    ``floor((j + p/3) * N / n)`` for ``j < n`` (distinct ranks: the stride is >= 1). Where a
    phase repeats an earlier layout (N/n = 2: phases 0 and 1/3 both give the even ranks) it
    is replaced in place by the first new one of: the end-to-end layout (ranks
    ``round(j * (N-1) / (n-1))``), then finer phases. Only when fewer than 3 evenly spaced
    subsets exist (n = N) does a layout repeat.
    """
    n_rx = len(rx_az)
    order = np.argsort(np.asarray(rx_az, dtype=np.float64), kind="stable")
    j = np.arange(n_active)

    def layout(ranks: np.ndarray) -> tuple[int, ...]:
        return tuple(sorted(int(order[int(k)]) for k in ranks))

    spare = [] if n_active < 2 else [layout(np.floor(j * (n_rx - 1) / (n_active - 1) + 0.5))]
    spare += [layout(np.floor((j + p) * n_rx / n_active)) for p in _SPARE_PHASES]
    out: list[tuple[int, ...]] = []
    for phase in range(N_UNIFORM):
        lay = layout(np.floor((j + phase / N_UNIFORM) * n_rx / n_active))
        if lay in out:
            lay = next((s for s in spare if s not in out), lay)
        out.append(lay)
    return out


def sobol_layouts(
    n_rx: int, n_active: int, count: int, exclude: Sequence[tuple[int, ...]] = ()
) -> list[tuple[int, ...]]:
    """``count`` quasi-random layouts of ``n_active`` Rx from a scrambled Sobol sequence.

    Each Sobol point in [0, 1)^N_R scores every Rx; the layout keeps the ``n_active`` Rx with
    the smallest coordinates (a quasi-random subset, uniform over subsets in the limit).
    Seed ``SOBOL_SEED_BASE + n_active`` makes the pool fixed. Subsets already drawn or listed
    in ``exclude`` (the uniform layouts) are skipped; fewer than ``count`` come back only when
    fewer new subsets exist (none for n_R = N_R).
    """
    out: list[tuple[int, ...]] = []
    seen = set(exclude)
    for log2_points in _SOBOL_LOG2_POINTS:  # the longer draw starts with the same points
        sobol = qmc.Sobol(d=n_rx, scramble=True, rng=SOBOL_SEED_BASE + n_active)
        for point in sobol.random_base2(log2_points):  # (N_R,)
            subset = tuple(sorted(int(r) for r in np.argsort(point, kind="stable")[:n_active]))
            if subset not in seen:
                seen.add(subset)
                out.append(subset)
            if len(out) == count:
                return out
        out.clear()
        seen = set(exclude)
    return _distinct_subsets_in_order(n_rx, n_active, count, exclude)


def _distinct_subsets_in_order(
    n_rx: int, n_active: int, count: int, exclude: Sequence[tuple[int, ...]]
) -> list[tuple[int, ...]]:
    """Up to ``count`` subsets not in ``exclude``, in lexicographic order (tiny arrays only)."""
    from itertools import combinations

    out = []
    for subset in combinations(range(n_rx), n_active):
        if subset not in exclude:
            out.append(subset)
        if len(out) == count:
            break
    return out


def heuristic_pool(
    rx_az: Sequence[float], n_active: int, admissible: Admissible | None = None
) -> list[tuple[int, ...]]:
    """The fixed pool of 9 layouts for ``n_active`` elements: 3 uniform, then 6 Sobol.

    All 9 are distinct whenever 9 subsets of that size exist (every 2 <= n_R < N_R on the
    16-Rx array); otherwise (n_R = N_R: only the full array) the distinct ones repeat in order.
    With ``admissible``, a layout the hardware cannot run is dropped and the Sobol draw fills
    its place (a uniform one that fails moves the next uniform up).
    """
    n_rx = len(rx_az)
    if not 1 <= n_active <= n_rx:
        raise ConfigError(f"n_active must be in 1..{n_rx}, got {n_active}")
    uniform = uniform_layouts(rx_az, n_active)
    if admissible is not None:
        uniform = [u for u in uniform if admissible(u)]
    pool = list(dict.fromkeys(uniform))
    if admissible is None:
        pool += sobol_layouts(n_rx, n_active, POOL_SIZE - len(pool), exclude=pool)
    else:  # draw spares for the layouts the rule drops
        drawn = sobol_layouts(n_rx, n_active, 4 * POOL_SIZE, exclude=pool)
        pool += [d for d in drawn if admissible(d)][: POOL_SIZE - len(pool)]
    if not pool:
        raise ConfigError(f"no admissible layout of {n_active} of {n_rx} elements")
    uniform = uniform or pool[:1]
    if len(pool) < POOL_SIZE:  # fewer distinct subsets than slots: the 3 uniform, then cycle
        pool = uniform + [pool[i % len(pool)] for i in range(POOL_SIZE - len(uniform))]
    return pool


# --------------------------------------------------------------------------- relaxations
def log1m_softmax(z: Tensor) -> Tensor:
    """``log(1 - softmax(z))`` along the last axis (..., N), exact in log space.

    ``log(1 - a_i) = logsumexp_{j != i} z_j - logsumexp_j z_j``: no ``1 - a`` is ever formed,
    so a winner with ``a_i`` = 1 in float32 still gets its true, finite penalty instead of a
    clamp (a clamp at eps caps the penalty at log(eps) ~ -13.8, and a winner that leads by more
    than that is picked again). Needs N >= 2.
    """
    n = z.shape[-1]
    if n < 2:
        raise ConfigError(f"log1m_softmax needs at least 2 entries, got {n}")
    eye = torch.eye(n, dtype=torch.bool, device=z.device)  # (N, N)
    others = z.unsqueeze(-2).masked_fill(eye, -math.inf)  # (..., N, N): row i lacks z_i
    return torch.logsumexp(others, dim=-1) - torch.logsumexp(z, dim=-1, keepdim=True)


def relaxed_topk(scores: Tensor, kappa: Tensor, tau: float, eps: float) -> Tensor:
    """Fractional relaxed top-K of ``scores`` (..., N): a soft mask with sum kappa, entries <= 1.

    floor(kappa) soft top-1 steps ``a = softmax(l / tau)``, ``m += a``,
    ``l += log(1 - a)`` (exact, :func:`log1m_softmax`), then one more step weighted by
    ``delta = kappa - floor(kappa)`` (Xie & Ermon extended to fractional K). The softmax
    steps alone can give ``m_r > 1`` when kappa is a large fraction of N (e.g. N = K = 2 at
    tau = 1 gives m = (p + 1/2, 3/2 - p)), so the excess above 1 is cut and handed to the
    other entries in proportion to their remaining room ``1 - m_r``. Because
    ``sum(room) = N - kappa + excess >= excess``, no entry passes 1 and the sum stays kappa.
    ``eps`` only guards that division.
    """
    n = scores.shape[-1]
    k_floor = int(math.floor(float(kappa.detach())))
    delta = kappa - k_floor  # () carries the gradient to kappa
    logits = scores
    m = torch.zeros_like(scores)  # (..., N)
    for _ in range(k_floor):
        z = logits / tau  # (..., N)
        m = m + torch.softmax(z, dim=-1)
        logits = logits + log1m_softmax(z)
    if k_floor < n:
        m = m + delta * torch.softmax(logits / tau, dim=-1)
    excess = torch.relu(m - 1.0).sum(dim=-1, keepdim=True)  # (..., 1)
    m = torch.clamp(m, max=1.0)
    room = 1.0 - m  # (..., N)
    m = m + excess * room / room.sum(dim=-1, keepdim=True).clamp_min(eps)
    return m.clamp(0.0, 1.0)


def admissible_topk(scores: Tensor, k: int, admissible: Admissible) -> Tensor:
    """0/1 mask of the best-scoring admissible k-subset found greedily, (N,).

    The top k by score when admissible; else the lowest-ranked members are swapped, one at a
    time, for the next candidates in score order until the subset is admissible.
    """
    order = [int(i) for i in torch.argsort(-scores.detach(), stable=True)]
    chosen = order[:k]
    trials = itertools.chain(
        [chosen],
        ([*chosen[:i], *chosen[i + 1 :], c] for i in range(k - 1, -1, -1) for c in order[k:]),
    )
    best = next((t for t in trials if admissible(tuple(sorted(t)))), None)
    if best is None:
        raise ConfigError(f"no admissible subset of {k} among {len(order)} elements")
    mask = torch.zeros(len(order))
    mask[best] = 1.0
    return mask


def hard_topk(scores: Tensor, k: int) -> Tensor:
    """0/1 mask (..., N) with exactly ``k`` ones at the largest ``scores``."""
    idx = torch.topk(scores, k, dim=-1).indices  # (..., k)
    return torch.zeros_like(scores).scatter(-1, idx, 1.0)


def round_half_up(x: float) -> int:
    """round() without banker's rounding, so 2.5 -> 3 (the deploy-time n_R of kappa)."""
    return int(math.floor(x + 0.5))


def temperature_at(step: int, total_steps: int, tau_start: float, tau_end: float) -> float:
    """Exponential temperature schedule from ``tau_start`` (step 0) to ``tau_end`` (last)."""
    if tau_start <= 0 or tau_end <= 0:
        raise ConfigError(f"temperatures must be positive, got {tau_start}, {tau_end}")
    frac = min(max(step / max(total_steps - 1, 1), 0.0), 1.0)
    return float(tau_start * (tau_end / tau_start) ** frac)


# --------------------------------------------------------------------------- module
class MimoDesign(nn.Module):
    """R_{psi,kappa}: learnable scores (log alpha, L) and budget (w) -> Rx mask (S, N_R).

    ``rx_az`` are the physical Rx azimuth positions (any unit; take them from the profile),
    used to order the uniform heuristic layouts along the aperture.
    """

    def __init__(
        self, rx_az: Sequence[float], config: MimoConfig, admissible: Admissible | None = None
    ) -> None:
        super().__init__()
        self.config = config
        self.admissible = admissible
        self.n_rx = len(rx_az)
        self.kappa_min = float(config.kappa_min)
        self.kappa_max = float(config.kappa_max if config.kappa_max is not None else self.n_rx)
        if self.kappa_max > self.n_rx:
            raise ConfigError(f"kappa_max must be <= {self.n_rx} Rx, got {self.kappa_max}")
        if config.mode != "budget":
            n = int(config.n_active or 0)
            if not self.kappa_min <= n <= self.kappa_max:
                raise ConfigError(
                    f"n_active must be in [{self.kappa_min:g}, {self.kappa_max:g}], got {n}"
                )
        self.tau = config.tau
        self.noise = 1.0  # scale of the scores' logistic noise (training.recipe anneals it)
        self.deployed = False  # True: train on the deployed hard mask (the recipe's last phase)
        self.layout = (
            heuristic_pool(rx_az, int(config.n_active or 0), admissible)[config.layout]
            if config.mode == "heuristic"
            else None
        )
        n = self.n_rx
        self.log_alpha = nn.Parameter(torch.zeros(n))  # alpha = exp(log_alpha) > 0
        self.l_offdiag = nn.Parameter(torch.zeros(n, n))  # strictly lower part of L
        self.l_logdiag = nn.Parameter(torch.zeros(n))  # diag(L) = exp(.) > 0: sigma_r > 0
        init = (
            config.n_active
            if config.n_active is not None
            else 0.5 * (self.kappa_min + self.kappa_max)
        )
        frac = (float(init) - self.kappa_min) / (self.kappa_max - self.kappa_min)
        frac = min(max(frac, 1e-3), 1.0 - 1e-3)
        self.w_logit = nn.Parameter(torch.tensor(math.log(frac / (1.0 - frac))))
        if config.mode != "learned" and config.mode != "budget":
            for p in self.parameters():
                p.requires_grad_(False)
        if config.mode == "learned":
            self.w_logit.requires_grad_(False)

    # ------------------------------------------------------------- parameters
    @property
    def learned(self) -> bool:
        return self.config.mode != "heuristic"

    def cholesky_factor(self) -> Tensor:
        """L, lower triangular with a positive diagonal, (N_R, N_R)."""
        return torch.tril(self.l_offdiag, diagonal=-1) + torch.diag(torch.exp(self.l_logdiag))

    def kappa(self) -> Tensor:
        """The budget: learned in [kappa_min, kappa_max] (sigmoid), else n_active. ()"""
        if self.config.mode == "budget":
            span = self.kappa_max - self.kappa_min
            return self.kappa_min + span * torch.sigmoid(self.w_logit)
        return torch.tensor(float(self.config.n_active or 0))

    def w(self) -> Tensor:
        """kappa / N_R, the budget as a fraction of the array. ()"""
        return self.kappa() / self.n_rx

    def n_deploy(self) -> int:
        """Deploy-time n_R: round(kappa), half up."""
        return round_half_up(float(self.kappa().detach()))

    def budget_loss(self) -> Tensor:
        """``lambda * kappa``, the loss term that buys receivers (constant in fixed modes)."""
        return self.config.lam * self.kappa()

    # ------------------------------------------------------------- sampling
    def sample_u(self, n_samples: int, generator: torch.Generator | None = None) -> Tensor:
        """Uniform marginals u = Phi(g / sigma), g = L z, clipped to [eps, 1-eps]. (S, N_R)"""
        z = torch.randn(n_samples, self.n_rx, generator=generator)  # (S, N)
        lower = self.cholesky_factor()  # (N, N)
        g = z @ lower.T  # (S, N), g ~ N(0, L L^T)
        sigma = torch.linalg.vector_norm(lower, dim=1)  # (N,) marginal std
        u: Tensor = torch.special.ndtr(g / sigma)  # (S, N)
        return u.clamp(self.config.eps, 1.0 - self.config.eps)

    def scores(self, n_samples: int = 1, generator: torch.Generator | None = None) -> Tensor:
        """Logistic scores l = log alpha + noise * (log u - log(1 - u)). (S, N_R)"""
        u = self.sample_u(n_samples, generator)
        return self.log_alpha + self.noise * (torch.log(u) - torch.log1p(-u))

    def sample(self, n_samples: int = 1, generator: torch.Generator | None = None) -> Tensor:
        """Train-time mask (S, N_R): relaxed top-kappa (straight-through if configured); the
        hard mask when the design is fixed or ``deployed``."""
        if not self.learned or self.deployed:
            return self.hard_mask().expand(n_samples, -1)
        kappa = self.kappa()
        soft = relaxed_topk(self.scores(n_samples, generator), kappa, self.tau, self.config.eps)
        if not self.config.straight_through:
            return soft
        hard = hard_topk(soft.detach(), self.n_deploy())  # (S, N)
        return (soft - soft.detach()) + hard  # exactly hard forward, soft gradient

    def hard_mask(self) -> Tensor:
        """Deploy-time 0/1 mask (N_R,): the layout, or top-round(kappa) by log alpha (the best
        admissible subset of that size when the module has an ``admissible`` rule)."""
        if self.layout is not None:
            mask = torch.zeros(self.n_rx)
            mask[list(self.layout)] = 1.0
            return mask
        if self.admissible is not None:
            return admissible_topk(self.log_alpha.detach(), self.n_deploy(), self.admissible)
        return hard_topk(self.log_alpha.detach(), self.n_deploy())

    def selected_rx(self) -> list[int]:
        """Ascending profile indices of the Rx the hard mask keeps."""
        return [int(i) for i in torch.nonzero(self.hard_mask()).flatten()]

    def forward(self, n_samples: int = 1) -> Tensor:
        """Mask (S, N_R): a relaxed sample in training mode, the hard mask in eval mode."""
        if self.training:
            return self.sample(n_samples)
        return self.hard_mask().expand(n_samples, -1)
