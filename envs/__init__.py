"""Environment adapters shipped with pifuzz, one sub-package per domain.

Each sub-package has a ``schema`` module that imports nothing heavy (the compiler reads
it to check specs) and an ``adapter`` module with the ``EnvAdapter`` subclass.
"""
