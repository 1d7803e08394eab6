"""The deep Koopman models' training (torch), one module per job.

The estimators (:mod:`koopcli.models.dkn`, :mod:`koopcli.models.combined`) hold only their
config (:mod:`.config`, no torch) and import :mod:`.fit` inside ``fit``, so loading or
evaluating a fitted model never imports torch. The net (:mod:`.net`), the eq. (4) loss
(:mod:`.loss`), the window sampler (:mod:`.windows`) and the window sources in memory or
read chunk by chunk (:mod:`.source`), the epoch loop (:mod:`.trainer`), checkpoints
(:mod:`.checkpoint`), the export to a numpy :class:`~koopcli.models.base.LinearKoopman`
(:mod:`.export`) and the torch thread and determinism settings of a fit (:mod:`.settings`).
This package itself imports nothing.
"""
