"""``from arena import swordfight_v0``: the env's entry point, named as PettingZoo users expect.

This module *is* `arena.env.swordfight_v0` (the same module object, whose docstring is the
env's spec page), so ``"arena.swordfight_v0"`` in stored env specs keeps resolving.
"""

import sys

from arena.env import swordfight_v0

sys.modules[__name__] = swordfight_v0
