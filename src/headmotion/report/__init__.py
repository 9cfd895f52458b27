"""Figures, tables and written reports: of the paper's experiments, the comparisons, the
procedure and the fault campaign, the design, the identification and the sweeps."""
