"""flexsag: static-deflection estimation and compensation for flexible multi-link arms.

This package holds only the command-line interface and the version; the library lives in the
top-level packages ``estimation``, ``sensors``, ``controller`` and ``benchmarks``.
"""

__version__ = "0.1.0"
