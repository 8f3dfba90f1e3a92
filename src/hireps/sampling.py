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
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._format import float_array, prefixed, sub, within
from ._numerics import logsumexp
from .distributions import HierarchicalPolicy

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class SamplingDistribution:
    """:math:`q(a|s)=\\sum_o q(o|s)\\pi(a|s,o)` with :math:`q(o|s)=(1-\\lambda)\\pi(o|s)+\\lambda/O`."""

    policy: HierarchicalPolicy
    floor: float

    def log_prob(self, actions: Array, contexts: Array, log_options: Array | None = None) -> Array:
        """:math:`\\log q(a_i|s_i)`, shape (n,); pass ``log_options`` (n, n_options), the option densities
        :math:`\\log\\pi(a_i|s_i,o)`, when they are already known."""
        if log_options is None:
            log_options = self.policy.options.log_prob(actions, contexts)
        return logsumexp(self.policy.log_gating(contexts, self.floor) + log_options, axis=1)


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
        self.newest_log_options: Array = np.zeros((0, 0))  # log π(a_i|s_i,o) under the newest policy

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
        # Rows for the new samples under the kept distributions ...
        new_rows = np.zeros((len(rewards), len(self.distributions)))
        for j, q in enumerate(self.distributions.values()):
            new_rows[:, j] = q.log_prob(actions, contexts)
        self.actions = np.vstack([self.actions, actions])
        self.contexts = np.vstack([self.contexts, contexts])
        self.rewards = np.concatenate([self.rewards, rewards])
        self.batch = np.concatenate([self.batch, np.full(len(rewards), batch_id, dtype=np.intp)])
        # ... and a column for the new distribution on every kept sample. Its option densities serve twice:
        # here, and as the responsibilities of the update (``newest_log_options``).
        self.newest_log_options = distribution.policy.options.log_prob(self.actions, self.contexts)
        new_col = distribution.log_prob(self.actions, self.contexts, self.newest_log_options)
        self._log_q = np.column_stack([np.vstack([self._log_q, new_rows]), new_col])
        self.distributions[batch_id] = distribution
        self._truncate(len(rewards))

    def _truncate(self, newest_size: int) -> None:
        keep = max(self.capacity if self.capacity is not None else 0, newest_size)
        cut = max(0, len(self) - keep)
        self.actions, self.contexts, self.rewards = (
            self.actions[cut:],
            self.contexts[cut:],
            self.rewards[cut:],
        )
        self.batch, self._log_q = self.batch[cut:], self._log_q[cut:]
        self.newest_log_options = self.newest_log_options[cut:]
        kept = set(self.batch.tolist())
        alive = np.array([h in kept for h in self.distributions], dtype=bool)
        self.distributions = {h: q for h, q in self.distributions.items() if h in kept}
        self._log_q = self._log_q[:, alive]

    def to_state(self) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
        """(JSON-able metadata, named arrays): the kept samples, the batch of each, the cached log densities
        and, under ``dist{id}/``, the policy of every kept sampling distribution (its floor in the
        metadata). `from_state` rebuilds the buffer exactly."""
        arrays: dict[str, NDArray[Any]] = {
            name: np.asarray(value, dtype=np.float64)
            for name, value in (
                ("actions", self.actions),
                ("contexts", self.contexts),
                ("rewards", self.rewards),
                ("_log_q", self._log_q),
                ("newest_log_options", self.newest_log_options),
            )
        }
        arrays["batch"] = np.asarray(self.batch, dtype=np.int64)
        distributions = []
        for h, q in self.distributions.items():
            arrays.update(prefixed(f"dist{h}/", q.policy.to_state()[1]))
            distributions.append({"id": int(h), "floor": q.floor})
        return {"capacity": self.capacity, "distributions": distributions}, arrays

    @classmethod
    def from_state(cls, meta: dict[str, Any], arrays: dict[str, NDArray[Any]]) -> SampleBuffer:
        """Rebuild what `to_state` described; ``ValueError`` (or ``KeyError``) for anything inconsistent."""
        capacity = meta["capacity"]
        if capacity is not None and (not isinstance(capacity, int) or capacity < 0):
            raise ValueError(f"capacity must be None or an integer >= 0, got {capacity!r}")
        buf = cls(capacity)
        actions, contexts = float_array(arrays, "actions", 2), float_array(arrays, "contexts", 2)
        log_q = float_array(arrays, "_log_q", 2)
        rewards = float_array(arrays, "rewards", 1)
        batch = np.asarray(arrays["batch"], dtype=np.intp)
        n = len(rewards)
        if n and (actions.shape[0] != n or contexts.shape[0] != n or batch.shape != (n,)):
            raise ValueError("sample buffer arrays have inconsistent shapes")
        distributions = {}
        for item in meta["distributions"]:
            h = int(item["id"])
            with within(f"dist{h}"):
                policy = HierarchicalPolicy.from_state({}, sub(arrays, f"dist{h}/"))
            if n and (policy.action_dim, policy.context_dim) != (actions.shape[1], contexts.shape[1]):
                raise ValueError(f"dist{h} does not match the samples' dimensions")
            distributions[h] = SamplingDistribution(policy, float(item["floor"]))
        if log_q.shape != (n, len(distributions)) or set(batch.tolist()) != set(distributions):
            raise ValueError("sample buffer does not match its distributions")
        buf.actions, buf.contexts, buf.rewards, buf.batch = actions, contexts, rewards, batch
        buf._log_q = log_q
        buf.newest_log_options = np.asarray(arrays["newest_log_options"], dtype=np.float64)
        buf.distributions = distributions
        return buf

    def log_importance_weights(self) -> Array:
        """:math:`\\log v_i^k` of every kept sample, shape (n,); all zero when one distribution is kept."""
        counts = np.array([np.sum(self.batch == h) for h in self.distributions], dtype=float)
        log_mixture = logsumexp(self._log_q + np.log(counts / counts.sum()), axis=1)
        return self._log_q[:, -1] - log_mixture
