"""The versatile optimiser, as small parts that own their state (see `VersatileHiREPS`).

=================  ==========================================================================================
module             what it owns
=================  ==========================================================================================
``optimizer``      `VersatileHiREPS`: the order of the phases, ``ask``/``tell``, the read-outs, the state file
``option``         one option: its CMA-ES state, value model, trace and the samples of its next generation
``hillvalley``     the hill-valley test, its probes (rows of later asks) and their contexts
``discovery``      restarts of the exploration, their clustering into basins, the basins waiting for an option
``archive``        deletion of an option or solution in a better one's basin, and the back-off of those tests
``allocation``     the shares of each batch and the gating (one rule, with contexts or without)
``box``            bounds: every asked row inside them, by reflection
``contexts``       the context space: checks, a sample of contexts, the value models' features
``legacy``         reading the files of the single-module optimiser (main 7244ee5)
=================  ==========================================================================================
"""

from .optimizer import VersatileHiREPS, VersatileInfo

__all__ = ["VersatileHiREPS", "VersatileInfo"]
