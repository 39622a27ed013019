"""A campaign's scenario space as a unit cube, and product-Beta distributions on it.

`verify.engine.campaign.sample_columns` draws every varied quantity of a scenario from
one uniform number (a fixed value, lo + (hi - lo) u, or the choice at floor(u k)), the
start from two (radius offset sqrt(u), angle 2 pi u) and the time its vane sticks from
one (an exponential time by inversion). So a scenario is a point u of [0, 1]^D plus its
id (which gives its noise: waves, wind shifts, sensor noise), and the campaign's own
distribution is the uniform one on the cube. A search moves a distribution on the cube;
a likelihood ratio against the campaign is 1 / its density.

The distributions here are products of independent Beta(a_d, b_d) (Beta(1, 1): the
campaign's), fitted by weighted moments, which is what the cross-entropy method needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import betaln

from verify.engine.campaign import columns_from_uniforms

START = ("start radius", "start angle")
STUCK = "vane stuck time"


@dataclass(frozen=True)
class Space:
    """The varied quantities of a campaign, one cube dimension each."""

    campaign: object
    dims: tuple[str, ...]  # column names, then START and STUCK where they vary

    @classmethod
    def of(cls, campaign) -> Space:
        d = campaign.dists
        dims = [c for c, dist in d.items() if dist.kind != "fixed"]
        if max(d["start_offset_m"].values) > 0:
            dims += list(START)
        if max(d["vane_stuck_rate_per_h"].values) > 0:
            dims.append(STUCK)
        return cls(campaign, tuple(dims))

    @property
    def size(self) -> int:
        return len(self.dims)

    def columns(self, u: np.ndarray, ids) -> dict[str, np.ndarray]:
        """The scenario columns of points u ([n, D]) with these ids (noise)."""
        u = np.clip(np.asarray(u, float), 0.0, np.nextafter(1.0, 0.0))
        n = len(u)
        at = {name: u[:, i] for i, name in enumerate(self.dims)}
        zero = np.zeros(n)
        start = (at.get(START[0], zero), at.get(START[1], zero))
        return columns_from_uniforms(self.campaign, ids, at, start, at.get(STUCK, zero))


@dataclass
class ProductBeta:
    """Independent Beta(a_d, b_d) on each dimension of the cube."""

    a: np.ndarray
    b: np.ndarray

    @classmethod
    def uniform(cls, d: int) -> ProductBeta:
        return cls(np.ones(d), np.ones(d))

    def sample(self, rng, n: int) -> np.ndarray:
        return rng.beta(self.a, self.b, size=(n, len(self.a)))

    def log_density(self, u) -> np.ndarray:
        u = np.clip(np.asarray(u, float), 1e-12, 1 - 1e-12)
        terms = (self.a - 1) * np.log(u) + (self.b - 1) * np.log1p(-u) - betaln(self.a, self.b)
        return terms.sum(axis=1)

    def fitted(
        self, u, weights, active=None, smoothing: float = 0.7, floor: float = 0.5, cap=50.0
    ) -> ProductBeta:
        """The Beta whose weighted means and variances match u's (method of moments),
        mixed with this one (``smoothing``: the new one's share), on the ``active``
        dimensions only (the others stay as they are); parameters at least ``floor`` (no
        dimension collapses onto a corner) and a + b at most ``cap`` (none onto a point:
        a proposal much narrower than the failure region misses part of it)."""
        w = np.asarray(weights, float)
        w = w / w.sum()
        m = np.clip(w @ u, 1e-3, 1 - 1e-3)
        v = np.maximum(w @ (u - m) ** 2, 1e-5)
        common = np.clip(m * (1 - m) / v - 1.0, 1e-3, cap)
        a, b = np.maximum(m * common, floor), np.maximum((1 - m) * common, floor)
        a = smoothing * a + (1 - smoothing) * self.a
        b = smoothing * b + (1 - smoothing) * self.b
        keep = np.zeros(len(a), bool) if active is None else ~np.asarray(active, bool)
        return ProductBeta(np.where(keep, self.a, a), np.where(keep, self.b, b))


def relevant(u, elite, q: ProductBeta, alpha: float = 0.01) -> np.ndarray:
    """The dimensions along which the elite of a sample from q is not distributed as q
    (Kolmogorov-Smirnov against q's marginal, at ``alpha``): the ones that matter for
    failing at this level."""
    from scipy.stats import beta, kstest

    return np.array(
        [kstest(u[elite, d], beta(q.a[d], q.b[d]).cdf).pvalue < alpha for d in range(u.shape[1])]
    )
