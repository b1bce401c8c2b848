"""The first pass: a scene in, transfer vectors on disk out.

Takes a :class:`~sushi_prt.config.scene.Scene`, gives a :class:`~.preprocess.BakeResult` (and
a bake folder): :mod:`~.resolve` resolves every input of each PRT index into an immutable
description whose content is the reuse key; :mod:`~.plan` groups each index's receivers and
blockers, takes their surface samples and cuts the traced ones into :mod:`~.units`;
:mod:`~.passes` runs the direct pass and the bounces through a runner (:mod:`~.runner`, this
machine); :mod:`~.store` writes each transfer set atomically with its origin, and
:mod:`~.preprocess` (:func:`~.preprocess.bake`) ties it together, reusing unchanged simulations
from an earlier bake.
"""
