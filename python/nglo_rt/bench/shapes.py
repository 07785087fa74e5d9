"""The benchmark's procedural shapes and mesh sampler: :mod:`nglo_rt._shapes` under its
benchmark name.

The shapes live outside the benchmark package because ``nglo-rt demo`` samples them too, and
the demo must not import :mod:`nglo_rt.bench`. This module *is* that one (the same module
object), so every name, private ones included, is the same here and there.
"""

import sys

from .. import _shapes

sys.modules[__name__] = _shapes
