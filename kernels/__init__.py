"""Device-side code of warpfit: ``@wp.kernel``, ``@wp.func`` and ``@wp.struct`` only, one module per family.

Import these modules only as ``warpfit.kernels.<family>``; nothing here launches anything at import.
Host launchers live in :mod:`warpfit.ops`.
"""
