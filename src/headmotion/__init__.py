"""headmotion: head-motion compensation by force control with a disturbance observer.

Units throughout are the paper's: mm, N, s and V (the stage command); frequencies in Hz.
"""

__version__ = "0.1.0"
