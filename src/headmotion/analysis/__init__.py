"""The closed loop in frequency: loop transfer functions, margins, Remarks 1-2."""
