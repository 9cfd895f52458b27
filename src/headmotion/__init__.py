"""headmotion: head-motion compensation by force control with a disturbance observer.

Units throughout are the paper's: mm, N, s and V (the stage command); frequencies in Hz.
"""

from headmotion import _numba_cache

__version__ = "0.1.0"

# before any module defines a cached @njit function
_numba_cache.configure()
