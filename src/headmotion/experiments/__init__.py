"""Named studies built on the simulator: the paper's Tables 1-2 and Fig. 5."""
