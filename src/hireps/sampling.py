r"""Sample reuse by importance sampling (Section II-D).

The buffer keeps the most recent samples and every sampling distribution :math:`q_h` that generated one of
them. Treating the kept samples as drawn from the mixture of those distributions, sample *i* gets the
importance weight (balance heuristic)

.. math::

    v_i^k = \frac{q_k(a_i|s_i)}{\sum_h \frac{n_h}{N}\, q_h(a_i|s_i)},

with :math:`q_k` the newest sampling distribution, :math:`n_h` the number of kept samples drawn from
:math:`q_h` and N their total. With equal batch sizes this is the paper's :math:`q_k/\sum_h q_h` up to a
constant, which the dual's normalisation removes; the context density :math:`p(s)` cancels. Everything is in
log space. Each distribution's log density on each kept sample is computed once and cached: a new batch costs
the densities of the new samples under the kept distributions and of the new distribution on the kept samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.special import logsumexp

from .distributions import HierarchicalPolicy

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class SamplingDistribution:
    """:math:`q(a|s)=\\sum_o q(o|s)\\pi(a|s,o)` with :math:`q(o|s)=(1-\\lambda)\\pi(o|s)+\\lambda/O`."""

    policy: HierarchicalPolicy
    floor: float

    def log_prob(self, actions: Array, contexts: Array) -> Array:
        """:math:`\\log q(a_i|s_i)`, shape (n,)."""
        return self.policy.log_prob(actions, contexts, floor=self.floor)


class SampleBuffer:
    """The last ``capacity`` samples with their sampling distributions and cached log densities.

    Parameters
    ----------
    capacity : int or None
        Number of most recent samples kept. ``None`` keeps only the newest batch (no reuse). The newest
        batch is always kept whole, even when it is larger than ``capacity``.
    """

    def __init__(self, capacity: int | None) -> None:
        self.capacity = capacity
        self.actions: Array = np.zeros((0, 0))
        self.contexts: Array = np.zeros((0, 0))
        self.rewards: Array = np.zeros(0)
        self.batch: IntArray = np.zeros(0, dtype=np.intp)  # which distribution drew each sample
        self.distributions: dict[int, SamplingDistribution] = {}
        self._log_q: Array = np.zeros((0, 0))  # (n_samples, n_distributions), columns in dict order

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def newest(self) -> int:
        return next(reversed(self.distributions))

    def add(
        self,
        actions: Array,
        contexts: Array,
        rewards: Array,
        batch_id: int,
        distribution: SamplingDistribution,
    ) -> None:
        """Add one batch drawn from ``distribution`` (``batch_id`` newer than every kept one)."""
        if self.distributions and batch_id <= self.newest:
            raise ValueError(f"batch {batch_id} is not newer than the kept batch {self.newest}")
        if len(self) == 0:
            self.actions = np.zeros((0, actions.shape[1]))
            self.contexts = np.zeros((0, contexts.shape[1]))
        old = list(self.distributions.values())
        new_rows = np.column_stack(
            [q.log_prob(actions, contexts) for q in old] + [distribution.log_prob(actions, contexts)]
        )
        new_col = distribution.log_prob(self.actions, self.contexts)
        self._log_q = np.vstack([np.column_stack([self._log_q, new_col]), new_rows])
        self.actions = np.vstack([self.actions, actions])
        self.contexts = np.vstack([self.contexts, contexts])
        self.rewards = np.concatenate([self.rewards, rewards])
        self.batch = np.concatenate([self.batch, np.full(len(rewards), batch_id, dtype=np.intp)])
        self.distributions[batch_id] = distribution
        self._truncate(len(rewards))

    def _truncate(self, newest_size: int) -> None:
        keep = max(self.capacity if self.capacity is not None else 0, newest_size)
        if len(self) > keep:
            cut = len(self) - keep
            self.actions, self.contexts = self.actions[cut:], self.contexts[cut:]
            self.rewards, self.batch, self._log_q = (
                self.rewards[cut:],
                self.batch[cut:],
                self._log_q[cut:],
            )
        alive = [h in set(self.batch.tolist()) for h in self.distributions]
        self.distributions = {
            h: q for h, q, a in zip(self.distributions, self.distributions.values(), alive, strict=True) if a
        }
        self._log_q = self._log_q[:, np.asarray(alive, dtype=bool)]

    def log_importance_weights(self) -> Array:
        """:math:`\\log v_i^k` of every kept sample, shape (n,); all zero when one distribution is kept."""
        counts = np.array([np.sum(self.batch == h) for h in self.distributions], dtype=float)
        log_mixture = logsumexp(self._log_q + np.log(counts / counts.sum()), axis=1)
        return self._log_q[:, -1] - log_mixture
