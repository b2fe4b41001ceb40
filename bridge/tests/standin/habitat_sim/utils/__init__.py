"""Stand-in for `habitat_sim.utils` (habitat-sim 0.2.5 `src_python/habitat_sim/utils/`)."""

from . import common

__all__ = ["common"]
